//! `policy --station <file> --service <name> --checkpoint <dir> [--instance N] [--device cpu|cuda]
//! [--dtype f32|bf16|f16] [--warmup N] [--noise-seed N] [--no-pre-encode] [--max-frame-age-ms N]`
//!
//! A request is answered from frames exposed after it arrived (at most `--fresh-frame-ms`,
//! default 100 ms, 1.5 camera periods at 15 Hz, of waiting): the chunk then starts from the
//! freshest observation instead of one up to a camera period old.
//!
//! Loads and warms up the checkpoint (a NaN at warm-up, a missing file or a wrong tensor shape
//! ends the process with the reason before it reports ready), then answers requests until
//! SIGTERM. Every chunk carries `--instance`, so the executor can tell a live instance from a
//! shadow started by `orchestrator swap`.

use anyhow::{Context, bail};
use candle_core::{DType, Device};
use policy::{
    CandlePolicy, ChunkModel, LoopSettings, PolicyLoop, PolicyPorts, PolicyServer, ServerSettings,
};
use std::path::PathBuf;
use std::process::ExitCode;

fn main() -> ExitCode {
    station_service::exit_code("policy", run())
}

struct Args {
    checkpoint: Option<PathBuf>,
    instance: u64,
    device: String,
    dtype: DType,
    warmup: usize,
    noise_seed: u64,
    pre_encode: bool,
    max_frame_age_ms: u64,
    fresh_frame_ms: u64,
}

fn parse_args(extra: &[String]) -> anyhow::Result<Args> {
    let mut a = Args {
        checkpoint: None,
        instance: 1,
        device: "cpu".into(),
        dtype: DType::F32,
        warmup: 3,
        noise_seed: 0,
        pre_encode: true,
        max_frame_age_ms: 500,
        fresh_frame_ms: 100,
    };
    let mut it = extra.iter();
    while let Some(arg) = it.next() {
        let mut value = |name: &str| it.next().with_context(|| format!("{name} needs a value"));
        match arg.as_str() {
            "--checkpoint" => a.checkpoint = Some(PathBuf::from(value("--checkpoint")?)),
            "--instance" => a.instance = value("--instance")?.parse().context("--instance")?,
            "--device" => a.device = value("--device")?.clone(),
            "--dtype" => {
                a.dtype = match value("--dtype")?.as_str() {
                    "f32" => DType::F32,
                    "bf16" => DType::BF16,
                    "f16" => DType::F16,
                    other => bail!("--dtype {other:?}: expected f32, bf16 or f16"),
                }
            }
            "--warmup" => a.warmup = value("--warmup")?.parse().context("--warmup")?,
            "--noise-seed" => {
                a.noise_seed = value("--noise-seed")?.parse().context("--noise-seed")?
            }
            "--no-pre-encode" => a.pre_encode = false,
            "--max-frame-age-ms" => {
                a.max_frame_age_ms = value("--max-frame-age-ms")?
                    .parse()
                    .context("--max-frame-age-ms")?
            }
            "--fresh-frame-ms" => {
                a.fresh_frame_ms = value("--fresh-frame-ms")?
                    .parse()
                    .context("--fresh-frame-ms")?
            }
            other => bail!("unknown argument {other:?}"),
        }
    }
    if a.instance == 0 {
        bail!("--instance must be at least 1");
    }
    Ok(a)
}

fn device(name: &str) -> anyhow::Result<Device> {
    match name {
        "cpu" => Ok(Device::Cpu),
        "cuda" => Device::new_cuda(0).context("--device cuda"),
        other => bail!("--device {other:?}: expected cpu or cuda"),
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let name = ctx.spec.name.clone();
    let args = parse_args(&ctx.args.extra).with_context(|| format!("service {name} args"))?;
    let checkpoint = args
        .checkpoint
        .clone()
        .or_else(|| ctx.spec.policy.as_ref().map(|p| p.checkpoint.clone()))
        .with_context(|| {
            format!("service {name}: no --checkpoint and no [service.policy] checkpoint")
        })?;
    let device = device(&args.device)?;

    let model = CandlePolicy::load(&checkpoint, &device, args.dtype)
        .with_context(|| format!("checkpoint {}", checkpoint.display()))?;
    let warm = model
        .policy()
        .warm_up(args.warmup)
        .with_context(|| format!("checkpoint {}: warm-up", checkpoint.display()))?;
    // Warm-up inferences are the first latencies the heartbeat reports: the orchestrator checks
    // them against the chunk budget before it lets this instance go live.
    for total_ns in warm.total_ns.iter() {
        ctx.health.record_iteration(*total_ns, 0);
    }
    eprintln!(
        "policy: instance {} loaded {} ({}) in {:?}; warm-up {:?} ms a chunk",
        args.instance,
        model.model_id(),
        checkpoint.display(),
        args.dtype,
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
            instance: args.instance,
            max_frame_age_ns: args.max_frame_age_ms * 1_000_000,
            noise_seed: args.noise_seed,
            ..Default::default()
        },
    )?;
    let settings = LoopSettings {
        fresh_frame_ns: args.fresh_frame_ms * 1_000_000,
        pre_encode: args.pre_encode,
    };
    let mut policy = PolicyLoop::new(server, ports, settings)?;
    station_service::lifecycle::run(&mut ctx.health, &mut policy)?;
    Ok(())
}
