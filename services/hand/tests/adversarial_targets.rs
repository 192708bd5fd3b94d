//! The hand law driven by random and adversarial target streams (NaN, infinities, huge angles,
//! stamps in the past, ahead, far ahead, reordered, repeated, long gaps) against one inertia and
//! damper per joint (the model's 1.2e-3 kg m^2 and 0.05 Nm s/rad). Every tick the torque clamp,
//! the joint limits and the setpoint's rate limit hold; after any stream a valid target stamped
//! now is taken at once and tracked by the next tick.

use hand::{HandLaw, HandLawConfig, Q_MAX, Q_MIN};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use station_msgs::{ControlMode, HAND_ACTUATED, HandHardwareState, HandTarget};

const MS: u64 = 1_000_000;
/// The controller's clock at the first tick: room for stamps in the past.
const START_NS: u64 = 10_000 * MS;
const JOINT_INERTIA: f64 = 1.2e-3;
const PASSIVE_DAMPING: f64 = 0.05;

/// A target's stamp, relative to the controller's clock or to the last stamp sent.
#[derive(Debug, Clone)]
enum Stamp {
    Now,
    Past(u64),
    /// Within the lead the controller allows.
    Ahead(u64),
    FarAhead(u64),
    Max,
    Zero,
    RepeatLast,
    BeforeLast(u64),
}

fn stamp() -> impl Strategy<Value = Stamp> {
    prop_oneof![
        4 => Just(Stamp::Now),
        2 => (1..2_000 * MS).prop_map(Stamp::Past),
        2 => (1..5 * MS).prop_map(Stamp::Ahead),
        2 => (5 * MS + 1..1_000_000 * MS).prop_map(Stamp::FarAhead),
        1 => Just(Stamp::Max),
        1 => Just(Stamp::Zero),
        1 => Just(Stamp::RepeatLast),
        1 => (1..100 * MS).prop_map(Stamp::BeforeLast),
    ]
}

/// Mostly an angle a hand can reach (and a little past its limits), sometimes what a broken
/// publisher sends: with sixteen angles, about half the targets are valid.
fn angle() -> impl Strategy<Value = f64> {
    prop_oneof![
        150 => -0.6..2.0f64,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -1e12..1e12f64,
        1 => Just(f64::MAX),
    ]
}

#[derive(Debug, Clone)]
struct Target {
    stamp: Stamp,
    actuated_rad: [f64; HAND_ACTUATED],
}

fn target() -> impl Strategy<Value = Target> {
    (stamp(), prop::array::uniform16(angle())).prop_map(|(stamp, actuated_rad)| Target {
        stamp,
        actuated_rad,
    })
}

/// Targets that arrive at one tick, then ticks without any (a long gap beyond the watchdog
/// now and then).
#[derive(Debug, Clone)]
struct Burst {
    targets: Vec<Target>,
    ticks_after: u32,
}

fn burst() -> impl Strategy<Value = Burst> {
    (
        prop::collection::vec(target(), 0..4),
        prop_oneof![9 => 1..40u32, 1 => 200..500u32],
    )
        .prop_map(|(targets, ticks_after)| Burst {
            targets,
            ticks_after,
        })
}

/// The law on a simulated hand, checking the limits at every tick.
struct Rig {
    law: HandLaw,
    state: HandHardwareState,
    seq: u64,
    last_stamp_ns: u64,
    previous_setpoint: [f64; HAND_ACTUATED],
    mode: ControlMode,
}

impl Rig {
    fn new() -> Self {
        let q = [0.2; HAND_ACTUATED];
        let law = HandLaw::new(HandLawConfig::default(), &q);
        Self {
            previous_setpoint: *law.setpoint(),
            law,
            state: HandHardwareState {
                stamp_ns: START_NS,
                actuated_rad: q,
                mode: ControlMode::Tracking as u32,
                ..Default::default()
            },
            seq: 0,
            last_stamp_ns: START_NS,
            mode: ControlMode::Hold,
        }
    }

    fn now_ns(&self) -> u64 {
        self.state.stamp_ns
    }

