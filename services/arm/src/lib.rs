//! The arm controller: every hardware state (1 kHz) is answered with impedance torques toward
//! the interpolated 15 Hz target, through the safety checks of `arm-control`, and published as
//! `arm/state`. The loop allocates nothing and never waits on anything but the hardware.

pub mod backend;

use arm_control::nalgebra::{
    Isometry3, Matrix6, Quaternion, Translation3, UnitQuaternion, Vector6,
};
use arm_control::{
    ArmControlPipeline, CartesianTarget, ImpedanceGains, PipelineConfig, StampedTarget, Vector7,
};
use backend::{ArmBackend, BackendError, HardwareState};
use station_ipc::{Ipc, IpcError, Publisher, Subscriber};
use station_msgs::{ArmState, ArmTarget, ControlMode, Pose, monotonic_ns};
use station_service::Health;
use std::time::Duration;

/// The hardware sends a state every millisecond (the FCI's and the sim's 1 kHz).
const PERIOD_NS: u64 = 1_000_000;

#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error(transparent)]
    Backend(#[from] BackendError),
    #[error("arm: {0}")]
    Ipc(#[from] IpcError),
    #[error(
        "arm: no state from the {backend} backend within {waited_ms} ms (is the robot or the sim running?)"
    )]
    NoHardware {
        backend: &'static str,
        waited_ms: u128,
    },
    #[error("arm: controller configuration refused: {0}")]
    Config(#[from] arm_control::ConfigError),
}

