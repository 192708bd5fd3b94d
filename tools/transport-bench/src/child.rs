//! The receiver process: pinned to CPU 1, it opens each run's receiver, records one-way latency
//! into a LatencyHistogram per point and transport, and reports percentiles back.

use crate::proto::{Control, Pcts, Reply, Request, RunResult};
use crate::transport::{END, Job, Kind, Rate, Receiver, WARMUP};
use crate::{Nodes, raw, typed, uds};
use anyhow::{Context, Result};
use station_rt::{LatencyHistogram, monotonic_ns};
use std::collections::HashMap;
use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::Path;

/// Latencies above 10 s are clamped (and counted): nothing here should come near that.
pub const HIGHEST_NS: u64 = 10_000_000_000;

pub fn run(prefix: &str, root: &Path, cpu: usize) -> Result<()> {
    // Die with the parent even if it is SIGKILLed, so no receiver is ever left behind.
    // SAFETY: prctl with integer arguments only.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    station_ipc::shutdown::install()?;
    if let Err(e) = station_rt::set_cpu_affinity(&[cpu]) {
        eprintln!("warning: receiver not pinned: {e}");
    }
    let nodes = Nodes::open(prefix, root, "rx")?;
    let ctl_path = root.join("ctl.sock");
    // First connection: control; second: acks (the parent accepts them in this order).
    let mut control = Control::new(UnixStream::connect(&ctl_path).context("connect control")?)?;
    let mut ack = UnixStream::connect(&ctl_path).context("connect ack")?;
    let mut merged: HashMap<String, LatencyHistogram> = HashMap::new();
    loop {
        match control.recv::<Request>()? {
            Request::Quit => return Ok(()),
            Request::Run(job) => {
                let hist = merged
                    .entry(job.key())
                    .or_insert_with(|| LatencyHistogram::new(HIGHEST_NS));
                let reply = match run_job(&nodes, root, &job, &mut control, &mut ack, hist) {
                    Ok(r) => Reply::Done(r),
                    Err(e) => Reply::Failed(format!("{e:#}")),
                };
                control.send(&reply)?;
            }
        }
    }
}

fn open(nodes: &Nodes, root: &Path, job: &Job) -> Result<Box<dyn Receiver>> {
    Ok(match job.kind {
        Kind::Typed => Box::new(typed::TypedReceiver::open(&nodes.ipc, job)?),
        Kind::Raw => Box::new(raw::RawReceiver::open(&nodes.raw, job)?),
        Kind::Uds => Box::new(uds::UdsReceiver::open(root, job)?),
    })
}

fn run_job(
    nodes: &Nodes,
    root: &Path,
    job: &Job,
    control: &mut Control,
    ack: &mut UnixStream,
    merged: &mut LatencyHistogram,
) -> Result<RunResult> {
    let mut rx = open(nodes, root, job)?;
    crate::bench::reinstall_shutdown()?;
    control.send(&Reply::Ready)?;
    rx.start()?;
    let mut hist = LatencyHistogram::new(HIGHEST_NS);
    let flat = job.rate == Rate::Flat;
    // Fallback end if the END message is lost: the run's length plus a generous margin.
    let deadline = monotonic_ns() + ((job.seconds + 3.0) * 1e9) as u64;
    let mut received = 0u64;
    loop {
        match rx.recv()? {
            Some(a) if a.header.flags & END != 0 => break,
            Some(a) => {
                received += 1;
                if a.header.seq >= WARMUP {
                    hist.record(a.recv_ns.saturating_sub(a.header.send_ns));
                }
                if flat {
                    ack.write_all(&[1]).context("ack write")?;
                }
            }
            None => {
                if station_ipc::shutdown::requested() || monotonic_ns() > deadline {
                    break;
                }
            }
        }
    }
    merged.add(&hist);
    Ok(RunResult {
        received,
        round: Pcts::of(&hist),
        merged: Pcts::of(merged),
        clamped: hist.clamped(),
    })
}
