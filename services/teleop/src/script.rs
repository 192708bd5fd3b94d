//! A scripted operator: a generated or recorded operator stream played through the same path as
//! a live one (clutch, mapping, speed limits, retargeting). The file is JSON lines, one frame a
//! line, played on its own clock from the moment the teleop is active:
//!
//! ```json
//! {"t_s": 0.0, "clutch": true, "buttons": 0,
//!  "ee_target_in_base": {"position_m": [0.5, 0.0, 0.4], "orientation_xyzw": [1, 0, 0, 0]},
//!  "hand_rad": [0.0, ... 16]}
//! ```
//!
//! The wrist is one of `ee_target_in_base` (where the end effector should be, in the robot's base
//! frame: a planner's operator), `wrist` (a tracked wrist in the operator's frame, mapped like a
//! tracker: its motion while clutched is followed) or absent (the wrist holds). The fingers are
//! one of `hand_rad` (the 16 actuated joints, `HAND_ACTUATED_NAMES` order), `keypoints` (21x3,
//! MANO order, retargeted) or absent (the hand holds). `clutch` defaults to true.

use crate::input::{
    FingerSample, InputSource, KEYPOINTS, Keypoints, OperatorInput, Received, SourceError,
    WristSample, keypoints_finite,
};
use crate::timeline::Timeline;
use nalgebra::Isometry3;
use station_config::ScriptClock;
use station_msgs::{HAND_ACTUATED, Pose, TeleopSource};
use std::path::Path;

const NAME: &str = "scripted";

/// One frame of the script, as written.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptFrame {
    pub t_s: f64,
    #[serde(default = "yes", skip_serializing_if = "is_true")]
    pub clutch: bool,
    #[serde(default, skip_serializing_if = "is_zero")]
    pub buttons: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ee_target_in_base: Option<PoseJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub wrist: Option<PoseJson>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_rad: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub keypoints: Option<Vec<[f64; 3]>>,
}

fn yes() -> bool {
    true
}
fn is_true(b: &bool) -> bool {
    *b
}
fn is_zero(b: &u32) -> bool {
    *b == 0
}

