//! The simulated robot world of the station: one process owns a MuJoCo world (the Panda arm, the
//! 16-DoF hand, a table and a task scene) and behaves like the hardware. Every 1 ms step it
//! publishes `sim/arm/state/v1` (`ArmHardwareState`) and `sim/hand/state/v1`
//! (`HandHardwareState`) and applies the newest `sim/arm/command/v1` (`ArmTorqueCommand`) and
//! `sim/hand/command/v1` (`HandActuatorCommand`).
//!
//! - [`model`]: the embedded MJCF files and scenes, and the one builder of a seed's model;
//!   [`task`]: the task config drawn from the seed (table, background, lighting, distractors);
//!   [`world`]: stepping, commands, the brake reflex, states; [`service`]: arguments and the
//!   1 kHz (or lock-step) loop over iceoryx2.

// Joint arrays of the model, the messages and the gains run in parallel: index loops read best.
#![allow(clippy::needless_range_loop)]

pub mod model;
pub mod rng;
pub mod service;
pub mod task;
pub mod world;

pub use model::Scene;
pub use service::{SimArgs, run_loop, scene_of};
pub use task::TaskConfig;
pub use world::{PoseMismatch, StepFault, World, WorldConfig};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("sim model {scene:?}: {message}")]
    Model {
        scene: &'static str,
        message: String,
    },
    #[error("sim arguments: {0}")]
    Args(String),
    #[error(transparent)]
    Step(#[from] StepFault),
    #[error(transparent)]
    Ipc(#[from] station_ipc::IpcError),
}
