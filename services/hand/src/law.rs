//! The pure 1 kHz hand law (no I/O, no allocation): target intake (finite check, stamps in
//! order and not from the future, joint-limit clamp), a per-joint target-rate limit (the hand
//! has no velocity limit of its own: `max_rate_rad_s` is it), the stale-target watchdog with its
//! latched hold (clamped to the limits), and a joint-space PD with a torque clamp.

use station_msgs::{ControlMode, HAND_ACTUATED, HAND_JOINTS, HandHardwareState, HandTarget};

/// Actuated joints in `HandTarget::actuated_rad` / `HandActuatorCommand::tau_nm` order.
pub use station_msgs::HAND_ACTUATED_NAMES as ACTUATED_NAMES;

/// Joint limits of the model (`shared/sim-scene/models/hand.xml`, abduction from the `hand_abd`
/// class in `common.xml`); a test compares them with the XML.
pub const Q_MIN: [f64; HAND_ACTUATED] = [
    0.0, -0.2, -0.1, -0.1, // thumb
    -0.35, -0.2, 0.0, // index
    -0.35, -0.2, 0.0, // middle
    -0.35, -0.2, 0.0, // ring
    -0.35, -0.2, 0.0, // little
];
pub const Q_MAX: [f64; HAND_ACTUATED] = [
    1.6, 0.9, 1.0, 1.3, // thumb
    0.35, 1.6, 1.7, // index
    0.35, 1.6, 1.7, // middle
    0.35, 1.6, 1.7, // ring
    0.35, 1.6, 1.7, // little
];

/// True for the four abduction joints (0.5 Nm motors); the rest are flexion joints (1 Nm).
pub const IS_ABDUCTION: [bool; HAND_ACTUATED] = [
    false, false, false, false, true, false, false, true, false, false, true, false, false, true,
    false, false,
];

/// The motors' ranges (`ctrlrange` in the model): 1 Nm flexion, 0.5 Nm abduction.
pub const TAU_MAX_FLEXION_NM: f64 = 1.0;
pub const TAU_MAX_ABDUCTION_NM: f64 = 0.5;

/// (PIP index in `joints_rad`, DIP index in `joints_rad`, name) of the four coupled fingers.
pub const DIP_PIP: [(usize, usize, &str); 4] = [
    (6, 7, "index"),
    (10, 11, "middle"),
    (14, 15, "ring"),
    (18, 19, "little"),
];

/// A DIP farther than this from its PIP is a coupling violation (counted as a health error).
pub const COUPLING_TOLERANCE_RAD: f64 = 0.1;

/// `|dip - pip|` of each coupled finger (index, middle, ring, little).
pub fn coupling_errors(joints_rad: &[f64; HAND_JOINTS]) -> [f64; 4] {
    let mut e = [0.0; 4];
    for (k, (pip, dip, _)) in DIP_PIP.iter().enumerate() {
        e[k] = (joints_rad[*dip] - joints_rad[*pip]).abs();
    }
    e
}

/// Joint-space PD gains and torque limits, per actuated joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandGains {
    /// Nm/rad.
    pub kp: [f64; HAND_ACTUATED],
    /// Nm s/rad.
    pub kd: [f64; HAND_ACTUATED],
    /// Torque clamp, Nm (at most the motor's range).
    pub tau_max: [f64; HAND_ACTUATED],
}

impl HandGains {
    /// Flexion: kp 4 Nm/rad, kd 0.08 Nm s/rad, clamp 1 Nm. Abduction: kp 2, kd 0.04, clamp
    /// 0.5 Nm. A joint's effective inertia is about 1.2e-3 kg m^2 (armature 1e-3 plus the
    /// links), its passive damping 0.05: kp 4 gives ~58 rad/s, kd 0.08 + 0.05 about critical
    /// damping; the motor saturates at 0.25 rad of error, so a finger pressed 0.25 rad past its
    /// contact squeezes with the full 1 Nm.
    pub const DEFAULT: Self = {
        let mut kp = [4.0; HAND_ACTUATED];
        let mut kd = [0.08; HAND_ACTUATED];
        let mut tau_max = [TAU_MAX_FLEXION_NM; HAND_ACTUATED];
        let mut i = 0;
        while i < HAND_ACTUATED {
            if IS_ABDUCTION[i] {
                kp[i] = 2.0;
                kd[i] = 0.04;
                tau_max[i] = TAU_MAX_ABDUCTION_NM;
            }
            i += 1;
        }
        Self { kp, kd, tau_max }
    };
}

