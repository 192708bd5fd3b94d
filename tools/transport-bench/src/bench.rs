//! The parent: owns the run's files and the receiver child, sends every message, and collects
//! the results.

use crate::child::HIGHEST_NS;
use crate::proto::{Control, Pcts, Reply, Request};
use crate::transport::{END, Job, Kind, Mode, Rate, Sender};
use crate::{Args, Nodes, bench_config, raw, report, typed, uds};
use anyhow::{Context, Result, bail};
use iceoryx2::prelude::Config;
use station_ipc::{resources, shutdown};
use station_rt::{LatencyHistogram, PeriodicTimer, monotonic_ns};
use std::collections::BTreeMap;
use std::io::{ErrorKind, Read};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Child, Command};
use std::time::{Duration, Instant};

pub const PAYLOADS: [usize; 4] = [64, 150 * 1024, 640 * 480 * 3, 4 * 1024 * 1024];
const SENDER_CPU: usize = 0;
const RECEIVER_CPU: usize = 1;
/// A flat-out sender that waits this long for an ack goes on (and counts it).
const ACK_TIMEOUT: Duration = Duration::from_millis(200);

/// Everything known about one transport at one point, over all rounds.
pub struct PointResult {
    pub kind: Kind,
    pub mode: Mode,
    pub rate: Rate,
    pub payload: usize,
    pub sent: u64,
    pub received: u64,
    pub ack_timeouts: u64,
    pub clamped: u64,
    pub round_p50_ns: Vec<u64>,
    pub merged: Pcts,
    /// How long the sender's send call took, from the stamp to its return (parent side).
    pub send_call: LatencyHistogram,
}

pub struct Settings {
    pub seconds: f64,
    pub rounds: usize,
    /// What the run did to the CPUs' wake-up latency, for the report.
    pub cpu_wakeup_latency: String,
}

/// The run's iceoryx2 prefix and root; dropping it removes whatever is left of them.
struct Station {
    prefix: String,
    root: PathBuf,
    config: Config,
}

impl Station {
    fn new() -> Result<Self> {
        let pid = std::process::id();
        let prefix = format!("iox2bench{pid}_");
        let root = PathBuf::from(format!("/tmp/iox2bench{pid}"));
        std::fs::create_dir_all(&root).with_context(|| format!("create {}", root.display()))?;
        let config = bench_config(&prefix, &root)?;
        Ok(Self {
            prefix,
            root,
            config,
        })
    }

    /// Removes dead nodes, shared-memory files and the root; returns the shm files that were
    /// still there (none when iceoryx2 cleaned up after itself).
    fn cleanup(&self) -> Vec<String> {
        let _ = resources::remove_dead_nodes(&self.config, None);
        let shm = resources::shm_files(&self.prefix);
        for (path, _) in &shm {
            let _ = std::fs::remove_file(path);
        }
        for path in resources::root_files(&self.root, &self.prefix) {
            let _ = std::fs::remove_file(path);
        }
        resources::remove_empty_dirs(&self.root);
        // What is left is ours alone (sockets): the root is unique to this process.
        let _ = std::fs::remove_dir_all(&self.root);
        shm.iter().map(|(p, _)| p.display().to_string()).collect()
    }
}

impl Drop for Station {
    fn drop(&mut self) {
        self.cleanup();
    }
}

/// The receiver child; killed and reaped on drop, whatever path we leave by.
struct ChildGuard(Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if matches!(self.0.try_wait(), Ok(None)) {
            let _ = self.0.kill();
        }
        let _ = self.0.wait();
    }
}

pub fn run(args: &Args) -> Result<()> {
    shutdown::install()?;
    // The request holds for every CPU while the file is open: the receiver child gets it too.
    let (_latency_hold, cpu_wakeup_latency) = if args.no_latency_hold {
        (None, "not held (--no-latency-hold)".to_string())
    } else {
        match station_rt::hold_cpu_wakeup_latency(0) {
            Ok(guard) => (
                Some(guard),
                "held at 0 us (/dev/cpu_dma_latency)".to_string(),
            ),
            Err(e) => {
                eprintln!("warning: CPU wake-up latency not held: {e}");
                (None, format!("not held: {e}"))
            }
        }
    };
    let settings = Settings {
        seconds: args.seconds.unwrap_or(if args.quick { 0.15 } else { 0.4 }),
        rounds: args
            .rounds
            .unwrap_or(if args.quick { 3 } else { 10 })
            .max(1),
        cpu_wakeup_latency,
    };
    let station = Station::new()?;
    let started = Instant::now();
    // Everything that holds iceoryx2 ports or the child lives inside `measure` and is gone when
    // it returns, so the cleanup below sees only leftovers.
    let results = measure(&station, &settings);
    let leftover = station.cleanup();
    let results = results?;
    eprintln!(
        "ran {:.0} s; shared-memory files removed at the end: {leftover:?}",
        started.elapsed().as_secs_f64()
    );
    report::write(&args.out, &settings, &results)
}

