//! The camera grabber: one process per camera of the station file. Each frame is written once,
//! by the source, straight into a loaned shared-memory sample and read in place by every reader.

pub mod font;
pub mod synthetic;

use station_config::{CameraSource, CameraSpec};
use station_msgs::PixelFormat;

/// Size and layout of the frames a source produces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameFormat {
    pub width: u32,
    pub height: u32,
    pub stride: u32,
    pub pixel_format: PixelFormat,
}

impl FrameFormat {
    pub fn packed(width: u32, height: u32, pixel_format: PixelFormat) -> Self {
        Self { width, height, stride: width * pixel_format.bytes_per_pixel() as u32, pixel_format }
    }

    pub fn frame_bytes(&self) -> usize {
        self.stride as usize * self.height as usize
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("camera {camera}: {message}")]
    Device { camera: String, message: String },
}

/// Where frames come from: synthetic now, MuJoCo-rendered and V4L2 devices behind the same trait.
pub trait FrameSource {
    fn format(&self) -> FrameFormat;

    /// Writes frame `seq` into `out` (exactly `format().frame_bytes()` bytes, every byte
    /// overwritten) and returns its exposure time in CLOCK_MONOTONIC ns. `due_ns` is when the
    /// grabber's timer asked for it. Must not allocate: it runs inside the frame loop.
    fn fill(&mut self, out: &mut [u8], seq: u64, due_ns: u64) -> Result<u64, SourceError>;
}

pub fn pixel_format(spec: &CameraSpec) -> PixelFormat {
    match spec.pixel_format {
        station_config::PixelFormat::Rgb8 => PixelFormat::Rgb8,
        station_config::PixelFormat::Bgr8 => PixelFormat::Bgr8,
        station_config::PixelFormat::Gray8 => PixelFormat::Gray8,
    }
}

/// Builds the source the station file asks for.
pub fn open_source(spec: &CameraSpec) -> Result<Box<dyn FrameSource>, SourceError> {
    let format = FrameFormat::packed(spec.width, spec.height, pixel_format(spec));
    match spec.source {
        CameraSource::Synthetic => Ok(Box::new(synthetic::TestPattern::new(format))),
    }
}
