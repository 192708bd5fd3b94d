//! The pure part of the 1 kHz arm loop: Panda kinematics, the SERL-style Cartesian impedance law,
//! the safety checks every target passes, and the 15 Hz -> 1 kHz target interpolation with its
//! watchdog. No I/O, no allocation on the per-tick path (fixed-size nalgebra types only).
//!
//! Per tick the controller service does, in this order (see [`ArmControlPipeline`]):
//! measured q -> [`ArmKinematicState`] -> [`SetpointSource::setpoint`] (interpolation, watchdog)
//! -> [`TargetGuard::guard`] (NaN, box, orientation cone, Cartesian and joint speed) ->
//! [`ImpedanceController::step`] (law, joint velocity brake and position limits, torque rate limit).
//! The law's Coriolis term comes from [`PandaDynamics`].

pub mod dynamics;
mod error;
mod gains;
pub mod impedance;
pub mod interpolation;
pub mod joint_limits;
pub mod kinematics;
mod limits;
mod orientation_limit;
mod pipeline;
pub mod rotation;
pub mod safety;
mod target;
mod types;

#[cfg(test)]
mod test_rng;

pub use dynamics::{PandaDynamics, Payload, RigidBodyInertia};
pub use error::{ConfigError, TargetRejected};
pub use gains::ImpedanceGains;
pub use impedance::{ArmKinematicState, ImpedanceConfig, ImpedanceController};
pub use interpolation::{
    ControlMode, Setpoint, SetpointSource, SetpointSourceConfig, StampedTarget, TargetInterpolator,
    Watchdog,
};
pub use joint_limits::{JointLimitRepulsion, JointVelocityBrake};
pub use kinematics::PandaKinematics;
pub use limits::{DQ_MAX, Q_MAX, Q_MIN, TAU_MAX};
pub use orientation_limit::OrientationCone;
pub use pipeline::{ArmControlPipeline, PipelineConfig, TickOutput};
pub use safety::{TargetGuard, TargetGuardConfig, TargetGuardCounters, WorkspaceBox};
pub use target::CartesianTarget;
pub use types::{Matrix6x7, Matrix7, Matrix7x6, Vector7};

/// Re-exported so callers build poses and joint vectors with the same nalgebra version.
pub use nalgebra;
