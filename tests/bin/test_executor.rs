//! A stand-in executor for the swap tests: it follows `executor/control` as the real one does
//! (the live instance changes at the next chunk: the next chunk of the new instance is played),
//! asks for a chunk every 200 ms and publishes `executor/status` at 15 Hz, in policy mode (or,
//! with `--mode hold`, playing nothing and asking for nothing).

use station_ipc::shutdown;
use station_msgs::{ExecutorControl, ExecutorMode, ExecutorStatus, PolicyRequest, monotonic_ns};
use std::time::{Duration, Instant};

const TICK: Duration = Duration::from_nanos(66_666_667);
const REQUEST_EVERY: Duration = Duration::from_millis(200);

fn run() -> anyhow::Result<()> {
    let mut ctx = station_service::start()?;
    let control = ctx.ipc.subscriber(&station_msgs::executor_control())?;
    let chunks = ctx.ipc.subscriber(&station_msgs::policy_chunk())?;
    let requests = ctx.ipc.publisher(&station_msgs::policy_request())?;
    let status_pub = ctx.ipc.publisher(&station_msgs::executor_status())?;
    let mode = match ctx.args.extra.iter().position(|a| a == "--mode") {
        Some(k) if ctx.args.extra.get(k + 1).map(String::as_str) == Some("hold") => {
            ExecutorMode::Hold
        }
        _ => ExecutorMode::Policy,
    };
    let mut status = ExecutorStatus {
        mode: mode as u32,
        ..Default::default()
    };
    let mut control_stamp = 0;
    ctx.health.set_target_rate_hz(15.0);
    ctx.health.ready();
    let mut next_request = Instant::now();
    let mut request = PolicyRequest::default();
    while !shutdown::requested() {
        let started = Instant::now();
        while let Some(c) = control.receive()? {
            if c.stamp_ns > control_stamp
                && c.live_policy_instance != ExecutorControl::KEEP_INSTANCE
            {
                control_stamp = c.stamp_ns;
                status.live_policy_instance = c.live_policy_instance;
            }
        }
        while let Some(chunk) = chunks.receive()? {
            status.chunks_received += 1;
            if mode == ExecutorMode::Policy && chunk.policy_instance == status.live_policy_instance
            {
                status.playing_policy_instance = chunk.policy_instance;
                status.playing_chunk_seq = chunk.seq;
                status.playing_action = 0;
            } else {
                status.chunks_ignored += 1;
            }
        }
        if mode == ExecutorMode::Policy && started >= next_request {
            request.seq += 1;
            request.stamp_ns = monotonic_ns();
            request.first_action_ns = request.stamp_ns + 200_000_000;
            request.action_period_ns = TICK.as_nanos() as u64;
            let _ = requests.send(&request);
            status.requests_sent += 1;
            next_request = started + REQUEST_EVERY;
        }
        status.seq += 1;
        status.stamp_ns = monotonic_ns();
        status.actions_played += 1;
        let _ = status_pub.send(&status);
        ctx.health
            .record_iteration(started.elapsed().as_nanos() as u64, 0);
        ctx.health.tick(monotonic_ns());
        std::thread::sleep(TICK);
    }
    Ok(())
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("test-executor: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
