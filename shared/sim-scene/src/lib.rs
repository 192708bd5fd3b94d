//! The simulated station's scene model, shared by the sim (which steps it) and every camera that
//! renders it (which poses its own copy), so that a seed gives both the same world:
//!
//! - [`model`]: the embedded MJCF files and scenes, the joint, actuator, sensor and camera names,
//!   and the one builder of a seed's model;
//! - [`task`]: the task config drawn from the seed (table, background, lighting, distractors);
//! - [`instance`]: a compiled scene with its MuJoCo data, the seed's start pose (robot and
//!   objects), and the kinematic state a renderer poses from ([`SimWorldState`]);
//! - [`stage`]: the failure states a self-correction episode starts from;
//! - [`rng`]: the seeded draws.
//!
//! [`SimWorldState`]: station_msgs::SimWorldState

// Joint arrays of the model and the messages run in parallel: index loops read best.
#![allow(clippy::needless_range_loop)]

pub mod instance;
pub mod model;
pub mod outcome;
pub mod rng;
pub mod stage;
pub mod task;

pub use instance::{PoseMismatch, SceneInstance, WorldConfig};
pub use model::{Scene, SceneModel};
pub use outcome::TaskMonitor;
pub use task::TaskConfig;

/// A scene that does not compile or lacks a named element.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("sim model {scene:?}: {message}")]
    Model {
        scene: &'static str,
        message: String,
    },
    #[error("sim scene {scene:?}: cannot stage {failure:?}: {message}")]
    Stage {
        scene: &'static str,
        failure: &'static str,
        message: String,
    },
}
