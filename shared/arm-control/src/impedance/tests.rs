use super::*;
use crate::test_rng::TestRng;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use crate::limits::{Q_MAX, Q_MIN};

fn home_q() -> Vector7 {
    Vector7::from([0.0, 0.0, 0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, FRAC_PI_4])
}

fn controller_at(q: &Vector7) -> (ImpedanceController, ArmKinematicState) {
    let state = ArmKinematicState::from_joints(&PandaKinematics::default(), q, &Vector7::zeros());
    let controller = ImpedanceController::new(
        ImpedanceConfig::default(),
        q,
        &state.ee_in_base,
        ImpedanceGains::DEFAULT,
    )
    .expect("default config is valid");
    (controller, state)
}

fn shifted(pose: &Isometry3<f64>, offset_m: Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(pose.translation.vector + offset_m),
        pose.rotation,
    )
}

#[test]
fn holding_the_present_pose_commands_zero_torque() {
    let mut rng = TestRng::new(3);
    for _ in 0..20 {
        let q = Vector7::from_fn(|i, _| rng.uniform(Q_MIN[i] + 0.2, Q_MAX[i] - 0.2));
        let (mut controller, state) = controller_at(&q);
        let target = CartesianTarget::new(state.ee_in_base, ImpedanceGains::DEFAULT);
        let tau = controller.step(&state, &target);
        assert!(tau.iter().all(|t| t.abs() < 1e-9), "{tau:?}");
    }
}

#[test]
fn position_and_orientation_errors_are_clipped_per_axis() {
    let desired =
        Isometry3::from_parts(Translation3::new(0.4, 0.0, 0.4), UnitQuaternion::identity());
    let current = Isometry3::from_parts(
        Translation3::new(0.5, -0.003, 0.38),
        UnitQuaternion::from_euler_angles(0.5, -0.04, 0.0),
    );
    let e = clipped_pose_error(&current, &desired, 0.01, 0.05);
    assert!(
        (e[0] - 0.01).abs() < 1e-15 && (e[1] + 0.003).abs() < 1e-15 && (e[2] + 0.01).abs() < 1e-15
    );
    assert!((e[3] - 0.05).abs() < 1e-15, "{e}");
    assert!(e[4].abs() < 0.05 && e[4] < 0.0, "{e}");
}

