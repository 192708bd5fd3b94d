//! `camera --station <file> --service <name>`: grabs the camera of that service's
//! `[service.camera]` section and publishes its frames on `camera/<name>/frame/v1`.

use anyhow::{Context, anyhow};
use camera::{CameraLoop, Grabber, open_source};
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("camera", run())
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
    let grabber =
        Grabber::new(&ctx.ipc, &spec, source).with_context(|| format!("camera {}", spec.name))?;

    let mut camera = CameraLoop::new(grabber, spec.rate_hz, spec.period());
    station_service::lifecycle::run(&mut ctx.health, &mut camera)?;
    Ok(())
}
