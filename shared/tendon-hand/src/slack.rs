//! Slack compensation for servos that wind an antagonistic pair.
//!
//! A tendon gives a little (stretch under its pretension, play where it leaves the spool) before
//! it pulls. When a servo starts to pull one tendon of its pair, the joint would lag by that
//! slack, and at every reversal it would sit in a dead band while the other tendon took up its
//! own. So the goal carries a pretension offset toward the tendon that pulls: while a servo's
//! kinematic goal moves forward, the goal is `slack / |spool radius|` further forward (the
//! largest over the tendons that shorten when it turns forward), and the same backward. The
//! direction flips when the goal has come back from its furthest point by more than one count,
//! so a goal that dithers within a count does not flip it. The measured angle minus the same
//! offset is what the joints see, so the state reads back the joint angles, not the pull.
//!
//! Until the first move, the offset is zero: the hand is taken over where it stands.

use crate::hand_file::HandModel;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Pull {
    /// +1 forward, -1 backward, 0 not yet moved.
    direction: i8,
    /// The furthest goal in `direction` since it was taken.
    extreme_rad: f64,
}

#[derive(Debug, Clone)]
pub struct SlackCompensation {
    /// Per servo: the take-up when pulling forward, backward (rad, both >= 0).
    take_up_rad: Vec<[f64; 2]>,
    pulls: Vec<Pull>,
    deadband_rad: f64,
}

impl SlackCompensation {
    pub fn new(model: &HandModel) -> Self {
        let mut take_up_rad = vec![[0.0f64; 2]; model.servos.len()];
        for t in &model.tendons {
            let rad = t.slack_mm / t.spool_rad_mm.abs();
            // Turning forward lets out `spool_rad_mm * theta`: a negative radius shortens, pulls.
            let side = usize::from(t.spool_rad_mm > 0.0);
            take_up_rad[t.servo][side] = take_up_rad[t.servo][side].max(rad);
        }
        Self {
            pulls: vec![
                Pull {
                    direction: 0,
                    extreme_rad: f64::NAN,
                };
                take_up_rad.len()
            ],
            take_up_rad,
            deadband_rad: model.units.rad_per_count(),
        }
    }

    /// Starts over from servo angles just read (no direction: the offset is zero).
    pub fn reset(&mut self, servo_rad: &[f64]) {
        for (p, &theta) in self.pulls.iter_mut().zip(servo_rad) {
            *p = Pull {
                direction: 0,
                extreme_rad: theta,
            };
        }
    }

    /// The offset to add to servo `s`'s kinematic goal `goal_rad` (and remembers its direction).
    pub fn offset_for_goal(&mut self, s: usize, goal_rad: f64) -> f64 {
        let p = &mut self.pulls[s];
        let beyond = (goal_rad - p.extreme_rad) * f64::from(p.direction);
        if p.direction == 0 {
            let moved = goal_rad - p.extreme_rad;
            if moved.abs() > self.deadband_rad {
                *p = Pull {
                    direction: if moved > 0.0 { 1 } else { -1 },
                    extreme_rad: goal_rad,
                };
            }
        } else if beyond > 0.0 {
            p.extreme_rad = goal_rad;
        } else if -beyond > self.deadband_rad {
            *p = Pull {
                direction: -p.direction,
                extreme_rad: goal_rad,
            };
        }
        self.offset(s)
    }

    /// The offset in force for servo `s`: subtract it from a measured angle.
    pub fn offset(&self, s: usize) -> f64 {
        match self.pulls[s].direction {
            1 => self.take_up_rad[s][0],
            -1 => -self.take_up_rad[s][1],
            _ => 0.0,
        }
    }
}
