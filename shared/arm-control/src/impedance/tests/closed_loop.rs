//! A 7-DoF double integrator with plausible joint-space inertias (no gravity: the robot
//! compensates it; no friction: the worst case for overshoot) under the law, 1 ms semi-implicit
//! Euler, 5 cm step targets. Run with `--nocapture` to see the figures.

use super::*;
use crate::interpolation::{ControlMode, StampedTarget};
use crate::{ArmControlPipeline, PipelineConfig};

/// Effective link inertias about each joint axis near the home pose, kg m^2, including the
/// menagerie model's 0.1 armature per joint.
const JOINT_INERTIA: [f64; 7] = [0.55, 1.9, 0.45, 0.9, 0.15, 0.15, 0.11];
const DT_S: f64 = 0.001;
const SETTLE_BAND_M: f64 = 0.002;

struct StepResponse {
    overshoot_m: f64,
    settling_time_s: f64,
    final_error_m: f64,
    max_orientation_drift_rad: f64,
    max_torque_step_nm: f64,
}

fn integrate(q: &mut Vector7, dq: &mut Vector7, tau: &[f64; 7]) {
    for i in 0..7 {
        dq[i] += tau[i] / JOINT_INERTIA[i] * DT_S;
        q[i] += dq[i] * DT_S;
    }
}

fn response(
    positions: &[Vector3<f64>],
    orientations: &[UnitQuaternion<f64>],
    torques: &[[f64; 7]],
    start: &Isometry3<f64>,
    step_m: Vector3<f64>,
    step_at_s: f64,
) -> StepResponse {
    let goal = start.translation.vector + step_m;
    let direction = step_m.normalize();
    let overshoot_m = positions
        .iter()
        .map(|p| (p - start.translation.vector).dot(&direction) - step_m.norm())
        .fold(0.0, f64::max);
    let last_outside = positions
        .iter()
        .rposition(|p| (p - goal).norm() > SETTLE_BAND_M);
    let settling_time_s = last_outside.map_or(0.0, |k| (k + 1) as f64 * DT_S - step_at_s);
    let final_error_m = (positions[positions.len() - 1] - goal).norm();
    let max_orientation_drift_rad = orientations
        .iter()
        .map(|r| r.angle_to(&start.rotation))
        .fold(0.0, f64::max);
    let max_torque_step_nm = torques
        .windows(2)
        .flat_map(|w| (0..7).map(move |i| (w[1][i] - w[0][i]).abs()))
        .fold(0.0, f64::max);
    StepResponse {
        overshoot_m,
        settling_time_s,
        final_error_m,
        max_orientation_drift_rad,
        max_torque_step_nm,
    }
}

fn report(label: &str, r: &StepResponse) {
    println!(
        "{label}: overshoot {:.3} mm ({:.2} %), settling (2 mm band) {:.3} s, final error {:.4} mm, \
         max orientation drift {:.4} rad, max torque step {:.3} Nm/tick",
        r.overshoot_m * 1e3,
        r.overshoot_m / 0.05 * 100.0,
        r.settling_time_s,
        r.final_error_m * 1e3,
        r.max_orientation_drift_rad,
        r.max_torque_step_nm
    );
}

#[test]
fn law_alone_settles_a_5_cm_step_within_2_mm() {
    let kinematics = PandaKinematics::default();
    let ready_q = Vector7::from([
        0.0,
        -FRAC_PI_4,
        0.0,
        -3.0 * FRAC_PI_4,
        0.0,
        FRAC_PI_2,
        FRAC_PI_4,
    ]);
    let steps = [
        ("+5 cm x", Vector3::new(0.05, 0.0, 0.0)),
        ("+5 cm y", Vector3::new(0.0, 0.05, 0.0)),
        ("-5 cm z", Vector3::new(0.0, 0.0, -0.05)),
    ];
    for (pose_label, start_q) in [("home q (forearm level)", home_q()), ("ready q", ready_q)] {
        for (step_label, step_m) in steps {
            let label = format!("law from {pose_label}, {step_label}");
            let label = label.as_str();
            let mut q = start_q;
            let mut dq = Vector7::zeros();
            let start = kinematics.tcp_in_base(&q);
            let mut controller = ImpedanceController::new(
                ImpedanceConfig::default(),
                &q,
                &start,
                ImpedanceGains::DEFAULT,
            )
            .unwrap();
            let target = CartesianTarget::new(shifted(&start, step_m), ImpedanceGains::DEFAULT);
            let (mut positions, mut orientations, mut torques) =
                (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..3000 {
                let state = ArmKinematicState::from_joints(&kinematics, &q, &dq);
                let tau = controller.step(&state, &target);
                integrate(&mut q, &mut dq, &tau);
                let pose = kinematics.tcp_in_base(&q);
                positions.push(pose.translation.vector);
                orientations.push(pose.rotation);
                torques.push(tau);
            }
            let r = response(&positions, &orientations, &torques, &start, step_m, 0.0);
            report(label, &r);
            assert!(r.final_error_m < SETTLE_BAND_M, "{label}");
            assert!(r.settling_time_s < 3.0, "{label}");
            assert!(r.max_torque_step_nm <= 1.0 + 1e-12);
        }
    }
}

#[test]
fn full_pipeline_settles_a_5_cm_step_sent_at_15_hz() {
    let kinematics = PandaKinematics::default();
    let mut q = home_q();
    let mut dq = Vector7::zeros();
    let start = kinematics.tcp_in_base(&q);
    let step_m = Vector3::new(0.05, 0.0, 0.0);
    let goal = CartesianTarget::new(shifted(&start, step_m), ImpedanceGains::DEFAULT);
    let mut pipeline =
        ArmControlPipeline::new(PipelineConfig::default(), &q, &Vector7::zeros()).unwrap();
    let period_ns = 66_666_667u64;
    let step_at_ns = 200_000_000u64;
    let mut next_send_ns = 0u64;
    let (mut positions, mut orientations, mut torques) = (Vec::new(), Vec::new(), Vec::new());
    let mut modes = Vec::new();
    for tick in 0..3200u64 {
        let now_ns = tick * 1_000_000;
        if now_ns >= next_send_ns {
            let target = if now_ns < step_at_ns {
                CartesianTarget::new(start, ImpedanceGains::DEFAULT)
            } else {
                goal
            };
            pipeline
                .push_target(
                    StampedTarget {
                        stamp_ns: now_ns,
                        target,
                    },
                    now_ns,
                )
                .unwrap();
            next_send_ns += period_ns;
        }
        let out = pipeline.tick(now_ns, &q, &dq, None);
        integrate(&mut q, &mut dq, &out.torque_nm);
        assert!(out.commanded.ee_in_base.translation.x <= goal.ee_in_base.translation.x + 1e-12);
        modes.push(out.mode);
        if now_ns >= step_at_ns {
            let pose = kinematics.tcp_in_base(&q);
            positions.push(pose.translation.vector);
            orientations.push(pose.rotation);
            torques.push(out.torque_nm);
        }
    }
    assert!(modes.iter().all(|m| *m == ControlMode::Track));
    let r = response(&positions, &orientations, &torques, &start, step_m, 0.0);
    report(
        "pipeline (15 Hz targets, 67 ms playback delay, speed limit), +5 cm x, timed from the step",
        &r,
    );
    assert!(r.final_error_m < SETTLE_BAND_M);
    assert!(r.settling_time_s < 3.0);
}
