//! An in-process rig: the sim `World` stepped by hand, the hand law (and optionally the arm's
//! impedance pipeline) answering every state, stamped with sim time (1 ms per step).

#![allow(dead_code)]

use arm_control::nalgebra::{Isometry3, UnitQuaternion, Vector3};
use arm_control::{
    ArmControlPipeline, CartesianTarget, ImpedanceGains, PipelineConfig, StampedTarget, Vector7,
};
use hand::{HandLaw, HandLawConfig, HandTick};
use sim::{Scene, World, WorldConfig};
use station_msgs::{
    ArmHardwareState, ArmTorqueCommand, HandActuatorCommand, HandHardwareState, HandTarget,
};

pub const STEP_NS: u64 = 1_000_000;

pub struct Rig {
    pub world: World,
    pub law: HandLaw,
    pub arm: ArmControlPipeline,
    pub hand_state: HandHardwareState,
    pub arm_state: ArmHardwareState,
    pub last_tick: Option<HandTick>,
    seq: u64,
    target_seq: u64,
}

impl Rig {
    pub fn new(scene: Scene, seed: u64) -> Self {
        Self::with_config(scene, seed, HandLawConfig::default())
    }

    pub fn with_config(scene: Scene, seed: u64, config: HandLawConfig) -> Self {
        let world = World::new(WorldConfig { scene, seed }).expect("the scene loads");
        let mut hand_state = HandHardwareState::default();
        assert!(world.hand_state(&mut hand_state));
        let mut arm_state = ArmHardwareState::default();
        world.arm_state(&mut arm_state);
        let mut arm_config = PipelineConfig::default();
        // Targets are stamped with the time they are to be reached and sent every tick.
        arm_config.setpoints.playback_delay_ns = 0;
        let q = Vector7::from_column_slice(&arm_state.q_rad);
        let arm = ArmControlPipeline::new(arm_config, &q, &Vector7::zeros()).unwrap();
        Self {
            law: HandLaw::new(config, &hand_state.actuated_rad),
            world,
            arm,
            hand_state,
            arm_state,
            last_tick: None,
            seq: 0,
            target_seq: 0,
        }
    }

    /// Sim time of the current state, ns.
    pub fn now_ns(&self) -> u64 {
        self.world.seq() * STEP_NS
    }

    /// A hand target stamped now.
    pub fn target(&mut self, q: [f64; 16]) -> HandTarget {
        self.target_seq += 1;
        HandTarget {
            seq: self.target_seq,
            stamp_ns: self.now_ns(),
            actuated_rad: q,
        }
    }

    pub fn flange(&self) -> Isometry3<f64> {
        self.arm
            .kinematics()
            .flange_in_base(&Vector7::from_column_slice(&self.arm_state.q_rad))
    }

    /// One tick: answer the current states (hand law; arm pipeline toward `arm_goal`, or hold
    /// where it is), step the world, read the new states.
    pub fn step(&mut self, hand_target: Option<[f64; 16]>, arm_goal: Option<Isometry3<f64>>) {
        let now = self.now_ns();
        if let Some(q) = hand_target {
            let t = self.target(q);
            let _ = self.law.push_target(&t, now);
        }
        self.hand_state.stamp_ns = now;
        let out = self.law.tick(&self.hand_state);
        self.seq += 1;
        self.world.command_hand(&HandActuatorCommand {
            seq: self.seq,
            stamp_ns: now,
            state_seq: self.hand_state.seq,
            tau_nm: out.tau_nm,
        });
        self.last_tick = Some(out);
        let q = Vector7::from_column_slice(&self.arm_state.q_rad);
        let dq = Vector7::from_column_slice(&self.arm_state.dq_rad_s);
        if let Some(goal) = arm_goal {
            let _ = self.arm.push_target(
                StampedTarget {
                    stamp_ns: now,
                    target: CartesianTarget::new(goal, ImpedanceGains::DEFAULT),
                },
                now,
            );
        }
        let arm_out = self.arm.tick(now, &q, &dq, None);
        self.world.command_arm(&ArmTorqueCommand {
            seq: self.seq,
            stamp_ns: now,
            state_seq: self.arm_state.seq,
            tau_nm: arm_out.torque_nm,
        });
        self.world.step().expect("the sim stays stable");
        self.world.hand_state(&mut self.hand_state);
        self.world.arm_state(&mut self.arm_state);
        self.hand_state.stamp_ns = self.now_ns();
        self.arm_state.stamp_ns = self.now_ns();
    }
}

/// Smoothstep from `a` to `b` as `s` goes 0..1 (position lerp, rotation slerp).
pub fn blend(a: &Isometry3<f64>, b: &Isometry3<f64>, s: f64) -> Isometry3<f64> {
    let s = s.clamp(0.0, 1.0);
    let s = s * s * (3.0 - 2.0 * s);
    let t = a.translation.vector.lerp(&b.translation.vector, s);
    let r = a.rotation.slerp(&b.rotation, s);
    Isometry3::from_parts(t.into(), r)
}

/// A rotation from its three column axes.
pub fn rotation_from_axes(
    x: Vector3<f64>,
    y: Vector3<f64>,
    z: Vector3<f64>,
) -> UnitQuaternion<f64> {
    let m = arm_control::nalgebra::Matrix3::from_columns(&[x, y, z]);
    UnitQuaternion::from_rotation_matrix(&arm_control::nalgebra::Rotation3::from_matrix_unchecked(
        m,
    ))
}
