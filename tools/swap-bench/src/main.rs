//! `swap-bench`: the simulated station with the policy live (sim paced at 1 kHz, arm, hand, three
//! synthetic 224x224 cameras at 15 Hz, the tiny untrained policy, the executor), under the real
//! orchestrator. A no-swap baseline, then hot swaps back and forth between two checkpoints, with
//! watcher threads measuring the gaps between arm setpoints, the sim's missed ticks, each swap's
//! duration, and camera exposure to the first action of each played chunk reaching the arm.
//!
//! Needs the release binaries beside it: `cargo build --release --workspace --bins`.

mod stats;

use anyhow::{Context, bail};
use clap::Parser;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use serde_json::json;
use station_msgs::{ExecutorStatus, OBS_HORIZON, monotonic_ns};
use station_tests::{TestStation, all_ready, repo_root, wait_status};
use stats::{Summary, summarize};
use std::collections::HashMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// The arm's control period (the sim runs at 1 kHz).
const PERIOD_NS: f64 = 1e6;
/// A gap longer than this many periods counts as a late setpoint.
const LATE_PERIODS: f64 = 1.1;

#[derive(Parser, Debug)]
#[command(about = "Hot-swap gap and observation-to-actuation latency of the simulated station")]
struct Args {
    /// Hot swaps, alternating between two fresh checkpoints (0: none).
    #[arg(long, default_value_t = 20)]
    swaps: u32,
    /// Shadow pairs each swap compares before switching (`orchestrator swap --shadow`).
    #[arg(long, default_value_t = 0)]
    shadow: u32,
    /// Length of the no-swap baseline, run first (0: none).
    #[arg(long, default_value_t = 30.0)]
    duration_s: f64,
    /// Actions the executor must play from a new instance before the next swap.
    #[arg(long, default_value_t = 10)]
    settle_actions: u64,
    /// Run the sim in lock-step with the arm controller instead of paced at 1 kHz.
    #[arg(long)]
    lockstep: bool,
    /// Where the JSON and Markdown reports go (default tools/swap-bench/out).
    #[arg(long)]
    out: Option<PathBuf>,
}

fn station_text(lockstep: bool) -> String {
    let checkpoint = repo_root().join("configs/policies/tiny-untrained");
    let sim_table = if lockstep {
        "seed = 3\nlockstep = true\nlockstep_timeout_ms = 100\n"
    } else {
        "seed = 3\n"
    };
    // Priorities and CPUs as configs/station.toml: the 1 kHz loops and the executor on CPU 0,
    // cameras and policy on CPU 1. In lock-step the sim is unpaced (it steps as soon as the arm
    // answers), so sim and arm at SCHED_FIFO would keep CPU 0 busy and starve the executor:
    // normal scheduling and no pinning there, as in tests/policy_station.rs.
    let rt = |prio: u32| if lockstep { 0 } else { prio };
    let cpu0 = if lockstep { "[0, 1]" } else { "[0]" };
    let (sim_prio, executor_prio) = (rt(80), rt(70));
    let mut text = format!(
        "\n[[service]]\nname = \"sim\"\nbinary = \"sim\"\n\
         critical = true\ncpu_affinity = {cpu0}\nrt_priority = {sim_prio}\nrestart = {{ policy = \"never\", max_restarts = 0 }}\n\
         [service.sim]\n{sim_table}"
    );
    for (name, prio) in [("arm", rt(80)), ("hand", rt(79))] {
        text += &format!(
            "\n[[service]]\nname = \"{name}\"\nbinary = \"{name}\"\n\
             depends_on = [\"sim\"]\ncpu_affinity = {cpu0}\nrt_priority = {prio}\n\
             restart = {{ policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 100 }}\n\
             [service.{name}]\nbackend = \"sim\"\n"
        );
    }
    for camera in ["wrist_top", "wrist_bottom", "overhead"] {
        text += &format!(
            "\n[[service]]\nname = \"camera_{camera}\"\nbinary = \"camera\"\ncpu_affinity = [1]\n\
             restart = {{ policy = \"always\", backoff_initial_ms = 50, backoff_max_ms = 2000, max_restarts = 100 }}\n\
             [service.camera]\nname = \"{camera}\"\nsource = \"synthetic\"\nwidth = 224\nheight = 224\n\
             rate_hz = 15\npixel_format = \"rgb8\"\nmax_readers = 4\n"
        );
    }
    text += &format!(
        "\n[[service]]\nname = \"policy\"\nbinary = \"policy\"\nenv = {{ RAYON_NUM_THREADS = \"1\" }}\n\
         depends_on = [\"camera_wrist_top\", \"camera_wrist_bottom\", \"camera_overhead\", \"arm\", \"hand\"]\n\
         cpu_affinity = [1]\n\
         restart = {{ policy = \"always\", backoff_initial_ms = 200, backoff_max_ms = 5000, max_restarts = 20 }}\n\
         [service.policy]\ncheckpoint = \"{}\"\n\
         \n[[service]]\nname = \"executor\"\nbinary = \"executor\"\n\
         depends_on = [\"arm\", \"hand\"]\ncpu_affinity = {cpu0}\nrt_priority = {executor_prio}\n\
         restart = {{ policy = \"always\", backoff_initial_ms = 20, backoff_max_ms = 500, max_restarts = 100 }}\n\
         [service.executor]\nstart_mode = \"policy\"\n",
        checkpoint.display()
    );
    text
}