impl Default for HandGains {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandLawConfig {
    pub gains: HandGains,
    /// The newest target older than this (against the hardware state's stamp) -> Hold.
    pub watchdog_timeout_ns: u64,
    /// How fast the setpoint may move toward the target, per joint.
    pub max_rate_rad_s: f64,
    /// The control period the rate limit assumes. Fixed on purpose: a late tick makes the
    /// setpoint slower, never faster.
    pub tick_period_s: f64,
    /// How far a target's stamp may lead the controller's clock; more is refused (one clock,
    /// `CLOCK_MONOTONIC`, on both sides: a lead is only a state's wait plus jitter).
    pub max_stamp_lead_ns: u64,
}

impl Default for HandLawConfig {
    fn default() -> Self {
        Self {
            gains: HandGains::DEFAULT,
            watchdog_timeout_ns: 200_000_000,
            max_rate_rad_s: 3.0,
            tick_period_s: 0.001,
            max_stamp_lead_ns: 5_000_000,
        }
    }
}

/// Why a target was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum TargetRejected {
    #[error("hand target {seq}: non-finite joint angle")]
    NonFinite { seq: u64 },
    #[error("hand target {seq}: stamp older than the target in use")]
    OutOfOrder { seq: u64 },
    #[error(
        "hand target {seq}: stamp {stamp_ns} ns is more than {max_lead_ns} ns ahead of the controller's clock ({now_ns} ns)"
    )]
    FromTheFuture {
        seq: u64,
        stamp_ns: u64,
        now_ns: u64,
        max_lead_ns: u64,
    },
}

/// What the law counted since it started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct HandLawCounters {
    pub accepted: u64,
    pub rejected_non_finite: u64,
    pub rejected_out_of_order: u64,
    /// Stamped more than `max_stamp_lead_ns` ahead of the controller's clock.
    pub rejected_from_the_future: u64,
    /// Targets with at least one joint outside the model's limits (clamped, then used).
    pub clamped: u64,
    /// Ticks whose measured state was not finite (zero torque was commanded).
    pub non_finite_state: u64,
}

/// What one tick computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandTick {
    pub tau_nm: [f64; HAND_ACTUATED],
    /// `Tracking`, `Hold` (no fresh target), or `Braked` (the hardware's own reflex).
    pub mode: ControlMode,
    /// The rate-limited setpoint the PD tracked this tick.
    pub setpoint_rad: [f64; HAND_ACTUATED],
}

/// The hand's control law, one call of [`HandLaw::tick`] per hardware state.
#[derive(Debug, Clone)]
pub struct HandLaw {
    config: HandLawConfig,
    /// The newest accepted target, clamped to the limits.
    goal: [f64; HAND_ACTUATED],
    goal_stamp_ns: Option<u64>,
    setpoint: [f64; HAND_ACTUATED],
    mode: ControlMode,
    counters: HandLawCounters,
}

fn finite(a: &[f64]) -> bool {
    a.iter().all(|v| v.is_finite())
}

/// `q` clamped to the joint limits, a non-finite angle to 0 (inside every joint's range).
fn within_limits(q: &[f64; HAND_ACTUATED]) -> [f64; HAND_ACTUATED] {
    let mut out = [0.0; HAND_ACTUATED];
    for i in 0..HAND_ACTUATED {
        out[i] = if q[i].is_finite() {
            q[i].clamp(Q_MIN[i], Q_MAX[i])
        } else {
            0.0f64.clamp(Q_MIN[i], Q_MAX[i])
        };
    }
    out
}

impl HandLaw {
    /// Starts holding `measured` (the pose the hand is in, clamped to the joint limits), so
    /// taking over causes no jump.
    pub fn new(config: HandLawConfig, measured: &[f64; HAND_ACTUATED]) -> Self {
        let setpoint = within_limits(measured);
        Self {
            config,
            goal: setpoint,
            goal_stamp_ns: None,
            setpoint,
            mode: ControlMode::Hold,
            counters: HandLawCounters::default(),
        }
    }

    /// Takes a target from `hand/target` arriving at `now_ns` on the controller's clock: refused
    /// if any angle is NaN/inf, its stamp is older than the target in use, or it leads `now_ns`
    /// by more than `max_stamp_lead_ns`; clamped to the joint limits otherwise.
    ///
    /// A stamp ahead of `now_ns` by less is kept as `now_ns`: kept as is, one stamp far ahead
    /// would make every later target "older" and wedge the hand in Hold; kept at now, a target
    /// stamped after the controller's clock at the last arrival is always taken.
    pub fn push_target(&mut self, target: &HandTarget, now_ns: u64) -> Result<(), TargetRejected> {
        if !finite(&target.actuated_rad) {
            self.counters.rejected_non_finite += 1;
            return Err(TargetRejected::NonFinite { seq: target.seq });
        }
        let max_lead_ns = self.config.max_stamp_lead_ns;
        if target.stamp_ns > now_ns.saturating_add(max_lead_ns) {
            self.counters.rejected_from_the_future += 1;
            return Err(TargetRejected::FromTheFuture {
                seq: target.seq,
                stamp_ns: target.stamp_ns,
                now_ns,
                max_lead_ns,
            });
        }
        let stamp_ns = target.stamp_ns.min(now_ns);
        if self.goal_stamp_ns.is_some_and(|s| stamp_ns < s) {
            self.counters.rejected_out_of_order += 1;
            return Err(TargetRejected::OutOfOrder { seq: target.seq });
        }
        let mut clamped = false;
        for i in 0..HAND_ACTUATED {
            let q = target.actuated_rad[i].clamp(Q_MIN[i], Q_MAX[i]);
            clamped |= q != target.actuated_rad[i];
            self.goal[i] = q;
        }
        if clamped {
            self.counters.clamped += 1;
        }
        self.goal_stamp_ns = Some(stamp_ns);
        self.counters.accepted += 1;
        Ok(())
    }