#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseJson {
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseJson {
    fn from(p: &Isometry3<f64>) -> Self {
        let q = action_repr::pose_from_isometry(p);
        PoseJson {
            position_m: q.position_m,
            orientation_xyzw: q.orientation_xyzw,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Frame {
    clutch: bool,
    buttons: u32,
    wrist: Option<WristSample>,
    fingers: Option<FingerSample>,
}

fn parse(line: &str, at: &str) -> Result<(f64, Frame), String> {
    let f: ScriptFrame = serde_json::from_str(line).map_err(|e| format!("{at}: {e}"))?;
    let pose = |p: &PoseJson, field: &str| {
        action_repr::isometry_from_pose(&Pose {
            position_m: p.position_m,
            orientation_xyzw: p.orientation_xyzw,
        })
        .map_err(|e| format!("{at}: {field}: {e}"))
    };
    let wrist = match (&f.ee_target_in_base, &f.wrist) {
        (Some(_), Some(_)) => {
            return Err(format!("{at}: both ee_target_in_base and wrist: one wrist"));
        }
        (Some(p), None) => Some(WristSample::Target(pose(p, "ee_target_in_base")?)),
        (None, Some(p)) => Some(WristSample::Pose(pose(p, "wrist")?)),
        (None, None) => None,
    };
    let fingers = match (&f.hand_rad, &f.keypoints) {
        (Some(_), Some(_)) => return Err(format!("{at}: both hand_rad and keypoints: one hand")),
        (Some(q), None) => {
            let q: [f64; HAND_ACTUATED] = q
                .as_slice()
                .try_into()
                .map_err(|_| format!("{at}: hand_rad: {} joints, want {HAND_ACTUATED}", q.len()))?;
            if !q.iter().all(|x| x.is_finite()) {
                return Err(format!("{at}: hand_rad: not finite"));
            }
            Some(FingerSample::Joints(q))
        }
        (None, Some(k)) => {
            let k: Keypoints = k
                .as_slice()
                .try_into()
                .map_err(|_| format!("{at}: keypoints: {} points, want {KEYPOINTS}", k.len()))?;
            if !keypoints_finite(&k) {
                return Err(format!("{at}: keypoints: not finite"));
            }
            Some(FingerSample::Keypoints(k))
        }
        (None, None) => None,
    };
    Ok((
        f.t_s,
        Frame {
            clutch: f.clutch,
            buttons: f.buttons,
            wrist,
            fingers,
        },
    ))
}

pub struct ScriptedSource {
    timeline: Timeline<Frame>,
    clock: ScriptClock,
    /// The sim's time, when the script plays on it (none yet: the script waits).
    sim_ns: Option<u64>,
}

impl ScriptedSource {
    pub fn load(path: &Path, looped: bool) -> Result<Self, SourceError> {
        Self::load_on(path, looped, ScriptClock::Wall)
    }

    /// A script whose `t_s` counts on `clock`.
    pub fn load_on(path: &Path, looped: bool, clock: ScriptClock) -> Result<Self, SourceError> {
        Ok(Self {
            timeline: Timeline::load(path, NAME, looped, parse)?,
            clock,
            sim_ns: None,
        })
    }

    /// Writes a script (for tools and tests that generate an operator).
    pub fn write(path: &Path, frames: &[ScriptFrame]) -> std::io::Result<()> {
        let mut text = String::new();
        for f in frames {
            text += &serde_json::to_string(f).map_err(std::io::Error::other)?;
            text.push('\n');
        }
        std::fs::write(path, text)
    }

    /// True once a script that does not loop has played its last frame.
    pub fn done(&self) -> bool {
        self.timeline.done()
    }
}

impl InputSource for ScriptedSource {
    fn name(&self) -> &'static str {
        NAME
    }

    fn sim_time(&mut self, sim_ns: u64) {
        self.sim_ns = Some(sim_ns);
    }

    fn poll(&mut self, now_ns: u64, input: &mut OperatorInput) -> Result<(), SourceError> {
        let script_ns = match self.clock {
            ScriptClock::Wall => now_ns,
            // Before the sim's first world state the operator has not begun.
            ScriptClock::Sim => match self.sim_ns {
                Some(t) => t,
                None => return Ok(()),
            },
        };
        let newest = self.timeline.due(script_ns);
        // Between frames the operator keeps doing what the last frame said: the samples are
        // refreshed each poll so they never read as stale.
        let current = newest.or_else(|| self.timeline.current());
        if let Some(f) = current {
            input.clutch = Some(f.clutch);
            input.buttons = f.buttons;
            if let Some(w) = f.wrist {
                input.wrist = Some(Received {
                    value: w,
                    received_ns: now_ns,
                    source: TeleopSource::Scripted,
                });
            }
            if let Some(h) = f.fingers {
                input.fingers = Some(Received {
                    value: h,
                    received_ns: now_ns,
                    source: TeleopSource::Scripted,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_script_is_played_on_its_clock_and_a_bad_line_is_named() {
        let dir = std::env::temp_dir().join(format!("teleop-script-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("op.jsonl");
        let target = |x: f64| PoseJson {
            position_m: [x, 0.0, 0.4],
            orientation_xyzw: [1.0, 0.0, 0.0, 0.0],
        };
        let frames = vec![
            ScriptFrame {
                t_s: 0.0,
                clutch: true,
                ee_target_in_base: Some(target(0.5)),
                hand_rad: Some(vec![0.1; 16]),
                ..Default::default()
            },
            ScriptFrame {
                t_s: 0.5,
                clutch: false,
                buttons: 2,
                ee_target_in_base: Some(target(0.6)),
                ..Default::default()
            },
        ];
        ScriptedSource::write(&file, &frames).unwrap();
        let mut s = ScriptedSource::load(&file, false).unwrap();
        let mut input = OperatorInput::default();
        s.poll(1_000_000_000, &mut input).unwrap();
        assert_eq!(input.clutch, Some(true));
        let Some(Received {
            value: WristSample::Target(p),
            ..
        }) = input.wrist
        else {
            panic!()
        };
        assert!((p.translation.x - 0.5).abs() < 1e-12);
        s.poll(1_400_000_000, &mut input).unwrap();
        assert_eq!(input.clutch, Some(true), "still the first frame");
        s.poll(1_600_000_000, &mut input).unwrap();
        assert_eq!((input.clutch, input.buttons), (Some(false), 2));
        assert!(s.done());
        assert_eq!(
            input.fingers.unwrap().value,
            FingerSample::Joints([0.1; 16]),
            "the hand keeps the last joints"
        );

        std::fs::write(&file, "{\"t_s\": 0.0, \"hand_rad\": [1, 2]}\n").unwrap();
        let e = ScriptedSource::load(&file, false)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("op.jsonl:1") && e.contains("2 joints"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
