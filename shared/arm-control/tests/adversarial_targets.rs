//! The arm pipeline driven by random and adversarial target streams (NaN, infinities, huge
//! values, stamps in the past, ahead, far ahead, reordered, repeated, long gaps) against a
//! 7-DoF double integrator (the closed-loop tests' plant). Every tick the torque and rate limits
//! hold; after any stream a valid target stamped now is taken at once and is the active target
//! (tracked, not held) by the next tick.

use arm_control::nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use arm_control::{
    ArmControlPipeline, CartesianTarget, ControlMode, ImpedanceGains, PandaKinematics,
    PipelineConfig, Q_MAX, Q_MIN, StampedTarget, TAU_MAX, Vector7,
};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

const MS: u64 = 1_000_000;
/// The controller's clock at the first tick: room for stamps in the past.
const START_NS: u64 = 10_000 * MS;
/// Effective link inertias about each joint axis near the ready pose, kg m^2.
const JOINT_INERTIA: [f64; 7] = [0.55, 1.9, 0.45, 0.9, 0.15, 0.15, 0.11];
const READY_Q: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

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

/// Mostly a value of the typical size, sometimes what a broken publisher sends: with twelve
/// numbers in a target, about half the targets are valid and half carry a bad value or two.
fn hostile(typical: f64) -> impl Strategy<Value = f64> {
    prop_oneof![
        100 => -typical..typical,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => -1e12..1e12f64,
        1 => Just(f64::MAX),
        1 => Just(0.0),
    ]
}

#[derive(Debug, Clone)]
struct Target {
    stamp: Stamp,
    /// From the start pose, m.
    offset_m: [f64; 3],
    /// Normalised into the rotation (a zero or NaN one gives a non-finite target).
    quaternion_wxyz: [f64; 4],
    /// translational stiffness and damping, rotational stiffness and damping, nullspace.
    gains: [f64; 5],
}