    /// One tick on the hardware's state: watchdog, rate limit, PD, clamp.
    pub fn tick(&mut self, state: &HandHardwareState) -> HandTick {
        let q = &state.actuated_rad;
        let dq = &state.actuated_vel_rad_s;
        if !finite(q) || !finite(dq) {
            self.counters.non_finite_state += 1;
            return HandTick {
                tau_nm: [0.0; HAND_ACTUATED],
                mode: ControlMode::Fault,
                setpoint_rad: self.setpoint,
            };
        }
        let braked = state.mode == ControlMode::Braked as u32;
        let fresh = self
            .goal_stamp_ns
            .is_some_and(|s| state.stamp_ns.saturating_sub(s) <= self.config.watchdog_timeout_ns);
        if braked {
            // The hardware holds the hand itself: follow it, so the release causes no jump.
            self.setpoint = *q;
            self.mode = ControlMode::Braked;
        } else if !fresh {
            // Latch the measured pose once when the hold begins; hold it after that. Clamped
            // to the limits: a finger pushed past one is drawn back, never held out there.
            if self.mode != ControlMode::Hold {
                self.setpoint = within_limits(q);
            }
            self.mode = ControlMode::Hold;
        } else {
            // Tracking (also the resume from a hold: the setpoint starts at the held pose). The
            // goal is within the limits and the setpoint moves toward it by at most the rate
            // limit, so it never moves further out (after Braked it starts at the measured q).
            let step = self.config.max_rate_rad_s * self.config.tick_period_s;
            for i in 0..HAND_ACTUATED {
                let delta = (self.goal[i] - self.setpoint[i]).clamp(-step, step);
                self.setpoint[i] += delta;
            }
            self.mode = ControlMode::Tracking;
        }
        // No setpoint-velocity feed-forward: it would step the torque by kd * rate (0.24 Nm)
        // whenever the setpoint starts moving (a resume, a new step target).
        let g = &self.config.gains;
        let mut tau = [0.0; HAND_ACTUATED];
        for i in 0..HAND_ACTUATED {
            let t = g.kp[i] * (self.setpoint[i] - q[i]) - g.kd[i] * dq[i];
            tau[i] = t.clamp(-g.tau_max[i], g.tau_max[i]);
        }
        HandTick {
            tau_nm: tau,
            mode: self.mode,
            setpoint_rad: self.setpoint,
        }
    }

    pub fn mode(&self) -> ControlMode {
        self.mode
    }

    /// The newest accepted target after the clamp.
    pub fn goal(&self) -> &[f64; HAND_ACTUATED] {
        &self.goal
    }

    pub fn setpoint(&self) -> &[f64; HAND_ACTUATED] {
        &self.setpoint
    }

    pub fn counters(&self) -> HandLawCounters {
        self.counters
    }

