//! The arm controller: every hardware state (1 kHz) is answered with impedance torques toward
//! the interpolated 15 Hz target, through the safety checks of `arm-control`, and published as
//! `arm/state`. It runs as a [`HardwareLoop`] of `station-service`, which paces it by the
//! hardware's states and keeps its heartbeat; the loop allocates nothing and never waits on
//! anything but the hardware.

pub mod backend;

use action_repr::{isometry_from_pose, pose_from_isometry};
use arm_control::nalgebra::{Isometry3, Matrix6, Vector6};
use arm_control::{
    ArmControlPipeline, CartesianTarget, ImpedanceGains, PipelineConfig, StampedTarget,
    TargetRejected, Vector7,
};
use station_ipc::{Ipc, IpcError, Subscriber};
use station_msgs::{ArmHardwareState, ArmState, ArmTarget, ControlMode, monotonic_ns};
use station_service::Health;
use station_service::hardware::{
    BoxError, Controller, HardwareConfig, HardwareError, HardwareLoop,
};

pub use station_service::hardware::StepOutcome;

/// The arm's 1 kHz hardware: a state every millisecond, a missing one reported after 5 ms, 5 s
/// for the first.
pub const HARDWARE: HardwareConfig = HardwareConfig::khz("arm");

/// The arm controller over backend `B`: `ArmLoop::configure(ipc, backend,
/// ArmController::configure(ipc, config)?, HARDWARE)` opens the ports; activating it waits for the
/// first hardware state and takes over from the pose found there: the target is the present pose
/// and torques ramp from zero, so there is no jump (a restarted controller takes over from the
/// sim's braked hold).
pub type ArmLoop<B> = HardwareLoop<B, ArmController>;

/// A target from the wire, with the controller's gains unless it asks for others. `None` for a
/// pose that is not finite or whose quaternion is not a unit one.
fn to_stamped_target(msg: &ArmTarget, defaults: ImpedanceGains) -> Option<StampedTarget> {
    let mut gains = defaults;
    if msg.stiffness_translation_n_per_m > 0.0 {
        gains.translational_stiffness = msg.stiffness_translation_n_per_m;
        gains.translational_damping = 2.0 * msg.stiffness_translation_n_per_m.sqrt();
    }
    if msg.stiffness_rotation_nm_per_rad > 0.0 {
        gains.rotational_stiffness = msg.stiffness_rotation_nm_per_rad;
        gains.rotational_damping = 2.0 * msg.stiffness_rotation_nm_per_rad.sqrt();
    }
    let pose = isometry_from_pose(&msg.ee_target_in_base).ok()?;
    Some(StampedTarget {
        stamp_ns: msg.stamp_ns,
        target: CartesianTarget::new(pose, gains),
    })
}

/// The arm's control law on the wire: `arm/target` in, `arm/state` out.
pub struct ArmController {
    config: PipelineConfig,
    pipeline: ArmControlPipeline,
    targets: Subscriber<ArmTarget>,
    last_ee_in_base: Isometry3<f64>,
    last_mode: ControlMode,
    bad_poses: u64,
}

impl ArmController {
    /// Opens `arm/target` and checks `config` (the pipeline is built at the zero
    /// pose here, and again from the first state on activation).
    pub fn configure(ipc: &Ipc, config: PipelineConfig) -> Result<Self, HardwareError> {
        let ipc_err = |source| HardwareError::Ipc {
            device: "arm",
            source,
        };
        let pipeline = ArmControlPipeline::new(config, &Vector7::zeros(), &Vector7::zeros())
            .map_err(|e| HardwareError::TakeOver {
                device: "arm",
                source: Box::new(e),
            })?;
        Ok(Self {
            config,
            pipeline,
            targets: ipc
                .subscriber(&station_msgs::arm_target())
                .map_err(ipc_err)?,
            last_ee_in_base: Isometry3::identity(),
            last_mode: ControlMode::Hold,
            bad_poses: 0,
        })
    }

    pub fn pipeline(&self) -> &ArmControlPipeline {
        &self.pipeline
    }

    /// Targets refused so far: a bad pose (not finite, not a unit quaternion) or refused by the
    /// pipeline (out of order, non-finite gains, stamped too far ahead of the controller's clock).
    pub fn rejected_targets(&self) -> u64 {
        self.bad_poses + self.pipeline.rejected_target_count()
    }
}

impl Controller for ArmController {
    type State = ArmHardwareState;
    type Command = [f64; 7];
    type Report = ArmState;

    fn report_topic() -> station_msgs::Topic<ArmState> {
        station_msgs::arm_state()
    }

    fn activate(&mut self, first: &ArmHardwareState) -> Result<(), BoxError> {
        let q = Vector7::from_column_slice(&first.q_rad);
        self.pipeline = ArmControlPipeline::new(self.config, &q, &Vector7::zeros())?;
        Ok(())
    }

