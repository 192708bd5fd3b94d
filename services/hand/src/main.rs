//! `hand --station <file> --service <name> [--backend sim|<other>]`: the 1 kHz joint-space
//! controller of the 16-DoF hand. Only the `sim` backend exists in this build; any other name
//! fails at start with a clear error.

use anyhow::{Context, bail};
use hand::{AnyHandBackend, HandController, HandLawConfig};
use std::process::ExitCode;
use std::time::Duration;

/// How long a (re)started controller waits for the hand's first state.
const FIRST_STATE: Duration = Duration::from_secs(5);
/// A missing state for this long is reported; the hardware's own brake acts after 20 ms.
const STATE_TIMEOUT: Duration = Duration::from_millis(5);

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hand: {e:#}");
            ExitCode::FAILURE
        }
    }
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
    let mut controller =
        HandController::start(&ctx.ipc, backend, HandLawConfig::default(), FIRST_STATE)?;
    // The 1 kHz loop: paced by the hardware's states, no allocation, no other wait.
    ctx.health.run_until_shutdown(1000.0, |health| {
        controller.step(health, STATE_TIMEOUT).map(drop)
    })?;
    Ok(())
}