    fn stamp_ns(&self, stamp: &Stamp) -> u64 {
        let now = self.now_ns();
        match *stamp {
            Stamp::Now => now,
            Stamp::Past(d) => now.saturating_sub(d),
            Stamp::Ahead(d) | Stamp::FarAhead(d) => now.saturating_add(d),
            Stamp::Max => u64::MAX,
            Stamp::Zero => 0,
            Stamp::RepeatLast => self.last_stamp_ns,
            Stamp::BeforeLast(d) => self.last_stamp_ns.saturating_sub(d),
        }
    }

    fn send(&mut self, t: &Target) {
        self.seq += 1;
        let stamp_ns = self.stamp_ns(&t.stamp);
        self.last_stamp_ns = stamp_ns;
        // Refusals are the point here; the limits are checked at the tick.
        let _ = self.law.push_target(
            &HandTarget {
                seq: self.seq,
                stamp_ns,
                actuated_rad: t.actuated_rad,
            },
            self.now_ns(),
        );
    }

    /// One 1 ms tick: the law's torque on the plant, every limit checked.
    fn tick(&mut self) -> Result<(), TestCaseError> {
        let out = self.law.tick(&self.state);
        let config = *self.law.config();
        let max_step = config.max_rate_rad_s * config.tick_period_s;
        for i in 0..HAND_ACTUATED {
            let tau = out.tau_nm[i];
            let setpoint = out.setpoint_rad[i];
            let goal = self.law.goal()[i];
            prop_assert!(tau.is_finite() && tau.abs() <= config.gains.tau_max[i]);
            prop_assert!(
                (Q_MIN[i]..=Q_MAX[i]).contains(&setpoint),
                "joint {i}: {setpoint}"
            );
            prop_assert!(
                (Q_MIN[i]..=Q_MAX[i]).contains(&goal),
                "joint {i} goal: {goal}"
            );
            // Tracking moves the setpoint at the rate limit; a hold latches the measured pose.
            if out.mode == ControlMode::Tracking {
                let step = (setpoint - self.previous_setpoint[i]).abs();
                prop_assert!(step <= max_step + 1e-12, "joint {i} stepped {step} rad");
            }
        }
        self.previous_setpoint = out.setpoint_rad;
        self.mode = out.mode;
        let dt = 1e-3;
        for i in 0..HAND_ACTUATED {
            let dq = &mut self.state.actuated_vel_rad_s[i];
            *dq += (out.tau_nm[i] - PASSIVE_DAMPING * *dq) / JOINT_INERTIA * dt;
            self.state.actuated_rad[i] += *dq * dt;
        }
        self.state.stamp_ns += MS;
        Ok(())
    }
}

fn config() -> Config {
    Config {
        cases: 256,
        // Every run draws the same streams, so a failure on CI replays here.
        rng_seed: RngSeed::Fixed(0x5AFE_4A4D),
        failure_persistence: None,
        ..Config::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn no_target_stream_breaks_a_limit_or_keeps_a_fresh_target_out(
        bursts in prop::collection::vec(burst(), 1..30)
    ) {
        let mut rig = Rig::new();
        for burst in &bursts {
            for t in &burst.targets {
                rig.send(t);
            }
            for _ in 0..burst.ticks_after {
                rig.tick()?;
            }
        }
        // A valid target stamped now: taken at once, tracked from the next tick.
        let valid = [0.3; HAND_ACTUATED];
        rig.seq += 1;
        let target = HandTarget { seq: rig.seq, stamp_ns: rig.now_ns(), actuated_rad: valid };
        prop_assert_eq!(rig.law.push_target(&target, rig.now_ns()), Ok(()));
        prop_assert_eq!(rig.law.goal(), &valid);
        rig.tick()?;
        prop_assert_eq!(rig.mode, ControlMode::Tracking);
        rig.tick()?;
        prop_assert_eq!(rig.mode, ControlMode::Tracking);
        prop_assert_eq!(rig.law.goal(), &valid);
    }
}
