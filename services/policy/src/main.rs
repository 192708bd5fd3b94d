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
use policy::{CandlePolicy, ChunkModel, PolicyServer, ServerSettings};
use station_config::{PolicyDevice, PolicyDtype};
use station_ipc::{Publisher, SliceSubscriber, Subscriber, shutdown};
use station_msgs::{ActionChunk, CameraFrameHeader, ServiceState, monotonic_ns};
use std::process::ExitCode;
use std::time::Duration;

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy: {e:#}");
            ExitCode::FAILURE
        }
    }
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
    let mut frames: Vec<SliceSubscriber<CameraFrameHeader>> = Vec::new();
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
        frames.push(
            ctx.ipc
                .slice_subscriber(&station_msgs::camera_frame(camera, spec.max_readers))?,
        );
    }
    let requests: Subscriber<station_msgs::PolicyRequest> = ctx
        .ipc
        .waiting_subscriber(&station_msgs::policy_request())?;
    let arm = ctx.ipc.subscriber(&station_msgs::arm_state())?;
    let hand = ctx.ipc.subscriber(&station_msgs::hand_state())?;
    let chunks: Publisher<ActionChunk> = ctx.ipc.publisher(&station_msgs::policy_chunk())?;

    let mut server = PolicyServer::new(
        model,
        ServerSettings {
            instance: instance,
            max_frame_age_ns: settings.max_frame_age.as_nanos() as u64,
            noise_seed: settings.noise_seed,
            ..Default::default()
        },
    )?;
    ctx.health.set_target_rate_hz(0.0);
    ctx.health.ready();

    // A request waits here until every camera has a frame exposed after it (or the wait ends).
    let mut pending: Option<(station_msgs::PolicyRequest, u64)> = None;
    let mut degraded = false;
    while !shutdown::requested() {
        if pending.is_some() {
            // Waiting for fresh frames: poll the cameras closely.
            std::thread::sleep(Duration::from_millis(1));
        } else {
            requests.wait(Duration::from_millis(10));
        }
        while let Some(s) = arm.receive()? {
            server.on_arm_state(s.payload());
        }
        while let Some(s) = hand.receive()? {
            server.on_hand_state(s.payload());
        }
        for (index, sub) in frames.iter().enumerate() {
            // After a long inference a backlog waits: only the last two frames matter (the
            // newest and the one a step before it).
            let mut last = [None, None];
            while let Some(frame) = sub.receive()? {
                last = [last[1].take(), Some(frame)];
            }
            for frame in last.into_iter().flatten() {
                if let Err(e) = server.on_frame(index, frame.user_header(), frame.payload()) {
                    ctx.health.error_fmt(format_args!("{e}"));
                }
            }
        }
        if let Some(request) = requests.latest()?.map(|r| *r.payload()) {
            // A newer request replaces one still waiting: the executor wants the newest.
            pending = Some((
                request,
                monotonic_ns() + settings.fresh_frame.as_nanos() as u64,
            ));
        }
        let now = monotonic_ns();
        match pending {
            Some((request, deadline))
                if server.has_frames_since(request.stamp_ns) || now >= deadline =>
            {
                pending = None;
                match server.answer(&request) {
                    Ok(chunk) => {
                        ctx.health.record_iteration(chunk.total_ns, 0);
                        if let Err(e) = chunks.send(&chunk) {
                            ctx.health.error_fmt(format_args!(
                                "cannot publish chunk {}: {e:?}",
                                chunk.seq
                            ));
                        }
                        if degraded {
                            degraded = false;
                            ctx.health.set_state(ServiceState::Ready);
                        }
                    }
                    Err(e) => {
                        // The executor holds until an answer comes; the heartbeat says why.
                        ctx.health
                            .error_fmt(format_args!("request {}: {e}", request.seq));
                        if !degraded {
                            degraded = true;
                            ctx.health.set_state(ServiceState::Degraded);
                        }
                    }
                }
            }
            Some(_) => {}
            None if settings.pre_encode => {
                if let Err(e) = server.encode_newest() {
                    ctx.health.error_fmt(format_args!("{e}"));
                }
            }
            None => {}
        }
        ctx.health.tick(monotonic_ns());
    }
    ctx.health.set_state(ServiceState::Stopping);
    Ok(())
}
