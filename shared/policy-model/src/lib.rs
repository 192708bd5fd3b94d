//! The mimic-one diffusion policy (DESIGN section 1 and 7) in candle.

pub mod vision;
pub mod preprocess;
pub use preprocess::{FramePreprocessor, ImagePreprocess, PreprocessError};
pub use vision::{VisionActivation, VisionConfig, VisionEncoder};
pub mod unet;
pub mod schedule;
pub mod error;
pub mod config;
pub mod normalize;
pub mod checkpoint;
pub mod policy;
pub use checkpoint::{write_random, Checkpoint};
pub use config::PolicyConfig;
pub use error::PolicyError;
pub use normalize::{NormalizationStats, Normalizer};
pub use policy::{DiffusionPolicy, InferenceTiming, WarmUp};
