//! A V4L2 (UVC) camera streaming MJPEG: memory-mapped capture buffers, each frame decoded once
//! straight into the loaned shared-memory sample. Frames carry the driver's capture time stamp
//! (CLOCK_MONOTONIC), not the time we got around to publishing them.

use crate::mjpeg::MjpegDecoder;
use crate::{FrameFormat, FrameSource, SourceError};
use station_config::CameraSpec;
use std::path::{Path, PathBuf};
use std::time::Duration;
use v4l::buffer::{Flags, Type};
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
    decoder: MjpegDecoder,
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
        let decoder = MjpegDecoder::new(
            spec.width as usize,
            spec.height as usize,
            format.pixel_format,
            max_jpeg,
        );
        Ok(Self {
            camera: spec.name.clone(),
            device_path: path,
            format,
            decoder,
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

/// The driver's buffer time stamp in CLOCK_MONOTONIC ns. UVC stamps the start of the frame
/// (`TSTAMP_SRC_SOE`) or its end (`TSTAMP_SRC_EOF`); either is closer to the exposure than any
/// time we could take after dequeuing.
fn buffer_time_ns(sec: i64, usec: i64) -> u64 {
    (sec.max(0) as u64) * 1_000_000_000 + (usec.max(0) as u64) * 1_000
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
        if !meta.flags.contains(Flags::TIMESTAMP_MONOTONIC) {
            // Every mainline driver stamps monotonic; anything else cannot be compared with ours.
            let flags = meta.flags;
            return Err(SourceError::Device {
                camera: self.camera.clone(),
                message: format!(
                    "{}: buffer time stamp is not CLOCK_MONOTONIC (flags {flags:?})",
                    self.device_path.display()
                ),
            });
        }
        let exposure_ns = buffer_time_ns(meta.timestamp.sec, meta.timestamp.usec);
        let used = (meta.bytesused as usize).min(jpeg.len());
        // Split borrows: the decoder is separate from the stream's buffer.
        let result = self.decoder.decode_into(&jpeg[..used], out);
        result.map_err(|e| SourceError::Device {
            camera: self.camera.clone(),
            message: format!("{}: {e}", self.device_path.display()),
        })?;
        Ok(exposure_ns)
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

    #[test]
    fn buffer_time_stamps_convert_to_ns() {
        assert_eq!(buffer_time_ns(12, 345_678), 12_345_678_000);
        assert_eq!(buffer_time_ns(-1, 5), 5_000);
    }
}
