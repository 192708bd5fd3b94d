//! `arm --station <file> --service <name>`: the 1 kHz Cartesian impedance controller on the
//! backend of its `[service.arm]` table (`sim`, or `franka` at `robot_ip`).

use anyhow::bail;
use arm::ArmController;
use arm::backend::{ArmBackend, FrankaBackend, SimBackend};
use arm_control::PipelineConfig;
use station_config::{ArmBackendKind, ArmSpec};
use std::process::ExitCode;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("arm: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    // Every arm service has its table (defaults filled in by the station file).
    let spec = ctx.spec.arm.clone().unwrap_or_default();
    match (spec.backend, spec.robot_ip) {
        (ArmBackendKind::Sim, _) => {
            let backend = SimBackend::open(&ctx.ipc)?;
            control(&mut ctx, backend, &spec)
        }
        (ArmBackendKind::Franka, Some(ip)) => {
            let backend = FrankaBackend::connect(ip)?;
            control(&mut ctx, backend, &spec)
        }
        (ArmBackendKind::Franka, None) => bail!(
            "{}: service {}: backend \"franka\" needs robot_ip",
            ctx.station.path.display(),
            ctx.spec.name
        ),
    }
}

fn control<B: ArmBackend>(
    ctx: &mut station_service::ServiceContext,
    backend: B,
    spec: &ArmSpec,
) -> anyhow::Result<()> {
    let state_timeout = spec.state_timeout;
    let mut controller = ArmController::start(
        &ctx.ipc,
        backend,
        PipelineConfig::default(),
        spec.first_state_timeout,
    )?;
    // The 1 kHz loop: paced by the hardware's states, no allocation, no other wait.
    ctx.health.run_until_shutdown(1000.0, |health| {
        controller.step(health, state_timeout).map(drop)
    })?;
    Ok(())
}