fn target() -> impl Strategy<Value = Target> {
    (
        stamp(),
        [hostile(0.4), hostile(0.4), hostile(0.4)],
        [hostile(1.0), hostile(1.0), hostile(1.0), hostile(1.0)],
        [
            hostile(8000.0),
            hostile(500.0),
            hostile(400.0),
            hostile(40.0),
            hostile(200.0),
        ],
    )
        .prop_map(|(stamp, offset_m, quaternion_wxyz, gains)| Target {
            stamp,
            offset_m,
            quaternion_wxyz,
            gains,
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
        prop_oneof![9 => 1..40u32, 1 => 100..400u32],
    )
        .prop_map(|(targets, ticks_after)| Burst {
            targets,
            ticks_after,
        })
}

/// The pipeline on a simulated arm, checking the limits at every tick.
struct Rig {
    config: PipelineConfig,
    kinematics: PandaKinematics,
    pipeline: ArmControlPipeline,
    q: Vector7,
    dq: Vector7,
    now_ns: u64,
    start: Isometry3<f64>,
    last_stamp_ns: u64,
    previous_torque: Vector7,
    previous_commanded: CartesianTarget,
    mode: ControlMode,
}

impl Rig {
    fn new() -> Self {
        let config = PipelineConfig::default();
        let q = Vector7::from(READY_Q);
        let pipeline = ArmControlPipeline::new(config, &q, &Vector7::zeros())
            .expect("the default config is valid");
        let start = config.kinematics.tcp_in_base(&q);
        Self {
            config,
            kinematics: config.kinematics,
            pipeline,
            q,
            dq: Vector7::zeros(),
            now_ns: START_NS,
            start,
            last_stamp_ns: START_NS,
            previous_torque: Vector7::zeros(),
            previous_commanded: CartesianTarget::new(start, config.gains),
            mode: ControlMode::Hold,
        }
    }

    fn stamp_ns(&self, stamp: &Stamp) -> u64 {
        match *stamp {
            Stamp::Now => self.now_ns,
            Stamp::Past(d) => self.now_ns.saturating_sub(d),
            Stamp::Ahead(d) | Stamp::FarAhead(d) => self.now_ns.saturating_add(d),
            Stamp::Max => u64::MAX,
            Stamp::Zero => 0,
            Stamp::RepeatLast => self.last_stamp_ns,
            Stamp::BeforeLast(d) => self.last_stamp_ns.saturating_sub(d),
        }
    }

    fn send(&mut self, t: &Target) {
        let stamp_ns = self.stamp_ns(&t.stamp);
        self.last_stamp_ns = stamp_ns;
        let [w, x, y, z] = t.quaternion_wxyz;
        let position = self.start.translation.vector + Vector3::from(t.offset_m);
        let [ts, td, rs, rd, ns] = t.gains;
        let target = CartesianTarget::new(
            Isometry3::from_parts(
                Translation3::from(position),
                UnitQuaternion::new_normalize(Quaternion::new(w, x, y, z)),
            ),
            ImpedanceGains {
                translational_stiffness: ts,
                translational_damping: td,
                rotational_stiffness: rs,
                rotational_damping: rd,
                nullspace_stiffness: ns,
            },
        );
        // Refusals are the point here; the limits are checked at the tick.
        let _ = self
            .pipeline
            .push_target(StampedTarget { stamp_ns, target }, self.now_ns);
    }

    /// One 1 ms tick: the law's torque on the plant, every limit checked.
    fn tick(&mut self) -> Result<(), TestCaseError> {
        let (_, jacobian) = self.kinematics.tcp_pose_and_jacobian(&self.q);
        let out = self.pipeline.tick(self.now_ns, &self.q, &self.dq, None);
        let tau = Vector7::from(out.torque_nm);
        let step_nm = self.config.impedance.max_torque_step_nm;
        let margin = self.config.impedance.joint_limit_repulsion.margin_rad;
        for i in 0..7 {
            let (t, before) = (tau[i], self.previous_torque[i]);
            prop_assert!(t.is_finite() && t.abs() <= TAU_MAX[i], "joint {i}: {t} Nm");
            prop_assert!(
                (t - before).abs() <= step_nm + 1e-12,
                "joint {i}: {before} -> {t}"
            );
            // Near (or past) a limit the torque never pushes further out: an outward torque
            // only decays, at the rate limit.
            if Q_MAX[i] - self.q[i] <= margin {
                prop_assert!(
                    t <= (before - step_nm).max(0.0) + 1e-12,
                    "joint {i} out: {t}"
                );
            }
            if self.q[i] - Q_MIN[i] <= margin {
                prop_assert!(
                    t >= (before + step_nm).min(0.0) - 1e-12,
                    "joint {i} out: {t}"
                );
            }
        }
        self.check_commanded(&out.commanded, &jacobian)?;
        self.previous_torque = tau;
        self.previous_commanded = out.commanded;
        self.mode = out.mode;
        for i in 0..7 {
            self.dq[i] += tau[i] / JOINT_INERTIA[i] * 1e-3;
            self.q[i] += self.dq[i] * 1e-3;
        }
        self.now_ns += MS;
        Ok(())
    }

    /// The guard's output: finite, in the box, inside the cone (or turning in), within the
    /// Cartesian speed limits and the joint speeds its step needs within their limit.
    fn check_commanded(
        &self,
        commanded: &CartesianTarget,
        jacobian: &arm_control::Matrix6x7,
    ) -> Result<(), TestCaseError> {
        let guard = &self.config.guard;
        let pose = &commanded.ee_in_base;
        let before = &self.previous_commanded.ee_in_base;
        prop_assert!(commanded.is_valid());
        prop_assert!(guard.workspace.contains(&pose.translation.vector));
        let step_m = (pose.translation.vector - before.translation.vector).norm();
        let step_rad = pose.rotation.angle_to(&before.rotation);
        let dt = guard.tick_period_s;
        prop_assert!(step_m <= guard.max_linear_speed_m_per_s * dt + 1e-12);
        prop_assert!(step_rad <= guard.max_angular_speed_rad_per_s * dt + 1e-9);
        let cone = &guard.orientation;
        let angle = cone.angle_rad(&pose.rotation);
        prop_assert!(
            angle <= cone.max_angle_rad() + 1e-5 || angle <= cone.angle_rad(&before.rotation),
            "approach axis {angle} rad from the cone's centre"
        );
        let angular = (pose.rotation * before.rotation.inverse()).scaled_axis() / dt;
        let linear = (pose.translation.vector - before.translation.vector) / dt;
        let twist = arm_control::nalgebra::Vector6::new(
            linear.x, linear.y, linear.z, angular.x, angular.y, angular.z,
        );
        let ratio = arm_control::joint_limits::commanded_joint_speed_ratio(
            jacobian,
            &twist,
            guard.max_joint_speed_fraction,
        )
        .expect("a finite arm state");
        prop_assert!(ratio <= 1.0 + 1e-9, "joint speed {ratio} of the limit");
        Ok(())
    }
}

fn config() -> Config {
    Config {
        cases: 32,
        // Every run draws the same streams, so a failure on CI replays here.
        rng_seed: RngSeed::Fixed(0x5AFE_A4E5),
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
        let valid = StampedTarget {
            stamp_ns: rig.now_ns,
            target: CartesianTarget::new(rig.start, ImpedanceGains::DEFAULT),
        };
        prop_assert_eq!(rig.pipeline.push_target(valid, rig.now_ns), Ok(()));
        rig.tick()?;
        prop_assert_eq!(rig.pipeline.setpoints().newest(), Some(&valid));
        prop_assert_eq!(rig.mode, ControlMode::Track);
        rig.tick()?;
        prop_assert_eq!(rig.mode, ControlMode::Track);
    }
}