    fn control(
        &mut self,
        state: &ArmHardwareState,
        health: &mut Health,
    ) -> Result<[f64; 7], IpcError> {
        // The intake's clock: the later of the state's stamp and our CLOCK_MONOTONIC (the one
        // clock publishers stamp with), so that a state which waited to be answered does not
        // make a target sent meanwhile look as if it came from the future.
        let now_ns = monotonic_ns().max(state.stamp_ns);
        let q = Vector7::from_column_slice(&state.q_rad);
        let dq = Vector7::from_column_slice(&state.dq_rad_s);
        let braked = state.mode == ControlMode::Braked as u32;
        if braked {
            // The robot holds itself (its reflex, the sim's brake) and takes no torques: follow
            // where it stands, so control resumes there from zero torque, without a jump. The
            // newest target is kept for then.
            self.pipeline.reset_to(&q, &Vector7::zeros());
        }
        while let Some(target) = self.targets.receive()? {
            match to_stamped_target(&target, self.config.gains) {
                // A target the pipeline refuses (out of order, NaN gains, from the future) is
                // counted there; a stamp from the future is a clock fault the operator must see.
                Some(t) => {
                    if let Err(e @ TargetRejected::FromTheFuture { .. }) =
                        self.pipeline.push_target(t, now_ns)
                    {
                        health.error_fmt(format_args!("arm target {}: {e}", target.seq));
                    }
                }
                None => self.bad_poses += 1,
            }
        }
        if braked {
            self.last_ee_in_base = self.pipeline.kinematics().tcp_in_base(&q);
            self.last_mode = ControlMode::Braked;
            return Ok([0.0; 7]);
        }
        // The Coriolis term comes from the pipeline's model of the arm and its payload.
        let out = self.pipeline.tick(state.stamp_ns, &q, &dq, None);
        self.last_ee_in_base = out.ee_in_base;
        self.last_mode = match out.mode {
            arm_control::ControlMode::Track => ControlMode::Tracking,
            arm_control::ControlMode::Hold => ControlMode::Hold,
        };
        Ok(out.torque_nm)
    }

    fn report(&mut self, seq: u64, state: &ArmHardwareState, command: &[f64; 7]) -> ArmState {
        ArmState {
            seq,
            stamp_ns: state.stamp_ns,
            q_rad: state.q_rad,
            dq_rad_s: state.dq_rad_s,
            tau_nm: state.tau_measured_nm,
            ee_in_base: pose_from_isometry(&self.last_ee_in_base),
            wrench_ext_in_base: external_wrench(&self.pipeline, state, command),
            mode: self.last_mode as u32,
            _pad: 0,
        }
    }

    fn mode(&self) -> ControlMode {
        self.last_mode
    }
}

/// The external wrench at the TCP from the torque the joints feel beyond what was commanded:
/// least squares `F = (J J^T)^-1 J tau_ext` (fixed-size, no allocation).
fn external_wrench(
    pipeline: &ArmControlPipeline,
    state: &ArmHardwareState,
    commanded: &[f64; 7],
) -> [f64; 6] {
    let tau_ext =
        Vector7::from_column_slice(&state.tau_measured_nm) - Vector7::from_column_slice(commanded);
    let q = Vector7::from_column_slice(&state.q_rad);
    let (_, jacobian) = pipeline.kinematics().tcp_pose_and_jacobian(&q);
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
    use station_msgs::Pose;

    fn pose(orientation_xyzw: [f64; 4]) -> Pose {
        Pose {
            position_m: [0.4, -0.1, 0.3],
            orientation_xyzw,
        }
    }

    #[test]
    fn target_stiffness_overrides_only_when_given() {
        let defaults = ImpedanceGains::DEFAULT;
        let msg = ArmTarget {
            stiffness_translation_n_per_m: 500.0,
            ee_target_in_base: pose([0.0, 1.0, 0.0, 0.0]),
            ..Default::default()
        };
        let t = to_stamped_target(&msg, defaults).expect("a valid pose");
        assert_eq!(t.target.gains.translational_stiffness, 500.0);
        assert_eq!(
            t.target.gains.rotational_stiffness,
            defaults.rotational_stiffness
        );
    }

    #[test]
    fn a_target_with_a_bad_pose_is_refused_before_the_pipeline() {
        for bad in [
            pose([0.0, 0.0, 0.0, 0.0]),
            pose([f64::NAN, 0.0, 0.0, 1.0]),
            pose([0.0, 0.0, 0.0, 2.0]),
        ] {
            let msg = ArmTarget {
                ee_target_in_base: bad,
                ..Default::default()
            };
            assert!(to_stamped_target(&msg, ImpedanceGains::DEFAULT).is_none());
        }
    }
}
