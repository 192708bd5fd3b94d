//! `arm --station <file> --service <name> [--backend sim|franka] [--robot-ip IP]`: the 1 kHz
//! Cartesian impedance controller.

use anyhow::{Context, bail};
use arm::backend::{Backend, FrankaBackend, SimArm};
use arm::{ArmController, ArmLoop};
use arm_control::PipelineConfig;
use station_msgs::ArmHardwareState;
use std::net::IpAddr;
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("arm", run())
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
            let backend = SimArm::open_arm(&ctx.ipc)?;
            control(&mut ctx, backend)
        }
        BackendChoice::Franka(ip) => {
            let backend = FrankaBackend::connect(ip)?;
            control(&mut ctx, backend)
        }
    }
}

fn control<B: Backend<State = ArmHardwareState, Command = [f64; 7]>>(
    ctx: &mut station_service::ServiceContext,
    backend: B,
) -> anyhow::Result<()> {
    let controller = ArmController::configure(&ctx.ipc, PipelineConfig::default())?;
    let mut arm = ArmLoop::configure(&ctx.ipc, backend, controller, arm::HARDWARE)?;
    // Activate (the first state), then the 1 kHz loop: paced by the hardware's states, no
    // allocation, no other wait.
    station_service::lifecycle::run(&mut ctx.health, &mut arm)?;
    Ok(())
}
