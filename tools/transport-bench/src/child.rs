//! The receiver process: pinned to CPU 1, it opens each run's receivers (one per lane), records
//! one-way latency into a LatencyHistogram per point and transport, and reports percentiles back.

use crate::proto::{Control, LaneResult, Pcts, Reply, Request};
use crate::transport::{END, Job, Kind, Rate, Receiver};
use crate::{Nodes, raw, typed, uds};
use anyhow::{Context, Result};
use station_rt::{LatencyHistogram, monotonic_ns};
use std::collections::HashMap;
use std::io::Write;
use std::os::unix::net::UnixStream;
use std::path::Path;

/// Latencies above 10 s are clamped (and counted): nothing here should come near that.
pub const HIGHEST_NS: u64 = 10_000_000_000;

/// A lane that stays empty this long while another may hold the next message (one lost to safe
/// overflow) makes the receiver look at the other lanes too. Far above the 1 ms period, so it
/// never fires in a run that loses nothing.
const RESYNC_NS: u64 = 5_000_000;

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
                let reply = match run_job(&nodes, root, &job, &mut control, &mut ack, &mut merged) {
                    Ok(r) => Reply::Done(r),
                    Err(e) => Reply::Failed(format!("{e:#}")),
                };
                control.send(&reply)?;
            }
        }
    }
}

fn open(nodes: &Nodes, root: &Path, job: &Job, kind: Kind) -> Result<Box<dyn Receiver>> {
    Ok(match kind {
        Kind::Typed => Box::new(typed::TypedReceiver::open(&nodes.ipc, job)?),
        Kind::Raw => Box::new(raw::RawReceiver::open(&nodes.raw, job, kind)?),
        Kind::RawStation => Box::new(raw::RawReceiver::open(nodes.ipc.node(), job, kind)?),
        Kind::Uds => Box::new(uds::UdsReceiver::open(root, job)?),
    })
}

/// One lane's receiver and what it has seen this run.
struct Lane {
    kind: Kind,
    rx: Box<dyn Receiver>,
    hist: LatencyHistogram,
    received: u64,
}

fn run_job(
    nodes: &Nodes,
    root: &Path,
    job: &Job,
    control: &mut Control,
    ack: &mut UnixStream,
    merged: &mut HashMap<String, LatencyHistogram>,
) -> Result<Vec<LaneResult>> {
    let mut lanes = Vec::with_capacity(job.lanes.len());
    for &kind in &job.lanes {
        lanes.push(Lane {
            kind,
            rx: open(nodes, root, job, kind)?,
            hist: LatencyHistogram::new(HIGHEST_NS),
            received: 0,
        });
    }
    crate::bench::reinstall_shutdown()?;
    control.send(&Reply::Ready)?;
    for lane in &mut lanes {
        lane.rx.start()?;
    }
    let flat = job.rate == Rate::Flat;
    // Fallback end if the END message is lost: the run's length plus a generous margin.
    let deadline = monotonic_ns() + ((job.seconds + 3.0) * 1e9) as u64;
    // The next message not yet seen; only its lane is waited on, so no lane's latency includes
    // a look at another.
    let mut next_seq = 0u64;
    let mut last_arrival = monotonic_ns();
    'run: loop {
        let mut got = lanes[job.lane_of(next_seq)].rx.recv()?;
        if got.is_none() && lanes.len() > 1 && monotonic_ns() - last_arrival > RESYNC_NS {
            for lane in lanes.iter_mut() {
                got = lane.rx.poll()?;
                if got.is_some() {
                    break;
                }
            }
        }
        match got {
            Some(a) if a.header.flags & END != 0 => break 'run,
            Some(a) => {
                let lane = &mut lanes[job.lane_of(a.header.seq)];
                lane.received += 1;
                if job.recorded(a.header.seq) {
                    lane.hist.record(a.recv_ns.saturating_sub(a.header.send_ns));
                }
                if flat {
                    ack.write_all(&[1]).context("ack write")?;
                }
                // A message older than the one due (left queued by a stall, or skipped when a
                // resync jumped ahead) keeps the receiver on this lane until it reaches the one
                // due: moving on would leave one message standing in that lane's queue, and every
                // later message of the lane would wait a whole turn behind it.
                next_seq = next_seq.max(a.header.seq + 1);
                last_arrival = a.recv_ns;
            }
            None => {
                if station_ipc::shutdown::requested() || monotonic_ns() > deadline {
                    break 'run;
                }
            }
        }
    }
    Ok(lanes
        .iter()
        .map(|lane| {
            let all = merged
                .entry(job.key(lane.kind))
                .or_insert_with(|| LatencyHistogram::new(HIGHEST_NS));
            all.add(&lane.hist);
            LaneResult {
                kind: lane.kind,
                received: lane.received,
                round: Pcts::of(&lane.hist),
                merged: Pcts::of(all),
                clamped: lane.hist.clamped(),
            }
        })
        .collect())
}
