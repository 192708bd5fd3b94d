//! `arm --station <file> --service <name> [--backend sim|franka] [--robot-ip IP]`: the 1 kHz
//! Cartesian impedance controller.

use anyhow::{Context, bail};
use arm::ArmController;
use arm::backend::{ArmBackend, FrankaBackend, SimBackend};
use arm_control::PipelineConfig;
use std::net::IpAddr;
use std::process::ExitCode;
use std::time::Duration;

/// How long a (re)started controller waits for the robot's first state.
const FIRST_STATE: Duration = Duration::from_secs(5);
/// A missing state for this long is reported; the hardware's own reflex acts after 20 ms.
const STATE_TIMEOUT: Duration = Duration::from_millis(5);

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("arm: {e:#}");
            ExitCode::FAILURE
        }
    }
}

enum BackendChoice {
    Sim,
    Franka(IpAddr),
}

fn parse_args(extra: &[String]) -> anyhow::Result<BackendChoice> {
    let (mut backend, mut ip) = ("sim".to_string(), None);
    let mut args = extra.iter();
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--backend" => {
                backend = args
                    .next()
                    .context("--backend needs sim or franka")?
                    .clone()
            }
            "--robot-ip" => {
                ip = Some(
                    args.next()
                        .context("--robot-ip needs an address")?
                        .parse::<IpAddr>()
                        .context("--robot-ip")?,
                )
            }
            other => bail!("unknown argument {other:?} (expected --backend, --robot-ip)"),
        }
    }
    match backend.as_str() {
        "sim" => Ok(BackendChoice::Sim),
        "franka" => Ok(BackendChoice::Franka(
            ip.context("--backend franka needs --robot-ip")?,
        )),
        other => bail!("unknown backend {other:?} (sim or franka)"),
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let choice =
        parse_args(&ctx.args.extra).with_context(|| format!("service {} args", ctx.spec.name))?;
    match choice {
        BackendChoice::Sim => {
            let backend = SimBackend::open(&ctx.ipc)?;
            control(&mut ctx, backend)
        }
        BackendChoice::Franka(ip) => {
            let backend = FrankaBackend::connect(ip)?;
            control(&mut ctx, backend)
        }
    }
}

fn control<B: ArmBackend>(
    ctx: &mut station_service::ServiceContext,
    backend: B,
) -> anyhow::Result<()> {
    let mut controller =
        ArmController::start(&ctx.ipc, backend, PipelineConfig::default(), FIRST_STATE)?;
    // The 1 kHz loop: paced by the hardware's states, no allocation, no other wait.
    ctx.health.run_until_shutdown(1000.0, |health| {
        controller.step(health, STATE_TIMEOUT).map(drop)
    })?;
    Ok(())
}
