//! The world run directly on the library (no processes): model, limits, gravity compensation,
//! torque control, the DIP coupling, the brake reflex, determinism and step cost.

#![allow(clippy::needless_range_loop)]

use mujoco_rs::prelude::*;
use sim::model::{self, ARM_JOINT_NAMES, DIP_PIP, HAND_ACTUATED_NAMES, HAND_JOINT_NAMES};
use sim::world::{ARM_Q_MAX, ARM_Q_MIN, ARM_TAU_MAX, BRAKE_AFTER_STEPS};
use sim::{Scene, World, WorldConfig};
use station_msgs::{
    ArmHardwareState, ArmTorqueCommand, ControlMode, HandActuatorCommand, HandHardwareState,
};
use std::time::Instant;

fn world(scene: Scene, seed: u64) -> World {
    World::new(WorldConfig { scene, seed }).expect("the scene loads")
}

/// A joint-space PD command answering the world's current state.
fn pd(w: &World, target: &[f64; 7], kp: f64, kd: f64, seq: u64) -> ArmTorqueCommand {
    let (q, dq) = (w.arm_q(), w.arm_dq());
    let mut tau = [0.0; 7];
    for i in 0..7 {
        let scale = if i < 4 { 1.0 } else { 0.3 };
        tau[i] = scale * (kp * (target[i] - q[i]) - kd * dq[i]);
    }
    ArmTorqueCommand {
        seq,
        stamp_ns: 0,
        state_seq: w.seq(),
        tau_nm: tau,
    }
}

