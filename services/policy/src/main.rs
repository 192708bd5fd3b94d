//! `policy --station <file> --service <name> [--checkpoint <dir>] [--instance N]`: the policy
//! server, set by its `[service.policy]` table (device, dtype, warm-up, noise seed, frame ages);
//! `--checkpoint` and `--instance` come from the orchestrator's hot swap.
//!
//! A request is answered from frames exposed after it arrived (at most `fresh_frame_ms`,
//! default 100 ms, 1.5 camera periods at 15 Hz, of waiting): the chunk then starts from the
//! freshest observation instead of one up to a camera period old.
//!
//! Loads and warms up the checkpoint (a NaN at warm-up, a missing file or a wrong tensor shape
//! ends the process with the reason before it reports ready), then answers requests until
//! SIGTERM. Every chunk carries its instance, so the executor can tell a live instance from a
//! shadow started by `orchestrator swap`.

use anyhow::Context;
use candle_core::{DType, Device};
use policy::{
    CandlePolicy, ChunkModel, LoopSettings, PolicyLoop, PolicyPorts, PolicyServer, ServerSettings,
};
use station_config::{PolicyDevice, PolicyDtype};
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("policy", run())
}

fn device(device: PolicyDevice) -> anyhow::Result<Device> {
    match device {
        PolicyDevice::Cpu => Ok(Device::Cpu),
        PolicyDevice::Cuda => Device::new_cuda(0).context("device = \"cuda\""),
    }
}

fn dtype(dtype: PolicyDtype) -> DType {
    match dtype {
        PolicyDtype::F32 => DType::F32,
        PolicyDtype::Bf16 => DType::BF16,
        PolicyDtype::F16 => DType::F16,
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let name = ctx.spec.name.clone();
    // The station file refuses a policy service without its table.
    let settings = ctx.spec.policy.clone().with_context(|| {
        format!(
            "{}: service {name} has no [service.policy] table",
            ctx.station.path.display()
        )
    })?;
    // A hot swap's instance loads the checkpoint the orchestrator names.
    let checkpoint = ctx
        .args
        .checkpoint
        .clone()
        .unwrap_or_else(|| settings.checkpoint.clone());
    let instance = ctx.args.instance;
    let dtype = dtype(settings.dtype);
    let device = device(settings.device)?;

    let model = CandlePolicy::load(&checkpoint, &device, dtype)
        .with_context(|| format!("checkpoint {}", checkpoint.display()))?;
    let warm = model
        .policy()
        .warm_up(settings.warmup)
        .with_context(|| format!("checkpoint {}: warm-up", checkpoint.display()))?;
    // Warm-up inferences are the first latencies the heartbeat reports: the orchestrator checks
    // them against the chunk budget before it lets this instance go live.
    for total_ns in warm.total_ns.iter() {
        ctx.health.record_iteration(*total_ns, 0);
    }
    eprintln!(
        "policy: instance {} loaded {} ({}) in {:?}; warm-up {:?} ms a chunk",
        instance,
        model.model_id(),
        checkpoint.display(),
        dtype,
        warm.total_ns
            .iter()
            .map(|n| n / 1_000_000)
            .collect::<Vec<_>>()
    );

    // The model's cameras must be cameras of this station; their topics are sized there.
    let mut cameras = Vec::new();
    for camera in &model.spec().cameras {
        let spec = ctx
            .station
            .services
            .iter()
            .filter_map(|s| s.camera.as_ref())
            .find(|c| &c.name == camera)
            .with_context(|| {
                format!(
                    "checkpoint {} wants camera {camera:?}, which {} does not have",
                    checkpoint.display(),
                    ctx.station.path.display()
                )
            })?;
        cameras.push((camera.clone(), spec.max_readers));
    }
    let ports = PolicyPorts::open(&ctx.ipc, &cameras)?;
    let server = PolicyServer::new(
        model,
        ServerSettings {
            instance,
            max_frame_age_ns: settings.max_frame_age.as_nanos() as u64,
            noise_seed: settings.noise_seed,
            ..Default::default()
        },
    )?;
    let loop_settings = LoopSettings {
        fresh_frame_ns: settings.fresh_frame.as_nanos() as u64,
        pre_encode: settings.pre_encode,
    };
    let mut policy = PolicyLoop::new(server, ports, loop_settings)?;
    station_service::lifecycle::run(&mut ctx.health, &mut policy)?;
    Ok(())
}