#[test]
fn torque_saturates_with_the_error_clip() {
    // A target 2 cm and one 20 cm away give the same law torque: the error is clipped to 1 cm.
    let (controller, state) = controller_at(&home_q());
    let mut near = controller.clone();
    let mut far = controller;
    near.filtered_ee_in_base = shifted(&state.ee_in_base, Vector3::new(0.02, 0.0, 0.0));
    far.filtered_ee_in_base = shifted(&state.ee_in_base, Vector3::new(0.2, 0.0, 0.0));
    let near_tau = near.law_torque(&state);
    let far_tau = far.law_torque(&state);
    assert!((near_tau - far_tau).amax() < 1e-12);
    // And it is J^T (K * 1 cm) along x (the nullspace term vanishes at the posture, dq = 0).
    let expected = state.jacobian_in_base.transpose() * Vector6::new(20.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    assert!(
        (near_tau - expected).amax() < 1e-9,
        "{near_tau} vs {expected}"
    );
}

#[test]
fn the_filter_moves_the_target_half_a_percent_per_tick() {
    let (mut controller, state) = controller_at(&home_q());
    let start = state.ee_in_base.translation.vector;
    let target = CartesianTarget::new(
        shifted(&state.ee_in_base, Vector3::new(0.1, 0.0, 0.0)),
        ImpedanceGains::DEFAULT,
    );
    controller.step(&state, &target);
    let moved = controller.filtered_target().ee_in_base.translation.vector - start;
    assert!((moved - Vector3::new(0.0005, 0.0, 0.0)).norm() < 1e-15);
}

#[test]
fn torque_rate_and_magnitude_limits_hold_under_random_inputs() {
    let mut rng = TestRng::new(0xBADC0DE);
    let kinematics = PandaKinematics::default();
    let (mut controller, _) = controller_at(&home_q());
    let mut previous = Vector7::from(controller.previous_torque());
    for tick in 0..100_000 {
        let q = Vector7::from_fn(|i, _| {
            rng.uniform(Q_MIN[i] - 0.3, Q_MAX[i] + 0.3)
                + if rng.unit() < 0.01 { f64::NAN } else { 0.0 }
        });
        let dq = Vector7::from_fn(|_, _| rng.hostile(5.0));
        let coriolis = if rng.unit() < 0.5 {
            Some(Vector7::from_fn(|_, _| rng.hostile(50.0)))
        } else {
            None
        };
        let state = ArmKinematicState::from_joints(&kinematics, &q, &dq).with_coriolis(coriolis);
        let gains = ImpedanceGains {
            translational_stiffness: rng.uniform(0.0, 6000.0),
            translational_damping: rng.uniform(0.0, 400.0),
            rotational_stiffness: rng.uniform(0.0, 300.0),
            rotational_damping: rng.uniform(0.0, 30.0),
            nullspace_stiffness: rng.uniform(0.0, 100.0),
        };
        let target_pose = Isometry3::from_parts(
            Translation3::new(rng.hostile(3.0), rng.hostile(3.0), rng.hostile(3.0)),
            UnitQuaternion::from_euler_angles(
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
                rng.uniform(-3.0, 3.0),
            ),
        );
        if tick % 10_000 == 0 {
            // Take-over with a garbage previous torque must not open a loophole.
            controller.reset_to(
                &q,
                &state.ee_in_base,
                &Vector7::from_fn(|_, _| rng.hostile(500.0)),
            );
            previous = controller.previous_torque();
            assert!((0..7).all(|i| previous[i].is_finite() && previous[i].abs() <= TAU_MAX[i]));
        }
        let tau = controller.step(&state, &CartesianTarget::new(target_pose, gains));
        for i in 0..7 {
            assert!(tau[i].is_finite(), "tick {tick}");
            assert!(
                (tau[i] - previous[i]).abs() <= 1.0 + 1e-12,
                "tick {tick} joint {i}: {} -> {}",
                previous[i],
                tau[i]
            );
            assert!(tau[i].abs() <= TAU_MAX[i], "tick {tick}");
        }
        previous = Vector7::from(tau);
    }
    assert!(controller.non_finite_state_count() > 0);
}

#[test]
fn a_non_finite_state_ramps_the_torque_to_zero() {
    let (mut controller, state) = controller_at(&home_q());
    controller.reset_to(
        &state.q,
        &state.ee_in_base,
        &Vector7::from([5.0, -2.5, 0.3, 0.0, 0.0, 0.0, 0.0]),
    );
    let mut broken = state;
    broken.dq[2] = f64::NAN;
    let target = CartesianTarget::new(state.ee_in_base, ImpedanceGains::DEFAULT);
    let first = controller.step(&broken, &target);
    assert_eq!(first, [4.0, -1.5, 0.0, 0.0, 0.0, 0.0, 0.0]);
    for _ in 0..10 {
        controller.step(&broken, &target);
    }
    assert_eq!(controller.previous_torque(), Vector7::zeros());
    assert_eq!(controller.non_finite_state_count(), 11);
}

#[test]
fn reset_takes_over_without_a_jump() {
    let (mut controller, _) = controller_at(&home_q());
    let q = Vector7::from([0.3, -0.4, 0.2, -2.0, 0.1, 1.8, 0.5]);
    let state = ArmKinematicState::from_joints(&PandaKinematics::default(), &q, &Vector7::zeros());
    let held_torque = Vector7::from([3.0, -7.0, 1.0, 4.0, 0.5, -0.5, 0.2]);
    controller.reset_to(&q, &state.ee_in_base, &held_torque);
    // The target is still the pose the controller was created at, far away: the first tick
    // tracks the reset pose (zero error) and leaves the held torque by at most 1 Nm.
    let far = CartesianTarget::new(
        shifted(&state.ee_in_base, Vector3::new(0.2, 0.0, 0.0)),
        ImpedanceGains::DEFAULT,
    );
    let tau = Vector7::from(controller.step(&state, &far));
    assert!((tau - held_torque).amax() <= 1.0 + 1e-12);
    assert_eq!(
        controller.filtered_target().ee_in_base.translation.vector,
        state.ee_in_base.translation.vector * 0.995 + far.ee_in_base.translation.vector * 0.005
    );
}

#[test]
fn near_a_limit_the_law_asks_for_no_outward_torque() {
    // Every joint 5 cm inside its upper limit, targets pulling every way: the torque of each
    // joint is never outward beyond what the rate limit takes to remove it, and from zero it
    // never becomes outward.
    let q = Vector7::from_fn(|i, _| Q_MAX[i] - 0.05);
    let (mut controller, state) = controller_at(&q);
    let mut rng = TestRng::new(7);
    let mut previous = controller.previous_torque();
    for tick in 0..2000 {
        let offset = Vector3::new(
            rng.uniform(-0.2, 0.2),
            rng.uniform(-0.2, 0.2),
            rng.uniform(-0.2, 0.2),
        );
        let target = CartesianTarget::new(shifted(&state.ee_in_base, offset), ImpedanceGains::MAX);
        let mut moving = state;
        moving.dq = Vector7::from_fn(|_, _| rng.uniform(-1.0, 1.0));
        let tau = controller.step(&moving, &target);
        for i in 0..7 {
            assert!(
                tau[i] <= (previous[i] - 1.0).max(0.0) + 1e-12,
                "tick {tick} joint {i}: {} after {}",
                tau[i],
                previous[i]
            );
        }
        previous = Vector7::from(tau);
    }
}

#[test]
fn a_joint_faster_than_the_brake_onset_is_braked() {
    let (controller, state) = controller_at(&home_q());
    let mut unbraked_config = *controller.config();
    unbraked_config.joint_velocity_brake = JointVelocityBrake::disabled();
    let unbraked = ImpedanceController::new(
        unbraked_config,
        &state.q,
        &state.ee_in_base,
        ImpedanceGains::DEFAULT,
    )
    .unwrap();
    let mut fast = state;
    fast.dq[6] = 1.2 * crate::limits::DQ_MAX[6];
    let braked_tau = controller.law_torque(&fast);
    let free_tau = unbraked.law_torque(&fast);
    let brake = controller.config().joint_velocity_brake;
    let expected =
        brake.damping_nm_s_per_rad[6] * (1.2 - brake.onset_fraction) * crate::limits::DQ_MAX[6];
    assert!(
        (free_tau[6] - braked_tau[6] - expected).abs() < 1e-9,
        "{} vs {}",
        braked_tau[6],
        free_tau[6]
    );
}

#[test]
fn bad_config_is_refused() {
    let q = home_q();
    let pose = PandaKinematics::default().tcp_in_base(&q);
    let config = ImpedanceConfig {
        filter_factor: 1.5,
        ..Default::default()
    };
    assert!(ImpedanceController::new(config, &q, &pose, ImpedanceGains::DEFAULT).is_err());
    let config = ImpedanceConfig {
        max_torque_step_nm: 0.0,
        ..Default::default()
    };
    assert!(ImpedanceController::new(config, &q, &pose, ImpedanceGains::DEFAULT).is_err());
}

mod closed_loop;