fn zero(w: &World, seq: u64) -> ArmTorqueCommand {
    ArmTorqueCommand {
        seq,
        stamp_ns: 0,
        state_seq: w.seq(),
        tau_nm: [0.0; 7],
    }
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

fn joint_id(m: &MjModel, name: &str) -> usize {
    m.name_to_id(MjtObjBase::mjOBJ_JOINT, name)
        .unwrap_or_else(|| panic!("joint {name}"))
}

#[test]
fn every_scene_loads_with_its_joints_and_actuators() {
    for scene in Scene::ALL {
        let w = world(scene, 1);
        let m = w.model();
        let hinges = (0..m.ffi().njnt as usize)
            .filter(|&j| m.jnt_type()[j] == MjtJoint::mjJNT_HINGE)
            .count();
        for name in ARM_JOINT_NAMES {
            joint_id(m, name);
        }
        if scene.has_hand() {
            assert_eq!(hinges, 7 + 20, "{scene:?}: 7 arm + 20 hand hinge joints");
            for name in HAND_JOINT_NAMES {
                joint_id(m, name);
            }
            assert_eq!(m.ffi().nu, 7 + 16, "{scene:?}: 7 arm + 16 hand motors");
            assert_eq!(m.ffi().neq, 4, "{scene:?}: one DIP-PIP coupling per finger");
            assert_eq!(
                m.ffi().nsensor,
                5,
                "{scene:?}: one touch sensor per fingertip"
            );
        } else {
            assert_eq!(hinges, 7);
            assert_eq!(m.ffi().nu, 7);
        }
        assert_eq!(m.ffi().opt.timestep, 0.001);
    }
}

#[test]
fn joint_and_torque_limits_match_the_design() {
    let w = world(Scene::Table, 0);
    let m = w.model();
    for (i, name) in ARM_JOINT_NAMES.iter().enumerate() {
        let r = m.jnt_range()[joint_id(m, name)];
        assert_eq!(r, [ARM_Q_MIN[i], ARM_Q_MAX[i]], "{name}");
        let a = m
            .name_to_id(MjtObjBase::mjOBJ_ACTUATOR, &format!("motor{}", i + 1))
            .unwrap();
        assert_eq!(
            m.actuator_ctrlrange()[a],
            [-ARM_TAU_MAX[i], ARM_TAU_MAX[i]],
            "motor{}",
            i + 1
        );
    }
    // docs/architecture.md section 6, spelled out.
    assert_eq!(
        ARM_Q_MAX,
        [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]
    );
    assert_eq!(
        ARM_Q_MIN,
        [
            -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973
        ]
    );
    for name in HAND_ACTUATED_NAMES {
        let a = m.name_to_id(MjtObjBase::mjOBJ_ACTUATOR, &format!("{name}_motor"));
        assert!(a.is_some(), "{name} has a motor");
    }
}

#[test]
fn a_broken_model_is_an_error_not_an_abort() {
    let e = model::load_xml(
        "<mujoco><worldbody><body><joint type=\"nonsense\"/></body></worldbody></mujoco>",
    )
    .expect_err("a bad joint type does not compile");
    assert!(e.to_string().contains("sim model"), "{e}");
}

#[test]
fn zero_torque_with_gravity_compensation_stays_still() {
    let mut w = world(Scene::Table, 3);
    let start = w.site_pos("flange").unwrap();
    for k in 0..2000 {
        let c = zero(&w, k + 1);
        w.command_arm(&c);
        w.step().unwrap();
        assert_eq!(w.arm_mode(), ControlMode::Tracking);
    }
    let drift = dist(start, w.site_pos("flange").unwrap());
    assert!(drift < 1e-3, "flange drifted {:.3} mm in 2 s", drift * 1e3);
}

#[test]
fn a_joint_space_pd_loop_reaches_its_target() {
    let mut w = world(Scene::Arm, 5);
    let target = [0.4, -0.3, -0.3, -1.9, 0.3, 1.9, 0.3];
    for k in 0..3000 {
        let c = pd(&w, &target, 200.0, 30.0, k + 1);
        w.command_arm(&c);
        w.step().unwrap();
    }
    let q = w.arm_q();
    for i in 0..7 {
        assert!(
            (q[i] - target[i]).abs() < 0.01,
            "joint {} at {:.4}, target {:.4}",
            i + 1,
            q[i],
            target[i]
        );
    }
    let mut s = ArmHardwareState::default();
    w.arm_state(&mut s);
    assert_eq!(s.seq, 3000);
    assert_eq!(s.applied_command_seq, 3000);
    assert_eq!(s.mode, ControlMode::Tracking as u32);
}

#[test]
fn the_dip_follows_the_pip() {
    let mut w = world(Scene::Table, 2);
    let pip = HAND_ACTUATED_NAMES
        .iter()
        .position(|n| *n == "index_pip")
        .unwrap();
    let m = w.model();
    let (dip_q, pip_q) = {
        let (d, p) = DIP_PIP[0];
        (
            m.jnt_qposadr()[joint_id(m, d)] as usize,
            m.jnt_qposadr()[joint_id(m, p)] as usize,
        )
    };
    let mut hs = HandHardwareState::default();
    let mut worst: f64 = 0.0;
    for k in 0..1500u64 {
        let target = 1.2 * (k as f64 / 1000.0).min(1.0);
        w.hand_state(&mut hs);
        let mut tau = [0.0; 16];
        for i in 0..16 {
            let goal = if i == pip { target } else { 0.0 };
            tau[i] = 0.8 * (goal - hs.actuated_rad[i]) - 0.02 * hs.actuated_vel_rad_s[i];
        }
        w.command_hand(&HandActuatorCommand {
            seq: k + 1,
            stamp_ns: 0,
            state_seq: w.seq(),
            tau_nm: tau,
        });
        w.command_arm(&zero(&w, k + 1));
        w.step().unwrap();
        let q = w.data().qpos();
        worst = worst.max((q[dip_q] - q[pip_q]).abs());
    }
    w.hand_state(&mut hs);
    let q = w.data().qpos();
    assert!(q[pip_q] > 1.0, "the PIP moved to {:.3}", q[pip_q]);
    assert!(worst < 0.05, "|q_dip - q_pip| reached {worst:.4} rad");
    assert_eq!(w.hand_mode(), ControlMode::Tracking);
    assert_eq!(hs.joints_rad[7], q[dip_q], "joints_rad[7] is index_dip");
}

#[test]
fn the_brake_reflex_holds_and_releases_on_a_fresh_command() {
    let mut w = world(Scene::Table, 4);
    // The hardware starts braked until its first command.
    assert_eq!(w.arm_mode(), ControlMode::Braked);
    // Move for 0.5 s, then the controller goes silent while the arm is moving.
    let target = [0.5, -0.5, 0.2, -2.0, 0.2, 1.8, 0.5];
    let mut seq = 0;
    for _ in 0..500 {
        seq += 1;
        let c = pd(&w, &target, 150.0, 10.0, seq);
        w.command_arm(&c);
        w.step().unwrap();
    }
    let speed: f64 = w.arm_dq().iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(
        speed > 0.05,
        "the arm is moving when commands stop ({speed:.3} rad/s)"
    );
    let stopped_at = w.seq();
    let mut state = ArmHardwareState::default();
    let mut braked_at = None;
    let mut flange_at_brake = [0.0; 3];
    for _ in 0..2000 {
        w.step().unwrap();
        w.arm_state(&mut state);
        if braked_at.is_none() && state.mode == ControlMode::Braked as u32 {
            braked_at = Some(state.seq);
            flange_at_brake = w.site_pos("flange").unwrap();
        }
    }
    let braked_at = braked_at.expect("the arm braked");
    // The last command was applied at the step from state `stopped_at - 1`; 20 steps later the
    // arm brakes, and the state after that step is the first to say so.
    assert_eq!(
        braked_at - stopped_at,
        BRAKE_AFTER_STEPS,
        "brakes 20 ms after the last command"
    );
    assert_eq!(state.applied_command_seq, seq);
    let held = dist(flange_at_brake, w.site_pos("flange").unwrap());
    assert!(
        held < 0.005,
        "flange moved {:.2} mm after braking",
        held * 1e3
    );
    assert!(w.arm_dq().iter().all(|v| v.abs() < 1e-3), "at rest");

    // A late command computed from a state before the brake does not release it...
    seq += 1;
    w.command_arm(&ArmTorqueCommand {
        seq,
        stamp_ns: 0,
        state_seq: stopped_at,
        tau_nm: [0.0; 7],
    });
    w.step().unwrap();
    assert_eq!(w.arm_mode(), ControlMode::Braked);
    // ...one that answers a braked state does.
    seq += 1;
    let c = zero(&w, seq);
    w.command_arm(&c);
    w.step().unwrap();
    assert_eq!(w.arm_mode(), ControlMode::Tracking);
    w.arm_state(&mut state);
    assert_eq!(state.applied_command_seq, seq);
}

fn run_seeded(seed: u64, steps: u64) -> (ArmHardwareState, HandHardwareState, Vec<f64>) {
    let mut w = world(Scene::Bread, seed);
    let target = [0.3, 0.1, 0.0, -2.0, 0.0, 2.0, 0.6];
    for k in 0..steps {
        let c = pd(&w, &target, 100.0, 20.0, k + 1);
        w.command_arm(&c);
        let mut tau = [0.0; 16];
        tau[5] = 0.2;
        w.command_hand(&HandActuatorCommand {
            seq: k + 1,
            stamp_ns: 0,
            state_seq: w.seq(),
            tau_nm: tau,
        });
        w.step().unwrap();
    }
    let (mut a, mut h) = (ArmHardwareState::default(), HandHardwareState::default());
    w.arm_state(&mut a);
    w.hand_state(&mut h);
    (a, h, w.data().qpos().to_vec())
}

#[test]
fn the_same_seed_gives_identical_states() {
    let (a1, h1, q1) = run_seeded(11, 500);
    let (a2, h2, q2) = run_seeded(11, 500);
    assert_eq!(a1, a2);
    assert_eq!(h1, h2);
    assert_eq!(q1, q2, "bit-identical world state");
    let (a3, _, q3) = run_seeded(12, 500);
    assert_ne!(q1, q3, "another seed gives another world");
    assert_ne!(a1.q_rad, a3.q_rad);
}

#[test]
fn seeds_move_the_start_pose_and_the_objects() {
    let (w1, w2) = (world(Scene::Bread, 1), world(Scene::Bread, 2));
    assert_ne!(w1.arm_q(), w2.arm_q());
    assert_ne!(w1.body_pos("bread"), w2.body_pos("bread"));
    assert_ne!(w1.body_pos("basket"), w2.body_pos("basket"));
    for seed in 0..20 {
        let w = world(Scene::Bread, seed);
        let q = w.arm_q();
        for i in 0..7 {
            assert!(q[i] > ARM_Q_MIN[i] && q[i] < ARM_Q_MAX[i]);
        }
        // Nothing of the robot starts touching the table or the objects.
        let d = w.data().ffi();
        let m = w.model();
        for c in 0..d.ncon as usize {
            let con = &w.data().contact()[c];
            let robot = |g: i32| m.geom_contype()[g as usize] == 2;
            assert!(
                !robot(con.geom[0]) && !robot(con.geom[1]),
                "seed {seed}: robot in contact at start"
            );
        }
    }
}

fn ms_per_step(scene: Scene, steps: u64) -> f64 {
    let mut w = world(scene, 0);
    let target = [0.3, 0.1, 0.0, -2.0, 0.0, 2.0, 0.6];
    let start = Instant::now();
    for k in 0..steps {
        let c = pd(&w, &target, 100.0, 20.0, k + 1);
        w.command_arm(&c);
        w.step().unwrap();
    }
    start.elapsed().as_secs_f64() * 1e3 / steps as f64
}

#[test]
fn step_cost() {
    let arm = ms_per_step(Scene::Arm, 3000);
    let bread = ms_per_step(Scene::Bread, 3000);
    let bottles = ms_per_step(Scene::Bottles, 3000);
    eprintln!(
        "sim step cost: arm alone {arm:.4} ms, arm+hand+bread {bread:.4} ms, arm+hand+bottles {bottles:.4} ms per 1 ms step"
    );
    // Generous: a 1 kHz world must fit in its tick even on a noisy shared machine.
    assert!(
        bread < 1.0,
        "arm+hand+bread takes {bread:.3} ms per 1 ms step"
    );
}

#[test]
fn fingertip_touch_sensors_feel_the_table() {
    let mut w = world(Scene::Table, 0);
    // A pose that puts the fingertips ~1.5 cm below the table top: the PD presses them on it.
    let target = [0.0, 0.4, 0.0, -2.4, 0.0, 1.927, 0.785];
    let mut hs = HandHardwareState::default();
    for k in 0..2500 {
        let c = pd(&w, &target, 150.0, 25.0, k + 1);
        w.command_arm(&c);
        w.step().unwrap();
    }
    w.hand_state(&mut hs);
    let total: f64 = hs.fingertip_force_n.iter().sum();
    assert!(total > 1.0, "fingertip forces {:?}", hs.fingertip_force_n);
    assert!(hs.fingertip_force_n.iter().all(|f| *f >= 0.0));
    // Before the press, nothing is touched.
    let mut fresh = world(Scene::Table, 0);
    fresh.step().unwrap();
    fresh.hand_state(&mut hs);
    assert_eq!(hs.fingertip_force_n, [0.0; 5]);
}
