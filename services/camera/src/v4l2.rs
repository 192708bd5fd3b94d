//! A V4L2 (UVC) camera streaming MJPEG: memory-mapped capture buffers, each frame decoded once
//! straight into the loaned shared-memory sample by the one decoder made at open. Frames carry
//! the driver's capture time stamp when its flags say it is CLOCK_MONOTONIC (see
//! [`crate::frame_stamp`]), not the time we got around to publishing them.

use crate::v4l2_buffer::BufferDecoder;
use crate::{FrameFormat, FrameSource, SourceError};
use station_config::CameraSpec;
use station_msgs::monotonic_ns;
use station_service::Health;
use std::path::{Path, PathBuf};
use std::time::Duration;
use v4l::buffer::Type;
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

/// Capture buffers queued in the driver: enough to ride out one slow frame without dropping.
const BUFFERS: u32 = 4;
/// Largest MJPEG frame accepted, relative to the raw frame size (MJPEG is far smaller).
const MAX_JPEG_FRACTION: usize = 2;

pub struct V4l2Source {
    camera: String,
    device_path: PathBuf,
    format: FrameFormat,
    buffers: BufferDecoder,
    timeout: Duration,
    // Declared before `_device` so the stream (and its mappings) goes first.
    stream: Stream<'static>,
    _device: Device,
}

impl V4l2Source {
    pub fn open(spec: &CameraSpec, format: FrameFormat) -> Result<Self, SourceError> {
        let path = spec
            .device
            .clone()
            .unwrap_or_else(|| PathBuf::from("/dev/video0"));
        let err = |message: String| SourceError::Device {
            camera: spec.name.clone(),
            message: format!("{}: {message}", path.display()),
        };
        let device = Device::with_path(&path).map_err(|e| err(format!("cannot open: {e}")))?;
        let caps = device
            .query_caps()
            .map_err(|e| err(format!("not a V4L2 device: {e}")))?;
        let wanted = v4l::Format::new(spec.width, spec.height, FourCC::new(b"MJPG"));
        let got = Capture::set_format(&device, &wanted)
            .map_err(|e| err(format!("cannot set the format: {e}")))?;
        if got.width != spec.width || got.height != spec.height || got.fourcc != wanted.fourcc {
            return Err(err(format!(
                "{} ({}) offers {}x{} {} for the requested {}x{} MJPG",
                caps.card, caps.driver, got.width, got.height, got.fourcc, spec.width, spec.height
            )));
        }
        let params =
            v4l::video::capture::Parameters::with_fps(spec.rate_hz.round().max(1.0) as u32);
        Capture::set_params(&device, &params)
            .map_err(|e| err(format!("cannot set {} fps: {e}", spec.rate_hz)))?;
        let mut stream = Stream::with_buffers(&device, Type::VideoCapture, BUFFERS)
            .map_err(|e| err(format!("cannot map capture buffers: {e}")))?;
        // A camera that stops must surface as an error within a few frames, not hang the loop.
        let timeout = spec.period().mul_f64(3.0).max(Duration::from_millis(100));
        stream.set_timeout(timeout);
        let max_jpeg = format.frame_bytes() / MAX_JPEG_FRACTION;
        let buffers = BufferDecoder::new(
            spec.width as usize,
            spec.height as usize,
            format.pixel_format,
            max_jpeg,
        );
        Ok(Self {
            camera: spec.name.clone(),
            device_path: path,
            format,
            buffers,
            timeout,
            stream,
            _device: device,
        })
    }

    pub fn device_path(&self) -> &Path {
        &self.device_path
    }

    fn error(&self, message: std::fmt::Arguments<'_>) -> SourceError {
        SourceError::Device {
            camera: self.camera.clone(),
            message: format!("{}: {message}", self.device_path.display()),
        }
    }
}

impl FrameSource for V4l2Source {
    fn format(&self) -> FrameFormat {
        self.format
    }

    fn paced_by_device(&self) -> bool {
        true
    }

    fn fill(&mut self, out: &mut [u8], _seq: u64, _due_ns: u64) -> Result<u64, SourceError> {
        let (jpeg, meta) = match self.stream.next() {
            Ok(frame) => frame,
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {
                return Err(self.error(format_args!(
                    "no frame for {} ms: camera stopped?",
                    self.timeout.as_millis()
                )));
            }
            Err(e) => return Err(self.error(format_args!("capture failed: {e}"))),
        };
        let dequeued_ns = monotonic_ns();
        // Split borrows: the frame's bytes belong to the stream, the decoder is beside it.
        self.buffers
            .frame(jpeg, meta, dequeued_ns, out)
            .map_err(|e| SourceError::Device {
                camera: self.camera.clone(),
                message: format!("{}: {e}", self.device_path.display()),
            })
    }

    fn report(&mut self, health: &mut Health) {
        if let Some(notice) = self.buffers.take_notice() {
            health.error_fmt(format_args!("{}: {notice}", self.device_path.display()));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use station_config::{CameraSource, PixelFormat};

    #[test]
    fn a_missing_device_is_an_error_naming_camera_and_device() {
        let spec = CameraSpec {
            name: "wrist_top".into(),
            source: CameraSource::V4l2,
            width: 640,
            height: 480,
            rate_hz: 30.0,
            pixel_format: PixelFormat::Rgb8,
            max_readers: 4,
            device: Some(PathBuf::from("/dev/video-does-not-exist")),
        };
        let format = FrameFormat::packed(640, 480, station_msgs::PixelFormat::Rgb8);
        let err = V4l2Source::open(&spec, format)
            .err()
            .expect("no such device here")
            .to_string();
        assert!(
            err.contains("wrist_top") && err.contains("/dev/video-does-not-exist"),
            "{err}"
        );
    }
}