fn measure(station: &Station, settings: &Settings) -> Result<Vec<PointResult>> {
    let ctl_path = station.root.join("ctl.sock");
    let listener =
        UnixListener::bind(&ctl_path).with_context(|| format!("bind {}", ctl_path.display()))?;
    let exe = std::env::current_exe().context("own executable")?;
    let child = Command::new(exe)
        .arg("__receiver")
        .args(["--prefix", &station.prefix, "--root"])
        .arg(&station.root)
        .args(["--cpu", &RECEIVER_CPU.to_string()])
        .spawn()
        .context("spawn the receiver")?;
    let mut child = ChildGuard(child);
    let mut control = Control::new(accept(&listener, &mut child)?)?;
    let mut ack = accept(&listener, &mut child)?;
    ack.set_read_timeout(Some(ACK_TIMEOUT))?;
    control
        .stream()
        .set_read_timeout(Some(Duration::from_secs_f64(settings.seconds + 20.0)))?;
    if let Err(e) = station_rt::set_cpu_affinity(&[SENDER_CPU]) {
        eprintln!("warning: sender not pinned: {e}");
    }
    let nodes = Nodes::open(&station.prefix, &station.root, "tx")?;

    let mut results: BTreeMap<(usize, Mode, Rate, Kind), PointResult> = BTreeMap::new();
    let mut counter = 0u64;
    // Rounds outermost: a burst of machine noise lands in one round of each point. Within a run
    // the three iceoryx2 lanes take turns message by message (which goes first rotates every
    // round), so their ratios are taken under the same conditions; the socket, compared by a
    // factor of 100, runs on its own right after.
    for round in 0..settings.rounds {
        let mut iceoryx2 = vec![Kind::Typed, Kind::RawStation, Kind::Raw];
        iceoryx2.rotate_left(round % 3);
        for payload in PAYLOADS {
            for mode in [Mode::Busy, Mode::Blocking] {
                for rate in [Rate::Khz1, Rate::Flat] {
                    for lanes in [iceoryx2.clone(), vec![Kind::Uds]] {
                        if shutdown::requested() {
                            bail!("interrupted");
                        }
                        counter += 1;
                        let job = Job {
                            seconds: settings.seconds * lanes.len() as f64,
                            name: format!(
                                "bench/{}/{}/{payload}/{counter}",
                                mode.name(),
                                rate.name()
                            ),
                            lanes,
                            mode,
                            rate,
                            payload,
                        };
                        run_one(&nodes, station, &job, &mut control, &mut ack, &mut results)
                            .with_context(|| format!("round {round}, {}", job.key(job.lanes[0])))?;
                        for &kind in &job.lanes {
                            let p50 = results[&(payload, mode, rate, kind)]
                                .round_p50_ns
                                .last()
                                .copied()
                                .unwrap_or(0);
                            eprintln!(
                                "round {} {:>5} {:>8} {:>8} {:>8} B  p50 {:>9.2} us",
                                round + 1,
                                kind.name(),
                                mode.name(),
                                rate.name(),
                                payload,
                                p50 as f64 / 1e3
                            );
                        }
                    }
                }
            }
        }
    }
    control.send(&Request::Quit)?;
    let until = Instant::now() + Duration::from_secs(5);
    while matches!(child.0.try_wait(), Ok(None)) && Instant::now() < until {
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(results.into_values().collect())
}

/// Accepts the child's next connection, giving up when it dies or takes too long.
fn accept(listener: &UnixListener, child: &mut ChildGuard) -> Result<UnixStream> {
    listener.set_nonblocking(true)?;
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        match listener.accept() {
            Ok((stream, _)) => {
                stream.set_nonblocking(false)?;
                return Ok(stream);
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                if let Some(status) = child.0.try_wait()? {
                    bail!("receiver exited before connecting: {status}");
                }
                if Instant::now() > until {
                    bail!("receiver did not connect within 30 s");
                }
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => return Err(e).context("accept the receiver"),
        }
    }
}

fn open_sender(nodes: &Nodes, station: &Station, job: &Job, kind: Kind) -> Result<Box<dyn Sender>> {
    Ok(match kind {
        Kind::Typed => Box::new(typed::TypedSender::open(&nodes.ipc, job)?),
        Kind::Raw => Box::new(raw::RawSender::open(&nodes.raw, job, kind)?),
        Kind::RawStation => Box::new(raw::RawSender::open(nodes.ipc.node(), job, kind)?),
        Kind::Uds => Box::new(uds::UdsSender::open(&station.root, job)?),
    })
}

/// One lane's sender and what the parent counted of it this run.
struct SendLane {
    tx: Box<dyn Sender>,
    sent: u64,
    ack_timeouts: u64,
    send_call: LatencyHistogram,
}

fn run_one(
    nodes: &Nodes,
    station: &Station,
    job: &Job,
    control: &mut Control,
    ack: &mut UnixStream,
    results: &mut BTreeMap<(usize, Mode, Rate, Kind), PointResult>,
) -> Result<()> {
    control.send(&Request::Run(job.clone()))?;
    match control.recv::<Reply>()? {
        Reply::Ready => {}
        Reply::Failed(e) => bail!("receiver failed: {e}"),
        Reply::Done(_) => bail!("receiver answered Done before Ready"),
    }
    // Kept until the receiver reports, so the END message is never dropped with its publisher.
    let mut lanes = Vec::with_capacity(job.lanes.len());
    for &kind in &job.lanes {
        lanes.push(SendLane {
            tx: open_sender(nodes, station, job, kind)?,
            sent: 0,
            ack_timeouts: 0,
            send_call: LatencyHistogram::new(HIGHEST_NS),
        });
    }
    reinstall_shutdown()?;
    drive(&mut lanes, job, ack)?;
    let received = match control.recv::<Reply>()? {
        Reply::Done(r) => r,
        Reply::Failed(e) => bail!("receiver failed: {e}"),
        Reply::Ready => bail!("receiver answered Ready twice"),
    };
    anyhow::ensure!(
        received.len() == lanes.len(),
        "receiver reported {} lanes for a run of {}",
        received.len(),
        lanes.len()
    );
    for (lane, result) in lanes.iter().zip(&received) {
        let into = results
            .entry((job.payload, job.mode, job.rate, result.kind))
            .or_insert_with(|| PointResult {
                kind: result.kind,
                mode: job.mode,
                rate: job.rate,
                payload: job.payload,
                sent: 0,
                received: 0,
                ack_timeouts: 0,
                clamped: 0,
                round_p50_ns: Vec::new(),
                merged: Pcts::default(),
                send_call: LatencyHistogram::new(HIGHEST_NS),
            });
        into.sent += lane.sent;
        into.received += result.received;
        into.ack_timeouts += lane.ack_timeouts;
        into.clamped += result.clamped;
        into.round_p50_ns.push(result.round.p50);
        into.merged = result.merged;
        into.send_call.add(&lane.send_call);
    }
    drop(lanes);
    drain(ack)?;
    Ok(())
}

/// Sends for `job.seconds`, paced or flat out, message `seq` over lane `seq % lanes`, then the END
/// message on every lane, starting with the one the receiver waits on.
fn drive(lanes: &mut [SendLane], job: &Job, ack: &mut UnixStream) -> Result<()> {
    // Each lane carries 1 kHz, as one transport alone would: with three lanes taking turns a
    // message goes every 333 us, and every lane's own messages are 1 ms apart.
    let mut timer = PeriodicTimer::new(Duration::from_millis(1) / job.lanes.len() as u32);
    let end = monotonic_ns() + (job.seconds * 1e9) as u64;
    let mut seq = 0u64;
    let mut byte = [0u8; 1];
    while monotonic_ns() < end && !shutdown::requested() {
        if job.rate == Rate::Khz1 && timer.wait().interrupted {
            continue;
        }
        let lane = &mut lanes[job.lane_of(seq)];
        let stamp = lane.tx.send(seq, 0)?;
        let returned = monotonic_ns();
        if job.recorded(seq) {
            lane.send_call.record(returned - stamp);
        }
        lane.sent += 1;
        seq += 1;
        if job.rate == Rate::Flat {
            // Flat out: the next message goes as soon as the receiver has this one.
            match ack.read(&mut byte) {
                Ok(1) => {}
                Ok(_) => bail!("ack channel closed"),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    lane.ack_timeouts += 1
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e).context("ack read"),
            }
        }
    }
    for i in 0..lanes.len() as u64 {
        lanes[job.lane_of(seq + i)].tx.send(seq + i, END)?;
    }
    Ok(())
}

/// iceoryx2 (bb-posix `SignalHandler`, created lazily the first time a shared-memory segment
/// is zeroed) replaces the process's SIGINT/SIGTERM handlers, so station_ipc's shutdown flag
/// would never be set. Installing ours again after a service was opened restores Ctrl-C.
pub fn reinstall_shutdown() -> Result<()> {
    Ok(shutdown::install()?)
}

/// Throws away acks that came after their sender stopped waiting.
fn drain(ack: &mut UnixStream) -> Result<()> {
    ack.set_nonblocking(true)?;
    let mut buf = [0u8; 256];
    while let Ok(n) = ack.read(&mut buf) {
        if n == 0 {
            break;
        }
    }
    ack.set_nonblocking(false)?;
    Ok(())
}