/// `orchestrator up` with its output in a log file; SIGTERM on drop.
struct Up {
    child: Child,
    log: PathBuf,
}

impl Up {
    fn start(bin_dir: &Path, station: &TestStation) -> anyhow::Result<Self> {
        let log = station.dir.join("orchestrator.log");
        let file = std::fs::File::create(&log)?;
        let child = Command::new(bin_dir.join("orchestrator"))
            .arg("up")
            .arg(&station.file)
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()
            .context("orchestrator up")?;
        Ok(Self { child, log })
    }

    fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Up {
    fn drop(&mut self) {
        let _ = kill(Pid::from_raw(self.child.id() as i32), Signal::SIGTERM);
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One gap between consecutive arm torque commands.
#[derive(Clone, Copy)]
struct Gap {
    /// Stamp of the later command.
    at_ns: u64,
    gap_ns: u64,
    /// Difference of the hardware states the two commands answer.
    states: u64,
}

/// A chunk as a subscriber of policy/chunk saw it.
#[derive(Clone, Copy)]
struct ChunkSeen {
    newest_exposure_ns: u64,
    stamp_ns: u64,
    total_ns: u64,
    received_ns: u64,
}

#[derive(Default)]
struct Recorded {
    gaps: Vec<Gap>,
    commands: u64,
    chunks: HashMap<(u64, u64), ChunkSeen>,
    /// arm/target stamp -> when this process received it.
    targets: HashMap<u64, u64>,
    /// (instance, chunk seq) -> stamp of the first executor tick that played it.
    first_played: HashMap<(u64, u64), u64>,
    status: ExecutorStatus,
}

/// Watcher threads: one reads every arm torque command, one the chunks, targets and statuses.
struct Watch {
    rec: Arc<Mutex<Recorded>>,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<anyhow::Result<()>>>,
}

impl Watch {
    fn start(station: &TestStation) -> Self {
        let rec = Arc::new(Mutex::new(Recorded::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let setpoints = {
            let (rec, stop, settings) = (rec.clone(), stop.clone(), station.ipc_settings());
            std::thread::spawn(move || -> anyhow::Result<()> {
                let ipc = station_ipc::Ipc::new("swap_bench_setpoints", &settings)?;
                let sub = ipc.subscriber(&station_msgs::sim_arm_command())?;
                let mut last: Option<(u64, u64, u64)> = None;
                while !stop.load(Ordering::Relaxed) {
                    while let Some(c) = sub.receive()? {
                        let c = c.payload();
                        let mut r = rec.lock().expect("watcher lock");
                        r.commands += 1;
                        // A gap in the commands' own seq means this reader fell behind: skipped.
                        if let Some((seq, state_seq, stamp)) = last
                            && c.seq == seq + 1
                        {
                            r.gaps.push(Gap {
                                at_ns: c.stamp_ns,
                                gap_ns: c.stamp_ns.saturating_sub(stamp),
                                states: c.state_seq.saturating_sub(state_seq),
                            });
                        }
                        last = Some((c.seq, c.state_seq, c.stamp_ns));
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                Ok(())
            })
        };
        let play = {
            let (rec, stop, settings) = (rec.clone(), stop.clone(), station.ipc_settings());
            std::thread::spawn(move || -> anyhow::Result<()> {
                let ipc = station_ipc::Ipc::new("swap_bench_play", &settings)?;
                let chunks = ipc.subscriber(&station_msgs::policy_chunk())?;
                let targets = ipc.subscriber(&station_msgs::arm_target())?;
                let status = ipc.subscriber(&station_msgs::executor_status())?;
                while !stop.load(Ordering::Relaxed) {
                    while let Some(t) = targets.receive()? {
                        let now = monotonic_ns();
                        rec.lock()
                            .expect("watcher lock")
                            .targets
                            .insert(t.stamp_ns, now);
                    }
                    while let Some(c) = chunks.receive()? {
                        let now = monotonic_ns();
                        let seen = ChunkSeen {
                            newest_exposure_ns: c.observation_stamps_ns[OBS_HORIZON - 1],
                            stamp_ns: c.stamp_ns,
                            total_ns: c.total_ns,
                            received_ns: now,
                        };
                        rec.lock()
                            .expect("watcher lock")
                            .chunks
                            .insert((c.policy_instance, c.seq), seen);
                    }
                    while let Some(s) = status.receive()? {
                        let s = *s.payload();
                        let mut r = rec.lock().expect("watcher lock");
                        if s.playing_policy_instance != 0 {
                            r.first_played
                                .entry((s.playing_policy_instance, s.playing_chunk_seq))
                                .or_insert(s.stamp_ns);
                        }
                        r.status = s;
                    }
                    std::thread::sleep(Duration::from_micros(200));
                }
                Ok(())
            })
        };
        Self {
            rec,
            stop,
            threads: vec![setpoints, play],
        }
    }

    fn status(&self) -> ExecutorStatus {
        self.rec.lock().expect("watcher lock").status
    }

    fn wait(
        &self,
        timeout: Duration,
        what: &str,
        pred: impl Fn(&ExecutorStatus) -> bool,
    ) -> anyhow::Result<()> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if pred(&self.status()) {
                return Ok(());
            }
            if self.threads.iter().any(|t| t.is_finished()) {
                bail!("a watcher thread ended early");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        bail!("executor never {what}: last status {:?}", self.status())
    }

    fn finish(mut self) -> anyhow::Result<Recorded> {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            t.join()
                .map_err(|_| anyhow::anyhow!("watcher panicked"))??;
        }
        Ok(std::mem::take(&mut *self.rec.lock().expect("watcher lock")))
    }
}

fn sim_misses(ipc: &station_ipc::Ipc) -> anyhow::Result<u64> {
    station_tests::sim_deadline_misses(ipc).context("no heartbeat from the sim")
}

fn checkpoint(bin_dir: &Path, station: &TestStation, seed: u64) -> anyhow::Result<PathBuf> {
    let dir = station.dir.join(format!("checkpoint-{seed}"));
    station_tests::init_tiny_checkpoint(&bin_dir.join("policy-checkpoint"), &dir, seed)
        .map_err(anyhow::Error::msg)?;
    Ok(dir)
}

/// One hot swap as the client saw it.
struct SwapRun {
    ok: bool,
    start_ns: u64,
    end_ns: u64,
    /// Elapsed ms at each line the client printed.
    lines: Vec<(f64, String)>,
}

impl SwapRun {
    fn duration_ms(&self) -> f64 {
        (self.end_ns - self.start_ns) as f64 / 1e6
    }

    /// Elapsed ms at the first line containing `text`.
    fn at(&self, text: &str) -> Option<f64> {
        self.lines
            .iter()
            .find(|(_, l)| l.contains(text))
            .map(|(t, _)| *t)
    }
}

fn swap(
    bin_dir: &Path,
    station: &TestStation,
    checkpoint: &Path,
    shadow: u32,
) -> anyhow::Result<SwapRun> {
    let start = Instant::now();
    let start_ns = monotonic_ns();
    let mut child = Command::new(bin_dir.join("orchestrator"))
        .args(["swap", "policy"])
        .arg(checkpoint)
        .args(["--shadow", &shadow.to_string(), "--station"])
        .arg(&station.file)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .context("orchestrator swap")?;
    let mut lines = Vec::new();
    let stdout = child.stdout.take().context("swap client stdout")?;
    for line in BufReader::new(stdout).lines() {
        lines.push((start.elapsed().as_secs_f64() * 1e3, line?));
    }
    let ok = child.wait()?.success();
    Ok(SwapRun {
        ok,
        start_ns,
        end_ns: monotonic_ns(),
        lines,
    })
}

/// The figures of one window of the run.
struct Window {
    name: &'static str,
    seconds: f64,
    gaps_ms: Summary,
    gaps_states: Summary,
    late: usize,
    commands: usize,
    missed_ticks: Option<u64>,
    latency: Option<Latency>,
}

/// Exposure -> first target of each played chunk, and its parts, in ms.
struct Latency {
    e2e_minus_inference: Summary,
    e2e: Summary,
    frame_age: Summary,
    inference: Summary,
    transport: Summary,
    to_first_target: Summary,
    unmatched: usize,
}

fn gap_window(name: &'static str, gaps: &[&Gap], seconds: f64, missed: Option<u64>) -> Window {
    let ms: Vec<f64> = gaps.iter().map(|g| g.gap_ns as f64 / 1e6).collect();
    let states: Vec<f64> = gaps.iter().map(|g| g.states as f64).collect();
    Window {
        name,
        seconds,
        late: gaps
            .iter()
            .filter(|g| g.gap_ns as f64 > LATE_PERIODS * PERIOD_NS)
            .count(),
        commands: gaps.len(),
        gaps_ms: summarize(&ms),
        gaps_states: summarize(&states),
        missed_ticks: missed,
        latency: None,
    }
}

fn latency(rec: &Recorded, from_ns: u64, to_ns: u64) -> Latency {
    let mut e2em = Vec::new();
    let mut e2e = Vec::new();
    let mut age = Vec::new();
    let mut inf = Vec::new();
    let mut tr = Vec::new();
    let mut first = Vec::new();
    let mut unmatched = 0;
    let ms = |ns: i128| ns as f64 / 1e6;
    for (key, &tick_ns) in &rec.first_played {
        if tick_ns < from_ns || tick_ns >= to_ns {
            continue;
        }
        let (Some(c), Some(&target_rx)) = (rec.chunks.get(key), rec.targets.get(&tick_ns)) else {
            unmatched += 1;
            continue;
        };
        let exposure = c.newest_exposure_ns as i128;
        let start = c.stamp_ns as i128 - c.total_ns as i128;
        e2e.push(ms(target_rx as i128 - exposure));
        e2em.push(ms(target_rx as i128 - exposure - c.total_ns as i128));
        age.push(ms(start - exposure));
        inf.push(ms(c.total_ns as i128));
        tr.push(ms(c.received_ns as i128 - c.stamp_ns as i128));
        first.push(ms(target_rx as i128 - c.received_ns as i128));
    }
    Latency {
        e2e_minus_inference: summarize(&e2em),
        e2e: summarize(&e2e),
        frame_age: summarize(&age),
        inference: summarize(&inf),
        transport: summarize(&tr),
        to_first_target: summarize(&first),
        unmatched,
    }
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let bin_dir = std::env::current_exe()?
        .parent()
        .context("own directory")?
        .to_path_buf();
    for b in [
        "orchestrator",
        "sim",
        "arm",
        "hand",
        "camera",
        "policy",
        "executor",
        "policy-checkpoint",
    ] {
        if !bin_dir.join(b).exists() {
            bail!(
                "{} is missing: cargo build --release --workspace --bins",
                bin_dir.join(b).display()
            );
        }
    }
    let out_dir = args
        .out
        .clone()
        .unwrap_or_else(|| repo_root().join("tools/swap-bench/out"));
    std::fs::create_dir_all(&out_dir)?;

    let station = TestStation::with_station_fields(&[], "scene = \"bread\"\n");
    let mut text = std::fs::read_to_string(&station.file)?;
    text += &station_text(args.lockstep);
    std::fs::write(&station.file, &text)?;
    let result = run(&args, &bin_dir, &station, &out_dir);
    // The station's directory goes with it: keep the log.
    let _ = std::fs::copy(
        station.dir.join("orchestrator.log"),
        out_dir.join("orchestrator.log"),
    );
    result
}

fn run(args: &Args, bin_dir: &Path, station: &TestStation, out_dir: &Path) -> anyhow::Result<()> {
    let up = Up::start(bin_dir, station)?;
    let ipc = station.node("swap_bench");
    if wait_status(&ipc, Duration::from_secs(120), all_ready).is_none() {
        bail!("station not ready within 120 s:\n{}", up.log());
    }
    let watch = Watch::start(station);
    watch.wait(Duration::from_secs(60), "played instance 1", |s| {
        s.playing_policy_instance == 1 && s.actions_played > 20
    })?;
    let checkpoints = [
        checkpoint(bin_dir, station, 11)?,
        checkpoint(bin_dir, station, 12)?,
    ];

    eprintln!("swap-bench: baseline {} s", args.duration_s);
    let base_misses0 = sim_misses(&ipc)?;
    let base_t0 = monotonic_ns();
    std::thread::sleep(Duration::from_secs_f64(args.duration_s));
    let base_t1 = monotonic_ns();
    let base_misses = sim_misses(&ipc)? - base_misses0;

    let swap_misses0 = sim_misses(&ipc)?;
    let swap_t0 = monotonic_ns();
    let mut swaps = Vec::new();
    for i in 0..args.swaps {
        let live = watch.status().live_policy_instance;
        let run = swap(bin_dir, station, &checkpoints[i as usize % 2], args.shadow)?;
        eprintln!(
            "swap-bench: swap {} {} in {:.0} ms",
            i + 1,
            if run.ok { "ok" } else { "FAILED" },
            run.duration_ms()
        );
        if run.ok {
            watch.wait(Duration::from_secs(20), "played the new instance", |s| {
                s.live_policy_instance != live
                    && s.playing_policy_instance == s.live_policy_instance
            })?;
            let played = watch.status().actions_played;
            watch.wait(Duration::from_secs(20), "kept playing", |s| {
                s.actions_played >= played + args.settle_actions
                    && s.playing_policy_instance == s.live_policy_instance
            })?;
        }
        swaps.push(run);
    }
    let swap_t1 = monotonic_ns();
    let swap_misses = sim_misses(&ipc)? - swap_misses0;
    let rec = watch.finish()?;
    // Our node goes first, so `up` finds nothing of this station left when it cleans up.
    drop(ipc);
    drop(up);

    let in_window = |g: &Gap, a: u64, b: u64| g.at_ns >= a && g.at_ns < b;
    let in_swap = |g: &Gap| swaps.iter().any(|s| in_window(g, s.start_ns, s.end_ns));
    let secs = |a: u64, b: u64| (b - a) as f64 / 1e9;
    let mut windows = Vec::new();
    if args.duration_s > 0.0 {
        let g: Vec<&Gap> = rec
            .gaps
            .iter()
            .filter(|g| in_window(g, base_t0, base_t1))
            .collect();
        let mut w = gap_window("baseline", &g, secs(base_t0, base_t1), Some(base_misses));
        w.latency = Some(latency(&rec, base_t0, base_t1));
        windows.push(w);
    }
    if args.swaps > 0 {
        let all: Vec<&Gap> = rec
            .gaps
            .iter()
            .filter(|g| in_window(g, swap_t0, swap_t1))
            .collect();
        let mut w = gap_window("swap run", &all, secs(swap_t0, swap_t1), Some(swap_misses));
        w.latency = Some(latency(&rec, swap_t0, swap_t1));
        windows.push(w);
        let during: Vec<&Gap> = all.iter().copied().filter(|g| in_swap(g)).collect();
        let between: Vec<&Gap> = all.iter().copied().filter(|g| !in_swap(g)).collect();
        let during_s: f64 = swaps.iter().map(|s| secs(s.start_ns, s.end_ns)).sum();
        windows.push(gap_window("  during swaps", &during, during_s, None));
        windows.push(gap_window(
            "  between swaps",
            &between,
            secs(swap_t0, swap_t1) - during_s,
            None,
        ));
    }

    let report = Report {
        args,
        windows: &windows,
        swaps: &swaps,
        commands: rec.commands,
    };
    let table = format!("{}\n\n{}", bench_machine::Machine::now(), report.markdown());
    println!("{table}");
    std::fs::write(out_dir.join("swap-bench.md"), &table)?;
    std::fs::write(
        out_dir.join("swap-bench.json"),
        serde_json::to_string_pretty(&report.json())?,
    )?;
    eprintln!("swap-bench: wrote {}", out_dir.display());
    if swaps.iter().any(|s| !s.ok) {
        bail!(
            "{} of {} swaps failed",
            swaps.iter().filter(|s| !s.ok).count(),
            swaps.len()
        );
    }
    Ok(())
}

struct Report<'a> {
    args: &'a Args,
    windows: &'a [Window],
    swaps: &'a [SwapRun],
    commands: u64,
}

fn f(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2}")
    } else {
        "-".into()
    }
}

impl Report<'_> {
    fn swap_summaries(&self) -> Vec<(&'static str, Summary)> {
        let ok: Vec<&SwapRun> = self.swaps.iter().filter(|s| s.ok).collect();
        let pick = |g: &dyn Fn(&SwapRun) -> Option<f64>| -> Summary {
            summarize(&ok.iter().filter_map(|s| g(s)).collect::<Vec<_>>())
        };
        vec![
            ("total (client wall time)", pick(&|s| Some(s.duration_ms()))),
            (
                "start -> new instance ready (loaded, warmed up)",
                pick(&|s| s.at(" ready after ")),
            ),
            (
                "start -> executor plays the new instance",
                pick(&|s| s.at("executor plays instance")),
            ),
            (
                "executor plays it -> old one stopped (end)",
                pick(&|s| s.at("executor plays instance").map(|t| s.duration_ms() - t)),
            ),
        ]
    }

    fn markdown(&self) -> String {
        let a = self.args;
        let mut s = format!(
            "## swap-bench: sim {} at 1 kHz, 3 synthetic cameras 224x224 @ 15 Hz, tiny untrained policy\n\n\
             baseline {} s, {} swaps (shadow {}), {} arm commands seen\n\n",
            if a.lockstep { "in lock-step" } else { "paced" },
            a.duration_s,
            a.swaps,
            a.shadow,
            self.commands
        );
        s += "### Gaps between consecutive arm setpoints (sim/arm/command stamps; 1 period = 1 ms)\n\n";
        if a.lockstep {
            s += "Lock-step: the sim is unpaced (it steps when the arm answers), so wall-clock gaps are not control periods; the state-seq column (1 = no tick lost) is the measure.\n\n";
        }
        s += "| window | s | gaps | p50 ms | p99 ms | max ms | max periods (stamps) | max periods (state seq) | gaps > 1.1 periods | sim missed ticks |\n";
        s += "|---|---|---|---|---|---|---|---|---|---|\n";
        for w in self.windows {
            s += &format!(
                "| {} | {:.1} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                w.name.trim(),
                w.seconds,
                w.commands,
                f(w.gaps_ms.p50),
                f(w.gaps_ms.p99),
                f(w.gaps_ms.max),
                f(w.gaps_ms.max * 1e6 / PERIOD_NS),
                f(w.gaps_states.max),
                w.late,
                w.missed_ticks.map_or("-".into(), |m| m.to_string())
            );
        }
        s += "\n### Camera exposure -> first action of the chunk at the arm controller (ms)\n\n";
        s += "'to first target' = chunk received -> first arm/target of that chunk; it includes waiting for the chunk's first scheduled action on the 15 Hz grid.\n\n";
        s += "| window | chunks | part | p50 | p99 | max |\n|---|---|---|---|---|---|\n";
        for w in self.windows {
            let Some(l) = &w.latency else { continue };
            for (part, v) in [
                (
                    "exposure -> first target, minus inference",
                    l.e2e_minus_inference,
                ),
                ("exposure -> first target (all)", l.e2e),
                ("frame age at inference start", l.frame_age),
                ("inference (total_ns)", l.inference),
                ("chunk publish -> receive", l.transport),
                (
                    "receive -> first target (incl. grid wait)",
                    l.to_first_target,
                ),
            ] {
                s += &format!(
                    "| {} | {} | {part} | {} | {} | {} |\n",
                    w.name.trim(),
                    v.count,
                    f(v.p50),
                    f(v.p99),
                    f(v.max)
                );
            }
            if l.unmatched > 0 {
                s += &format!(
                    "| {} | {} | played chunks not matched (not seen by the watcher) | | | |\n",
                    w.name.trim(),
                    l.unmatched
                );
            }
        }
        if !self.swaps.is_empty() {
            let ok = self.swaps.iter().filter(|s| s.ok).count();
            s += &format!(
                "\n### Hot swaps: {ok} of {} succeeded (ms)\n\n",
                self.swaps.len()
            );
            s += "| phase | p50 | p99 | max |\n|---|---|---|---|\n";
            for (name, v) in self.swap_summaries() {
                s += &format!("| {name} | {} | {} | {} |\n", f(v.p50), f(v.p99), f(v.max));
            }
        }
        s
    }

    fn json(&self) -> serde_json::Value {
        let a = self.args;
        let windows: Vec<_> = self
            .windows
            .iter()
            .map(|w| {
                let latency = w.latency.as_ref().map(|l| {
                    json!({
                        "exposure_to_first_target_minus_inference_ms": l.e2e_minus_inference.json(),
                        "exposure_to_first_target_ms": l.e2e.json(),
                        "frame_age_at_inference_start_ms": l.frame_age.json(),
                        "inference_ms": l.inference.json(),
                        "chunk_publish_to_receive_ms": l.transport.json(),
                        "receive_to_first_target_incl_grid_wait_ms": l.to_first_target.json(),
                        "unmatched_chunks": l.unmatched,
                    })
                });
                json!({
                    "window": w.name.trim(),
                    "seconds": w.seconds,
                    "setpoint_gap_ms": w.gaps_ms.json(),
                    "setpoint_gap_state_periods": w.gaps_states.json(),
                    "gaps_over_1_1_periods": w.late,
                    "sim_missed_ticks": w.missed_ticks,
                    "latency": latency,
                })
            })
            .collect();
        let swaps: Vec<_> = self
            .swaps
            .iter()
            .map(|s| {
                json!({
                    "ok": s.ok,
                    "duration_ms": s.duration_ms(),
                    "lines": s.lines.iter().map(|(t, l)| json!({"at_ms": t, "text": l})).collect::<Vec<_>>(),
                })
            })
            .collect();
        json!({
            "config": {
                "lockstep": a.lockstep, "swaps": a.swaps, "shadow": a.shadow,
                "baseline_s": a.duration_s, "settle_actions": a.settle_actions,
            },
            "arm_commands_seen": self.commands,
            "windows": windows,
            "swap_phases_ms": self.swap_summaries().into_iter().map(|(n, v)| json!({"phase": n, "summary": v.json()})).collect::<Vec<_>>(),
            "swaps": swaps,
        })
    }
}
