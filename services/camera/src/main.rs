//! `camera --station <file> --service <name>`: grabs the camera of that service's
//! `[service.camera]` section and publishes its frames on `camera/<name>/frame/v1`.

use anyhow::{Context, anyhow};
use camera::{Grabber, open_source};
use station_ipc::shutdown;
use station_msgs::{ServiceState, monotonic_ns};
use station_rt::{PeriodicTimer, Tick};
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
        anyhow!(
            "{}: service {:?} has no [service.camera] section",
            ctx.station.path.display(),
            ctx.spec.name
        )
    })?;
    let source = open_source(&spec, &ctx.ipc, ctx.station.scene)?;
    let mut grabber =
        Grabber::new(&ctx.ipc, &spec, source).with_context(|| format!("camera {}", spec.name))?;

    ctx.health.set_target_rate_hz(spec.rate_hz);
    ctx.health.ready();
    if grabber.paced_by_device() {
        // A real camera sets the pace: the source waits (with a timeout) for its next frame.
        while !shutdown::requested() {
            let now = monotonic_ns();
            let tick = Tick {
                deadline_ns: now,
                lateness_ns: 0,
                skipped: 0,
                interrupted: false,
            };
            grabber.grab(&tick, &mut ctx.health);
        }
    } else {
        let mut timer = PeriodicTimer::new(spec.period());
        // The frame loop: no allocation, no blocking call but the timer's sleep (a signal ends it).
        while !shutdown::requested() {
            let tick = timer.wait();
            if !tick.interrupted {
                grabber.grab(&tick, &mut ctx.health);
            }
        }
    }
    ctx.health.set_state(ServiceState::Stopping);
    Ok(())
}
