//! `camera --station <file> --service <name>`: grabs the camera of that service's
//! `[service.camera]` section and publishes its frames on `camera/<name>/frame/v1`.

use anyhow::{Context, anyhow};
use camera::open_source;
use station_ipc::shutdown;
use station_msgs::{CameraFrameHeader, ServiceState, monotonic_ns};
use station_rt::PeriodicTimer;
use std::process::ExitCode;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("camera: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let spec = ctx.spec.camera.clone().ok_or_else(|| {
        anyhow!("{}: service {:?} has no [service.camera] section", ctx.station.path.display(), ctx.spec.name)
    })?;
    let mut source = open_source(&spec)?;
    let format = source.format();
    let frame_bytes = format.frame_bytes();
    let topic = station_msgs::camera_frame(&spec.name, spec.max_readers);
    let publisher = ctx.ipc.slice_publisher(&topic, frame_bytes).with_context(|| format!("camera {}", spec.name))?;

    let source_start_ns = monotonic_ns();
    let mut timer = PeriodicTimer::new(spec.period());
    ctx.health.set_target_rate_hz(spec.rate_hz);
    ctx.health.ready();

    let mut seq: u64 = 0;
    // The frame loop: no allocation, no blocking call but the timer's sleep.
    while !shutdown::requested() {
        let tick = timer.wait();
        if tick.interrupted {
            continue;
        }
        let work_start = monotonic_ns();
        ctx.health.record_deadline_misses(tick.skipped);
        match publisher.loan(frame_bytes) {
            Ok(mut frame) => match source.fill(frame.payload_mut(), seq, tick.deadline_ns) {
                Ok(exposure_ns) => {
                    *frame.header_mut() = CameraFrameHeader {
                        seq,
                        exposure_ns,
                        publish_ns: monotonic_ns(),
                        source_start_ns,
                        width: format.width,
                        height: format.height,
                        stride: format.stride,
                        pixel_format: format.pixel_format.code(),
                    };
                    if let Err(e) = frame.send() {
                        ctx.health.error_fmt(format_args!("{}: {e}", publisher.topic()));
                    }
                    seq += 1;
                }
                Err(e) => ctx.health.error_fmt(format_args!("{e}")),
            },
            Err(e) => ctx.health.error_fmt(format_args!("{}: {e}", publisher.topic())),
        }
        let now = monotonic_ns();
        ctx.health.set_publish_failures(publisher.failures());
        ctx.health.record_iteration(now - work_start, tick.lateness_ns);
        ctx.health.tick(now);
    }
    ctx.health.set_state(ServiceState::Stopping);
    Ok(())
}
