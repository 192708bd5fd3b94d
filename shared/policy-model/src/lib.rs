//! The mimic-one diffusion policy (DESIGN section 1 and 7) in candle.

pub mod vision;
pub mod preprocess;
pub use preprocess::{FramePreprocessor, ImagePreprocess, PreprocessError};
pub use vision::{VisionActivation, VisionConfig, VisionEncoder};
pub mod unet;
pub mod schedule;
