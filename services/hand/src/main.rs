//! `hand --station <file> --service <name> [--backend sim|<other>]`: the 1 kHz joint-space
//! controller of the 16-DoF hand. Only the `sim` backend exists in this build; any other name
//! fails at start with a clear error.

use anyhow::{Context, bail};
use hand::{AnyHandBackend, HandController, HandLawConfig, HandLoop};
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("hand", run())
}

fn parse_args(extra: &[String]) -> anyhow::Result<String> {
    let mut backend = "sim".to_string();
    let mut args = extra.iter();
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--backend" => backend = args.next().context("--backend needs a name (sim)")?.clone(),
            other => bail!("unknown argument {other:?} (expected --backend)"),
        }
    }
    Ok(backend)
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let backend_name =
        parse_args(&ctx.args.extra).with_context(|| format!("service {} args", ctx.spec.name))?;
    let backend = AnyHandBackend::open(&ctx.ipc, &backend_name)?;
    let controller = HandController::configure(&ctx.ipc, HandLawConfig::default())?;
    let mut hand = HandLoop::configure(&ctx.ipc, backend, controller, hand::HARDWARE)?;
    // Activate (the first state), then the 1 kHz loop: paced by the hardware's states, no
    // allocation, no other wait.
    station_service::lifecycle::run(&mut ctx.health, &mut hand)?;
    Ok(())
}
