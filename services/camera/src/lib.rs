//! The camera grabber: one process per camera of the station file. Each frame is written once,
//! by the source, straight into a loaned shared-memory sample and read in place by every reader.

pub mod font;
pub mod frame_stamp;
pub mod mjpeg;
pub mod sim_source;
pub mod synthetic;
pub mod v4l2;
pub mod v4l2_buffer;

use station_config::{CameraSource, CameraSpec};
use station_ipc::{Ipc, IpcError, SlicePublisher};
use station_msgs::{CameraFrameHeader, PixelFormat, ServiceState, monotonic_ns};
use station_rt::{PeriodicTimer, Tick};
use station_service::{Health, Lifecycle};
use std::time::Duration;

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
        Self {
            width,
            height,
            stride: width * pixel_format.bytes_per_pixel() as u32,
            pixel_format,
        }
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

/// Where frames come from: synthetic test patterns, MuJoCo-rendered sim cameras and V4L2 devices
/// behind the same trait.
pub trait FrameSource {
    fn format(&self) -> FrameFormat;

    /// Writes frame `seq` into `out` (exactly `format().frame_bytes()` bytes, every byte
    /// overwritten) and returns its exposure time in CLOCK_MONOTONIC ns. `due_ns` is when the
    /// grabber's timer asked for it. Must not allocate: it runs inside the frame loop (the one
    /// exception: a V4L2 frame's JPEG decoder, whose per-image state zune-jpeg allocates and frees
    /// within the call; see [`mjpeg`]).
    fn fill(&mut self, out: &mut [u8], seq: u64, due_ns: u64) -> Result<u64, SourceError>;

    /// True when `fill` itself waits for the device's next frame (a real camera sets the pace);
    /// false when the grabber's timer must pace it (generated frames).
    fn paced_by_device(&self) -> bool {
        false
    }

    /// Tells the operator, in `health`, what the device said since the last call (a V4L2 camera
    /// whose stamps are not on our clock). Called after each `fill`; must not allocate.
    fn report(&mut self, _health: &mut Health) {}
}

pub fn pixel_format(spec: &CameraSpec) -> PixelFormat {
    match spec.pixel_format {
        station_config::PixelFormat::Rgb8 => PixelFormat::Rgb8,
        station_config::PixelFormat::Bgr8 => PixelFormat::Bgr8,
        station_config::PixelFormat::Gray8 => PixelFormat::Gray8,
    }
}

/// Builds the source the station file asks for. Source `"sim"` renders the station's `scene`
/// (set whenever the station has a sim camera: the station file checks it) from the sim's world
/// state, read through `ipc`.
pub fn open_source(
    spec: &CameraSpec,
    ipc: &Ipc,
    scene: Option<station_config::Scene>,
) -> Result<Box<dyn FrameSource>, SourceError> {
    let format = FrameFormat::packed(spec.width, spec.height, pixel_format(spec));
    match spec.source {
        CameraSource::Synthetic => Ok(Box::new(synthetic::TestPattern::new(format))),
        CameraSource::V4l2 => Ok(Box::new(v4l2::V4l2Source::open(spec, format)?)),
        CameraSource::Sim => {
            let scene = scene.ok_or_else(|| SourceError::Device {
                camera: spec.name.clone(),
                message: "a sim camera needs the station's `scene`".into(),
            })?;
            Ok(Box::new(sim_source::SimCameraSource::open(
                spec, format, ipc, scene,
            )?))
        }
    }
}

/// One camera's publishing side: a source and the loaned-memory publisher it writes into.
pub struct Grabber {
    source: Box<dyn FrameSource>,
    publisher: SlicePublisher<CameraFrameHeader>,
    format: FrameFormat,
    seq: u64,
    source_start_ns: u64,
    /// The source failed on the last tick (a camera that stopped): reported as `Degraded`.
    degraded: bool,
}