    pub fn config(&self) -> &HandLawConfig {
        &self.config
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(stamp_ns: u64, q: [f64; HAND_ACTUATED]) -> HandHardwareState {
        HandHardwareState {
            stamp_ns,
            actuated_rad: q,
            mode: ControlMode::Tracking as u32,
            ..Default::default()
        }
    }

    #[test]
    fn nan_and_inf_targets_are_refused_and_counted() {
        let mut law = HandLaw::new(HandLawConfig::default(), &[0.1; 16]);
        let mut t = HandTarget {
            seq: 1,
            stamp_ns: 10,
            actuated_rad: [0.5; 16],
        };
        t.actuated_rad[3] = f64::NAN;
        assert_eq!(
            law.push_target(&t, t.stamp_ns),
            Err(TargetRejected::NonFinite { seq: 1 })
        );
        t.actuated_rad[3] = f64::INFINITY;
        assert!(law.push_target(&t, t.stamp_ns).is_err());
        assert_eq!(law.counters().rejected_non_finite, 2);
        assert_eq!(law.goal(), &[0.1; 16], "the refused target changed nothing");
    }

    #[test]
    fn targets_are_clamped_to_the_joint_limits() {
        let mut law = HandLaw::new(HandLawConfig::default(), &[0.0; 16]);
        law.push_target(
            &HandTarget {
                seq: 1,
                stamp_ns: 0,
                actuated_rad: [5.0; 16],
            },
            0,
        )
        .unwrap();
        assert_eq!(law.goal(), &Q_MAX);
        law.push_target(
            &HandTarget {
                seq: 2,
                stamp_ns: 1,
                actuated_rad: [-5.0; 16],
            },
            1,
        )
        .unwrap();
        assert_eq!(law.goal(), &Q_MIN);
        assert_eq!(law.counters().clamped, 2);
    }

    #[test]
    fn the_setpoint_moves_at_the_rate_limit_and_torques_are_clamped() {
        let mut law = HandLaw::new(HandLawConfig::default(), &[0.0; 16]);
        law.push_target(
            &HandTarget {
                seq: 1,
                stamp_ns: 0,
                actuated_rad: [0.5; 16],
            },
            0,
        )
        .unwrap();
        let mut out = law.tick(&state(1_000_000, [0.0; 16]));
        for _ in 0..99 {
            out = law.tick(&state(1_000_000, [0.0; 16]));
        }
        // 100 ticks at 3 rad/s: 0.3 rad.
        assert!(
            (out.setpoint_rad[5] - 0.3).abs() < 1e-9,
            "{}",
            out.setpoint_rad[5]
        );
        assert_eq!(out.mode, ControlMode::Tracking);
        let far = law.tick(&state(1_000_000, [-1.0; 16]));
        for i in 0..16 {
            assert!(far.tau_nm[i] <= HandGains::DEFAULT.tau_max[i] + 1e-12);
            assert!(far.tau_nm[i] > 0.0);
        }
    }

    #[test]
    fn an_out_of_order_target_is_refused() {
        let mut law = HandLaw::new(HandLawConfig::default(), &[0.0; 16]);
        law.push_target(
            &HandTarget {
                seq: 1,
                stamp_ns: 100,
                actuated_rad: [0.2; 16],
            },
            100,
        )
        .unwrap();
        assert!(
            law.push_target(
                &HandTarget {
                    seq: 2,
                    stamp_ns: 50,
                    actuated_rad: [0.4; 16]
                },
                100
            )
            .is_err()
        );
        assert_eq!(law.counters().rejected_out_of_order, 1);
    }

    #[test]
    fn a_stamp_far_ahead_is_refused_and_one_slightly_ahead_wedges_nothing() {
        let mut law = HandLaw::new(HandLawConfig::default(), &[0.0; 16]);
        let now = 1_000_000_000;
        let lead = law.config().max_stamp_lead_ns;
        let target = |seq, stamp_ns, q| HandTarget {
            seq,
            stamp_ns,
            actuated_rad: [q; 16],
        };
        assert_eq!(
            law.push_target(&target(1, u64::MAX, 0.3), now),
            Err(TargetRejected::FromTheFuture {
                seq: 1,
                stamp_ns: u64::MAX,
                now_ns: now,
                max_lead_ns: lead
            })
        );
        assert!(
            law.push_target(&target(2, now + lead + 1, 0.3), now)
                .is_err()
        );
        assert_eq!(law.counters().rejected_from_the_future, 2);
        assert_eq!(law.goal(), &[0.0; 16]);
        // Within the lead: taken, held as now, so the next tick's target is newer.
        law.push_target(&target(3, now + lead, 0.3), now).unwrap();
        law.push_target(&target(4, now + 1_000_000, 0.25), now + 1_000_000)
            .unwrap();
        assert_eq!(law.goal(), &[0.25; 16]);
        let out = law.tick(&state(now + 1_000_000, [0.0; 16]));
        assert_eq!(out.mode, ControlMode::Tracking);
    }

    #[test]
    fn a_hold_latched_past_a_limit_is_drawn_back_inside() {
        let past = [3.0; 16];
        let mut law = HandLaw::new(HandLawConfig::default(), &past);
        assert_eq!(law.setpoint(), &Q_MAX);
        let out = law.tick(&state(1_000_000, past));
        assert_eq!(out.mode, ControlMode::Hold);
        assert_eq!(out.setpoint_rad, Q_MAX);
        // The PD pulls every joint in, never further out.
        assert!(out.tau_nm.iter().all(|t| *t < 0.0));
    }

    #[test]
    fn coupling_errors_name_the_dip_pip_pairs() {
        let mut j = [0.0; HAND_JOINTS];
        j[6] = 1.0;
        j[7] = 0.8;
        let e = coupling_errors(&j);
        assert!((e[0] - 0.2).abs() < 1e-12);
        assert_eq!(&e[1..], &[0.0; 3]);
    }
}
