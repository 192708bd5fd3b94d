//! One call per tick that chains the pieces in the only safe order; the controller service can
//! use this or wire the parts itself.

use nalgebra::Isometry3;

use crate::dynamics::PandaDynamics;
use crate::error::{ConfigError, TargetRejected};
use crate::impedance::{ArmKinematicState, ImpedanceConfig, ImpedanceController};
use crate::interpolation::{ControlMode, SetpointSource, SetpointSourceConfig, StampedTarget};
use crate::kinematics::PandaKinematics;
use crate::safety::{TargetGuard, TargetGuardConfig, TargetGuardCounters};
use crate::types::Vector7;
use crate::{CartesianTarget, ImpedanceGains};

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PipelineConfig {
    pub kinematics: PandaKinematics,
    pub setpoints: SetpointSourceConfig,
    pub guard: TargetGuardConfig,
    pub impedance: ImpedanceConfig,
    pub gains: ImpedanceGains,
    /// The model of the law's Coriolis term (with the station's payload); `None`: no Coriolis
    /// term unless the caller passes the robot's own to [`ArmControlPipeline::tick`].
    pub coriolis: Option<PandaDynamics>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput {
    /// Joint torques to command, gravity excluded.
    pub torque_nm: [f64; 7],
    pub mode: ControlMode,
    /// Measured TCP pose (for `arm/state`).
    pub ee_in_base: Isometry3<f64>,
    /// The target after the guard (what the law was asked to track).
    pub commanded: CartesianTarget,
}

#[derive(Debug, Clone)]
pub struct ArmControlPipeline {
    kinematics: PandaKinematics,
    coriolis: Option<PandaDynamics>,
    setpoints: SetpointSource,
    guard: TargetGuard,
    controller: ImpedanceController,
}

impl ArmControlPipeline {
    /// Starts in Hold at the pose of `q`; see [`ImpedanceController::reset_to`] for
    /// `last_commanded_torque`.
    pub fn new(
        config: PipelineConfig,
        q: &Vector7,
        last_commanded_torque: &Vector7,
    ) -> Result<Self, ConfigError> {
        let ee_in_base = config.kinematics.tcp_in_base(q);
        let start = CartesianTarget::new(ee_in_base, config.gains);
        let guard = TargetGuard::new(config.guard, &start)?;
        let mut controller =
            ImpedanceController::new(config.impedance, q, &ee_in_base, config.gains)?;
        controller.reset_to(q, &ee_in_base, last_commanded_torque);
        Ok(Self {
            kinematics: config.kinematics,
            coriolis: config.coriolis,
            setpoints: SetpointSource::new(config.setpoints, config.gains),
            guard,
            controller,
        })
    }

    /// Takes over from whatever drove the arm: hold here, no jump.
    pub fn reset_to(&mut self, q: &Vector7, last_commanded_torque: &Vector7) {
        let ee_in_base = self.kinematics.tcp_in_base(q);
        self.setpoints.reset();
        self.guard.reset_to(&ee_in_base);
        self.controller
            .reset_to(q, &ee_in_base, last_commanded_torque);
    }

    /// A target arriving at `now_ns` on the controller's clock (see [`SetpointSource::push`]).
    pub fn push_target(
        &mut self,
        stamped: StampedTarget,
        now_ns: u64,
    ) -> Result<(), TargetRejected> {
        self.setpoints.push(stamped, now_ns)
    }

    /// One 1 ms tick. `coriolis` is the robot's own model's `C(q, dq) dq` where one is at hand
    /// (libfranka's `Model::coriolis`); `None` computes it from [`PipelineConfig::coriolis`]
    /// when that is set.
    pub fn tick(
        &mut self,
        now_ns: u64,
        q: &Vector7,
        dq: &Vector7,
        coriolis: Option<Vector7>,
    ) -> TickOutput {
        let coriolis = coriolis.or_else(|| self.coriolis.as_ref().map(|d| d.coriolis(q, dq)));
        let state = ArmKinematicState::from_joints(&self.kinematics, q, dq).with_coriolis(coriolis);
        let setpoint = self.setpoints.setpoint(now_ns, &state.ee_in_base);
        let commanded = self.guard.guard(&setpoint.target, &state.jacobian_in_base);
        let torque_nm = self.controller.step(&state, &commanded);
        TickOutput {
            torque_nm,
            mode: setpoint.mode,
            ee_in_base: state.ee_in_base,
            commanded,
        }
    }

    pub fn guard_counters(&self) -> TargetGuardCounters {
        self.guard.counters()
    }

    pub fn rejected_target_count(&self) -> u64 {
        self.setpoints.rejected_count()
    }

    /// Of [`Self::rejected_target_count`]: stamps too far ahead of the controller's clock.
    pub fn future_target_count(&self) -> u64 {
        self.setpoints.from_the_future_count()
    }

    pub fn setpoints(&self) -> &SetpointSource {
        &self.setpoints
    }

    pub fn kinematics(&self) -> &PandaKinematics {
        &self.kinematics
    }

    pub fn controller(&self) -> &ImpedanceController {
        &self.controller
    }
}
