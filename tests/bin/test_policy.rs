//! A stand-in policy process for the swap tests: the real lifecycle (`station_service::start`,
//! `--instance`, heartbeat, Ready after warm-up), with behaviour read from its checkpoint folder
//! instead of a model, so a test can make a checkpoint good, slow, broken or different:
//!
//! - `fail`: exit with its text as the error before reporting ready (a broken checkpoint);
//! - `warmup_ms`: warm-up inference time reported in the heartbeat (default 5);
//! - `ready_after_ms`: time loading takes (default 0);
//! - `offset`: value of every action (default 0), so two checkpoints' chunks differ by it.
//!
//! Every request is answered with a chunk carrying `--instance` and the request's `seq`.

use anyhow::{Context, bail};
use station_ipc::shutdown;
use station_msgs::{ACTION_DIM, ActionChunk, CHUNK_ACTIONS, FixedStr, monotonic_ns};
use std::path::{Path, PathBuf};
use std::time::Duration;

fn read(dir: &Path, name: &str) -> Option<String> {
    std::fs::read_to_string(dir.join(name))
        .ok()
        .map(|s| s.trim().to_string())
}

fn number<T: std::str::FromStr>(dir: &Path, name: &str, default: T) -> anyhow::Result<T> {
    match read(dir, name) {
        None => Ok(default),
        Some(text) => text
            .parse()
            .ok()
            .with_context(|| format!("{}: not a number: {text:?}", dir.join(name).display())),
    }
}

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let checkpoint: PathBuf = ctx
        .args
        .checkpoint
        .clone()
        .context("--checkpoint is missing")?;
    if !checkpoint.is_dir() {
        bail!("checkpoint {} does not exist", checkpoint.display());
    }
    std::thread::sleep(Duration::from_millis(number(
        &checkpoint,
        "ready_after_ms",
        0,
    )?));
    if let Some(why) = read(&checkpoint, "fail") {
        bail!("checkpoint {}: {why}", checkpoint.display());
    }
    let warmup_ns = number::<u64>(&checkpoint, "warmup_ms", 5)? * 1_000_000;
    let offset: f32 = number(&checkpoint, "offset", 0.0)?;
    for _ in 0..3 {
        ctx.health.record_iteration(warmup_ns, 0);
    }
    let requests = ctx
        .ipc
        .waiting_subscriber(&station_msgs::policy_request())?;
    let chunks = ctx.ipc.publisher(&station_msgs::policy_chunk())?;
    ctx.health.ready();
    let mut chunk = ActionChunk {
        policy_instance: ctx.args.instance,
        actions: [[offset; ACTION_DIM]; CHUNK_ACTIONS],
        model_id: FixedStr::new(&checkpoint.display().to_string()),
        total_ns: warmup_ns,
        ..Default::default()
    };
    while !shutdown::requested() {
        requests.wait(Duration::from_millis(20));
        while let Some(request) = requests.receive()? {
            chunk.seq += 1;
            chunk.stamp_ns = monotonic_ns();
            chunk.request_seq = request.seq;
            chunk.first_action_ns = request.first_action_ns;
            chunk.action_period_ns = request.action_period_ns;
            let _ = chunks.send(&chunk);
            ctx.health.record_iteration(warmup_ns, 0);
        }
        ctx.health.tick(monotonic_ns());
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("test-policy: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