pub fn pose_to_isometry(p: &Pose) -> Isometry3<f64> {
    let [x, y, z, w] = p.orientation_xyzw;
    Isometry3::from_parts(
        Translation3::new(p.position_m[0], p.position_m[1], p.position_m[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    )
}

pub fn isometry_to_pose(iso: &Isometry3<f64>) -> Pose {
    let q = iso.rotation.quaternion();
    Pose {
        position_m: [iso.translation.x, iso.translation.y, iso.translation.z],
        orientation_xyzw: [q.i, q.j, q.k, q.w],
    }
}

/// A target from the wire, with the controller's gains unless it asks for others.
fn to_stamped_target(msg: &ArmTarget, defaults: ImpedanceGains) -> StampedTarget {
    let mut gains = defaults;
    if msg.stiffness_translation_n_per_m > 0.0 {
        gains.translational_stiffness = msg.stiffness_translation_n_per_m;
        gains.translational_damping = 2.0 * msg.stiffness_translation_n_per_m.sqrt();
    }
    if msg.stiffness_rotation_nm_per_rad > 0.0 {
        gains.rotational_stiffness = msg.stiffness_rotation_nm_per_rad;
        gains.rotational_damping = 2.0 * msg.stiffness_rotation_nm_per_rad.sqrt();
    }
    StampedTarget {
        stamp_ns: msg.stamp_ns,
        target: CartesianTarget::new(pose_to_isometry(&msg.ee_target_in_base), gains),
    }
}

/// What one call of [`ArmController::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepOutcome {
    Commanded {
        mode: ControlMode,
    },
    /// No state arrived in time; nothing was commanded.
    NoState,
}

pub struct ArmController<B: ArmBackend> {
    backend: B,
    pipeline: ArmControlPipeline,
    gains: ImpedanceGains,
    targets: Subscriber<ArmTarget>,
    state_pub: Publisher<ArmState>,
    published: u64,
    last_arrival_ns: u64,
    last_tau: [f64; 7],
}

impl<B: ArmBackend> ArmController<B> {
    /// Waits for the first hardware state and takes over from the pose found there: the target is
    /// the present pose and torques ramp from zero, so there is no jump (a restarted controller
    /// takes over from the sim's braked hold).
    pub fn start(
        ipc: &Ipc,
        mut backend: B,
        config: PipelineConfig,
        first_state: Duration,
    ) -> Result<Self, ControllerError> {
        let state = backend
            .next_state(first_state)?
            .ok_or(ControllerError::NoHardware {
                backend: backend.name(),
                waited_ms: first_state.as_millis(),
            })?;
        let pipeline = ArmControlPipeline::new(config, &state.q, &Vector7::zeros())?;
        Ok(Self {
            backend,
            pipeline,
            gains: config.gains,
            targets: ipc.subscriber(&station_msgs::arm_target())?,
            state_pub: ipc.publisher(&station_msgs::arm_state())?,
            published: 0,
            last_arrival_ns: 0,
            last_tau: [0.0; 7],
        })
    }

    /// One tick: wait for the hardware's state, take in new targets, command torques, publish
    /// the arm state. `timeout` bounds the wait (a few periods).
    pub fn step(
        &mut self,
        health: &mut Health,
        timeout: Duration,
    ) -> Result<StepOutcome, ControllerError> {
        let Some(state) = self.backend.next_state(timeout)? else {
            health.error_fmt(format_args!(
                "no state from the {} backend for {} ms",
                self.backend.name(),
                timeout.as_millis()
            ));
            return Ok(StepOutcome::NoState);
        };
        let arrival_ns = monotonic_ns();
        while let Some(target) = self.targets.receive()? {
            // A refused target (NaN, out of order) is counted by the pipeline and dropped.
            let _ = self
                .pipeline
                .push_target(to_stamped_target(&target, self.gains));
        }
        let out = self
            .pipeline
            .tick(state.stamp_ns, &state.q, &state.dq, None);
        self.backend.send_torque(&state, &out.torque_nm)?;
        self.last_tau = out.torque_nm;
        let mode = if state.braked {
            ControlMode::Braked
        } else {
            match out.mode {
                arm_control::ControlMode::Track => ControlMode::Tracking,
                arm_control::ControlMode::Hold => ControlMode::Hold,
            }
        };
        self.publish_state(&state, &out.ee_in_base, mode)?;
        let done_ns = monotonic_ns();
        // Period error and deadline misses: from the gap since the last state arrived.
        let gap_ns = (self.last_arrival_ns > 0).then(|| arrival_ns - self.last_arrival_ns);
        self.last_arrival_ns = arrival_ns;
        health.record_paced_iteration(done_ns - arrival_ns, gap_ns, PERIOD_NS);
        health.tick(done_ns);
        Ok(StepOutcome::Commanded { mode })
    }

    fn publish_state(
        &mut self,
        state: &HardwareState,
        ee_in_base: &Isometry3<f64>,
        mode: ControlMode,
    ) -> Result<(), ControllerError> {
        self.published += 1;
        let msg = ArmState {
            seq: self.published,
            stamp_ns: state.stamp_ns,
            q_rad: state.q.into(),
            dq_rad_s: state.dq.into(),
            tau_nm: state.tau_measured.into(),
            ee_in_base: isometry_to_pose(ee_in_base),
            wrench_ext_in_base: external_wrench(&self.pipeline, state, &self.last_tau),
            mode: mode as u32,
            _pad: 0,
        };
        // A failed publish is counted by the publisher; control goes on.
        let _ = self.state_pub.send(&msg);
        Ok(())
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    pub fn last_torque(&self) -> [f64; 7] {
        self.last_tau
    }

    pub fn pipeline(&self) -> &ArmControlPipeline {
        &self.pipeline
    }
}

/// The external wrench at the TCP from the torque the joints feel beyond what was commanded:
/// least squares `F = (J J^T)^-1 J tau_ext` (fixed-size, no allocation).
fn external_wrench(
    pipeline: &ArmControlPipeline,
    state: &HardwareState,
    commanded: &[f64; 7],
) -> [f64; 6] {
    let tau_ext = state.tau_measured - Vector7::from_column_slice(commanded);
    let (_, jacobian) = pipeline.kinematics().tcp_pose_and_jacobian(&state.q);
    let jjt: Matrix6<f64> = jacobian * jacobian.transpose();
    match jjt.try_inverse() {
        Some(inv) => {
            let f: Vector6<f64> = inv * (jacobian * tau_ext);
            f.into()
        }
        None => [0.0; 6],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poses_round_trip() {
        let pose = Pose {
            position_m: [0.4, -0.1, 0.3],
            orientation_xyzw: [0.0, 1.0, 0.0, 0.0],
        };
        let back = isometry_to_pose(&pose_to_isometry(&pose));
        for (a, b) in pose.position_m.iter().zip(back.position_m) {
            assert!((a - b).abs() < 1e-12);
        }
        let dot: f64 = pose
            .orientation_xyzw
            .iter()
            .zip(back.orientation_xyzw)
            .map(|(a, b)| a * b)
            .sum();
        assert!((dot.abs() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn target_stiffness_overrides_only_when_given() {
        let defaults = ImpedanceGains::DEFAULT;
        let msg = ArmTarget {
            stiffness_translation_n_per_m: 500.0,
            ..Default::default()
        };
        let t = to_stamped_target(&msg, defaults);
        assert_eq!(t.target.gains.translational_stiffness, 500.0);
        assert_eq!(
            t.target.gains.rotational_stiffness,
            defaults.rotational_stiffness
        );
    }
}
