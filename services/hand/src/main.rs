//! `hand --station <file> --service <name>`: the 1 kHz joint-space controller of the 16-DoF
//! hand, on the backend of its `[service.hand]` table. Only the `sim` backend exists in this
//! build; `tendon` fails at start with a clear error.

use hand::{AnyHandBackend, HandController, HandLawConfig};
use station_config::HandBackendKind;
use std::process::ExitCode;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hand: {e:#}");
            ExitCode::FAILURE
        }
    }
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
    let state_timeout = spec.state_timeout;
    let mut controller = HandController::start(
        &ctx.ipc,
        backend,
        HandLawConfig::default(),
        spec.first_state_timeout,
    )?;
    // The 1 kHz loop: paced by the hardware's states, no allocation, no other wait.
    ctx.health.run_until_shutdown(1000.0, |health| {
        controller.step(health, state_timeout).map(drop)
    })?;
    Ok(())
}
