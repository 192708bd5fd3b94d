//! `hand --station <file> --service <name>`: the joint-space controller of the 16-DoF hand, on
//! the backend of its `[service.hand]` table: `sim` (1 kHz), or `tendon`, the real hand on its
//! servo bus (`port`, `baud_rate`, `rate_hz`, `hand_file`), at the bus rate.

use hand::{AnyHandBackend, HandController, HandLawConfig, HandLoop};
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("hand", run())
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    // Every hand service has its table (defaults filled in by the station file).
    let spec = ctx.spec.hand.clone().unwrap_or_default();
    let (hardware, law) = hand::loop_settings(&spec, hand::HARDWARE, HandLawConfig::default());
    // A real hand's servos get the law's torque limits as their goal currents.
    let backend = AnyHandBackend::open(&ctx.ipc, &spec, &law.gains.tau_max)?;
    let controller = HandController::configure(&ctx.ipc, law)?;
    let mut hand = HandLoop::configure(&ctx.ipc, backend, controller, hardware)?;
    // Activate (the first state), then the loop: paced by the hardware's states, no
    // allocation, no other wait.
    station_service::lifecycle::run(&mut ctx.health, &mut hand)?;
    Ok(())
}