impl Grabber {
    /// Opens the camera's frame topic with room for exactly one frame of the source's format
    /// per sample.
    pub fn new(
        ipc: &Ipc,
        spec: &CameraSpec,
        source: Box<dyn FrameSource>,
    ) -> Result<Self, IpcError> {
        let format = source.format();
        let topic = station_msgs::camera_frame(&spec.name, spec.max_readers);
        let publisher = ipc.slice_publisher(&topic, format.frame_bytes())?;
        Ok(Self {
            source,
            publisher,
            format,
            seq: 0,
            source_start_ns: monotonic_ns(),
            degraded: false,
        })
    }

    pub fn format(&self) -> FrameFormat {
        self.format
    }

    pub fn paced_by_device(&self) -> bool {
        self.source.paced_by_device()
    }

    /// Frames published so far.
    pub fn frames(&self) -> u64 {
        self.seq
    }

    /// One timer tick: loan, let the source write the frame in place, stamp, send. Allocates
    /// nothing beyond what the source's decoder does (see [`FrameSource::fill`]) and blocks on
    /// nothing; failures are counted in `health`.
    pub fn grab(&mut self, tick: &Tick, health: &mut Health) {
        let work_start = monotonic_ns();
        health.record_deadline_misses(tick.skipped);
        match self.publisher.loan(self.format.frame_bytes()) {
            Ok(mut frame) => match self
                .source
                .fill(frame.payload_mut(), self.seq, tick.deadline_ns)
            {
                Ok(exposure_ns) => {
                    *frame.header_mut() = CameraFrameHeader {
                        seq: self.seq,
                        exposure_ns,
                        publish_ns: monotonic_ns(),
                        source_start_ns: self.source_start_ns,
                        width: self.format.width,
                        height: self.format.height,
                        stride: self.format.stride,
                        pixel_format: self.format.pixel_format.code(),
                    };
                    if let Err(e) = frame.send() {
                        health.error_fmt(format_args!("{}: {e}", self.publisher.topic()));
                    }
                    self.seq += 1;
                    if self.degraded {
                        self.degraded = false;
                        health.set_state(ServiceState::Active);
                    }
                }
                Err(e) => {
                    health.error_fmt(format_args!("{e}"));
                    if !self.degraded {
                        self.degraded = true;
                        health.set_state(ServiceState::Degraded);
                    }
                }
            },
            Err(e) => health.error_fmt(format_args!("{}: {e}", self.publisher.topic())),
        }
        self.source.report(health);
        let now = monotonic_ns();
        health.set_publish_failures(self.publisher.failures());
        health.record_iteration(now - work_start, tick.lateness_ns);
        health.tick(now);
    }
}

/// A grabber on the service lifecycle: each [`Lifecycle::process`] is one frame, paced by the
/// device (a real camera: the source waits, with a timeout, for its next frame) or by a periodic
/// timer at the camera's rate (generated and rendered frames: no allocation, no blocking call but
/// the timer's sleep, which a signal ends).
pub struct CameraLoop {
    grabber: Grabber,
    rate_hz: f64,
    timer: Option<PeriodicTimer>,
}

impl CameraLoop {
    pub fn new(grabber: Grabber, rate_hz: f64, period: Duration) -> Self {
        let timer = (!grabber.paced_by_device()).then(|| PeriodicTimer::new(period));
        Self {
            grabber,
            rate_hz,
            timer,
        }
    }

    pub fn grabber(&self) -> &Grabber {
        &self.grabber
    }
}

impl Lifecycle for CameraLoop {
    type Error = core::convert::Infallible;

    fn target_rate_hz(&self) -> f64 {
        self.rate_hz
    }

    fn process(&mut self, health: &mut Health) -> Result<(), Self::Error> {
        let tick = match &mut self.timer {
            Some(timer) => timer.wait(),
            None => Tick {
                deadline_ns: monotonic_ns(),
                lateness_ns: 0,
                skipped: 0,
                interrupted: false,
            },
        };
        if !tick.interrupted {
            self.grabber.grab(&tick, health);
        }
        Ok(())
    }
}
