//! `arm --station <file> --service <name>`: the 1 kHz Cartesian impedance controller on the
//! backend of its `[service.arm]` table (`sim`, or `franka` at `robot_ip`).

use anyhow::bail;
use arm::backend::{Backend, FrankaBackend, SimArm};
use arm::{ArmController, ArmLoop};
use arm_control::PipelineConfig;
use station_config::{ArmBackendKind, ArmSpec};
use station_msgs::ArmHardwareState;
use station_service::hardware::HardwareConfig;
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("arm", run())
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    // Every arm service has its table (defaults filled in by the station file).
    let spec = ctx.spec.arm.clone().unwrap_or_default();
    match (spec.backend, spec.robot_ip) {
        (ArmBackendKind::Sim, _) => {
            let backend = SimArm::open_arm(&ctx.ipc)?;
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

fn control<B: Backend<State = ArmHardwareState, Command = [f64; 7]>>(
    ctx: &mut station_service::ServiceContext,
    backend: B,
    spec: &ArmSpec,
) -> anyhow::Result<()> {
    let hardware = HardwareConfig {
        state_timeout: spec.state_timeout,
        first_state_timeout: spec.first_state_timeout,
        ..arm::HARDWARE
    };
    let controller = ArmController::configure(&ctx.ipc, PipelineConfig::default())?;
    let mut arm = ArmLoop::configure(&ctx.ipc, backend, controller, hardware)?;
    // Activate (the first state), then the 1 kHz loop: paced by the hardware's states, no
    // allocation, no other wait.
    station_service::lifecycle::run(&mut ctx.health, &mut arm)?;
    Ok(())
}
