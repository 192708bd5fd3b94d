//! `hand --station <file> --service <name>`: the 1 kHz joint-space controller of the 16-DoF
//! hand, on the backend of its `[service.hand]` table. Only the `sim` backend exists in this
//! build; `tendon` fails at start with a clear error.

use hand::{AnyHandBackend, HandController, HandLawConfig, HandLoop};
use station_config::HandBackendKind;
use station_service::hardware::HardwareConfig;
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("hand", run())
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    // Every hand service has its table (defaults filled in by the station file).
    let spec = ctx.spec.hand.clone().unwrap_or_default();
    let backend_name = match spec.backend {
        HandBackendKind::Sim => "sim",
        HandBackendKind::Tendon => "tendon",
    };
    let backend = AnyHandBackend::open(&ctx.ipc, backend_name)?;
    let hardware = HardwareConfig {
        state_timeout: spec.state_timeout,
        first_state_timeout: spec.first_state_timeout,
        ..hand::HARDWARE
    };
    let controller = HandController::configure(&ctx.ipc, HandLawConfig::default())?;
    let mut hand = HandLoop::configure(&ctx.ipc, backend, controller, hardware)?;
    // Activate (the first state), then the 1 kHz loop: paced by the hardware's states, no
    // allocation, no other wait.
    station_service::lifecycle::run(&mut ctx.health, &mut hand)?;
    Ok(())
}
