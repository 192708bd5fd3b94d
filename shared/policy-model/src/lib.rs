//! The mimic-one diffusion policy (docs/architecture.md sections 7 and 8) in candle.

pub mod preprocess;
pub mod vision;
pub use preprocess::{FramePreprocessor, ImagePreprocess, PreprocessError};
pub use vision::{VisionActivation, VisionConfig, VisionEncoder};
pub mod checkpoint;
pub mod config;
pub mod error;
pub mod lerobot;
pub mod networks;
pub mod normalize;
pub mod policy;
pub mod schedule;
pub mod training;
pub mod unet;
pub use checkpoint::{Checkpoint, write_random};
pub use config::PolicyConfig;
pub use error::PolicyError;
pub use networks::PolicyNetworks;
pub use normalize::{NormalizationStats, Normalizer};
pub use policy::{DiffusionPolicy, InferenceTiming, WarmUp};

#[cfg(test)]
pub(crate) mod test_util;
