//! `orchestrator up`: the supervision loop.
//!
//! Every service moves through `Pending -> Starting -> Ready`, and on loss through `Backoff`
//! (a restart is scheduled) or `Failed` (policy says no, or the restart cap is reached). A service
//! is launched once all its dependencies are `Ready`, so the start order follows the file's
//! dependency graph and every service is watched from the moment it exists.
//!
//! A service with a `[service.policy]` table runs as instance N (`--checkpoint <dir> --instance
//! <N>`, node and heartbeat `service#N`, see [`station_service::process_name`]); a restart keeps its
//! checkpoint and instance. `orchestrator swap` starts instance N+1 beside it; the swap is a state
//! machine ticked from the supervision loop (see [`Swap`]), so supervision never waits on it.

use crate::swap::{ShadowPairs, check_checkpoint};
use crate::{ORCHESTRATOR_NODE, human_ns, ipc_settings, load_station};
use anyhow::{Context, bail};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_config::{RestartPolicy, ServiceSpec, Station};
use station_ipc::resources::{self, list_nodes, remove_dead_nodes};
use station_ipc::{Ipc, Publisher, Subscriber, shutdown};
use station_msgs::{
    ActionChunk, ExecutorControl, ExecutorMode, ExecutorStatus, FixedStr, Heartbeat, MAX_SERVICES,
    OrchestratorStatus, PolicyStatus, ServiceState, ServiceStatus, SupervisedState, SwapOutcome,
    SwapPhase, SwapProgress, SwapRequest, monotonic_ns,
};
use station_service::{process_name, split_process_name};
use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const LOOP_PERIOD: Duration = Duration::from_millis(10);
const STATUS_PERIOD: Duration = Duration::from_millis(200);
const RESOURCE_PERIOD: Duration = Duration::from_millis(500);
/// A service that ran this long without failing starts its backoff from the beginning again.
const STABLE_AFTER: Duration = Duration::from_secs(10);

struct Supervised {
    spec: ServiceSpec,
    state: SupervisedState,
    child: Option<Child>,
    pid: u32,
    /// Which instance the process is (1 unless a swap replaced it); kept across restarts.
    instance: u64,
    /// A policy service's current checkpoint; kept across restarts.
    checkpoint: Option<PathBuf>,
    /// The process's last lines on stderr, to say why it died.
    stderr_tail: StderrTail,
    started: Option<Instant>,
    started_ns: u64,
    /// Restarts so far (shown in status).
    restarts: u32,
    /// Failures in a row without a stable run: the exponent of the backoff and what the cap counts.
    consecutive_failures: u32,
    restart_at: Option<Instant>,
    /// Ready at least once: startup failures are fatal, later ones go through the restart policy.
    was_ready: bool,
    heartbeat: Subscriber<Heartbeat>,
    last_beat: Option<Heartbeat>,
    last_beat_at: Option<Instant>,
    last_error: String,
    /// When `last_error` happened (as the orchestrator saw it): status shows its age.
    last_error_at: Option<Instant>,
    shm_mapped_bytes: u64,
}

impl Supervised {
    fn set_error(&mut self, text: String, at: Instant) {
        self.last_error = text;
        self.last_error_at = Some(at);
    }
}

/// Why the supervision loop ended.
enum Exit {
    Requested,
    /// A critical service was lost: the station went to its safe state.
    CriticalLost(String),
    StartupFailed(String),
}

pub fn up(station_path: &Path) -> anyhow::Result<()> {
    let station = load_station(station_path)?;
    shutdown::install().context("installing the SIGINT/SIGTERM handler")?;
    let settings = ipc_settings(&station);
    let config = station_ipc::load_config(&settings)?;

    prepare_clean_slate(&station, &config)?;
    let ipc = Ipc::with_config(ORCHESTRATOR_NODE, &config)?;
    let status_pub = ipc
        .publisher(&station_msgs::orchestrator_status())
        .with_context(|| {
            format!(
                "station {}: is another orchestrator running it?",
                station.path.display()
            )
        })?;
    if station.services.len() > MAX_SERVICES {
        bail!(
            "{}: {} services, at most {MAX_SERVICES} are supported",
            station.path.display(),
            station.services.len()
        );
    }

    let mut services = Vec::with_capacity(station.services.len());
    for spec in &station.services {
        let heartbeat = ipc.subscriber(&station_msgs::heartbeat(&spec.name))?;
        services.push(Supervised {
            spec: spec.clone(),
            state: SupervisedState::Pending,
            child: None,
            pid: 0,
            instance: 1,
            checkpoint: spec.policy.as_ref().map(|p| p.checkpoint.clone()),
            stderr_tail: StderrTail::default(),
            started: None,
            started_ns: 0,
            restarts: 0,
            consecutive_failures: 0,
            restart_at: None,
            was_ready: false,
            heartbeat,
            last_beat: None,
            last_beat_at: None,
            last_error: String::new(),
            last_error_at: None,
            shm_mapped_bytes: 0,
        });
    }
    println!(
        "orchestrator: station {} ({} services) from {}",
        station.name,
        services.len(),
        station.path.display()
    );

    let policy = services.iter().position(|s| s.spec.policy.is_some());
    let (control_pub, control_sub) = match policy {
        Some(_) => (
            Some(ipc.publisher(&station_msgs::executor_control())?),
            Some(ipc.subscriber(&station_msgs::executor_control())?),
        ),
        None => (None, None),
    };
    let swap_requests = ipc.subscriber(&station_msgs::swap_request())?;
    let swap_progress = ipc.publisher(&station_msgs::swap_progress())?;

    let mut sup = Supervisor {
        ipc: &ipc,
        station,
        config,
        services,
        status_pub,
        launch_order: Vec::new(),
        started_ns: monotonic_ns(),
        status_seq: 0,
        shm_total: 0,
        policy,
        control_pub,
        control_sub,
        control: ExecutorControl::default(),
        client_mode: None,
        live_instance: 1,
        highest_instance: 1,
        swap: None,
        swap_requests,
        swap_progress,
        progress_seq: 0,
    };
    // Before the executor starts: it must know from its first chunk on whose chunks to play.
    sup.publish_live_instance();
    let exit = sup.run();
    sup.abort_swap("the orchestrator is stopping");
    sup.stop_all();
    sup.publish_status();
    let Supervisor {
        station,
        config,
        status_pub,
        services,
        control_pub,
        control_sub,
        swap_requests,
        swap_progress,
        ..
    } = sup;
    drop((
        status_pub,
        control_pub,
        control_sub,
        swap_requests,
        swap_progress,
    ));
    drop(services);
    drop(ipc);
    finish_clean(&station, &config);
    match exit {
        Exit::Requested => Ok(()),
        Exit::CriticalLost(why) => bail!("station stopped (safe state): {why}"),
        Exit::StartupFailed(why) => bail!("station did not start: {why}"),
    }
}

/// Refuses to start beside a live orchestrator, stops services a dead one left running, and
/// removes the nodes and shared memory that dead processes left.
fn prepare_clean_slate(
    station: &Station,
    config: &station_ipc::iceoryx2::config::Config,
) -> anyhow::Result<()> {
    let nodes = list_nodes(config)?;
    if let Some(live) = nodes
        .iter()
        .find(|n| n.alive && n.name == ORCHESTRATOR_NODE)
    {
        bail!(
            "station {} is already run by orchestrator pid {}",
            station.path.display(),
            live.pid.unwrap_or(0)
        );
    }
    // Services of a killed orchestrator get SIGTERM from the kernel (parent-death signal); give
    // them the stop timeout to go, then make sure.
    let leftovers: Vec<i32> = nodes
        .iter()
        .filter(|n| {
            n.alive
                && split_process_name(&n.name).is_some_and(|(s, _)| station.service(s).is_some())
        })
        .filter_map(|n| n.pid)
        .collect();
    if !leftovers.is_empty() {
        println!(
            "orchestrator: stopping {} service process(es) left by an earlier run",
            leftovers.len()
        );
        for &pid in &leftovers {
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        }
        let deadline = Instant::now() + station.stop_timeout;
        while Instant::now() < deadline && leftovers.iter().any(|&p| process_alive(p)) {
            std::thread::sleep(Duration::from_millis(20));
        }
        for &pid in &leftovers {
            if process_alive(pid) {
                let _ = kill(Pid::from_raw(pid), Signal::SIGKILL);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let cleanup = remove_dead_nodes(config, None)?;
    if !cleanup.removed.is_empty() {
        println!(
            "orchestrator: removed stale resources of dead node(s): {}",
            cleanup.removed.join(", ")
        );
    }
    for failure in &cleanup.failed {
        eprintln!("orchestrator: warning: could not clean dead node {failure}");
    }
    Ok(())
}

/// After every process is gone: remove what is left and say so if anything still is.
fn finish_clean(station: &Station, config: &station_ipc::iceoryx2::config::Config) {
    if let Ok(cleanup) = remove_dead_nodes(config, None) {
        for failure in cleanup.failed {
            eprintln!("orchestrator: warning: could not clean dead node {failure}");
        }
    }
    if let Err(e) = resources::remove_domain_if_unused(config) {
        eprintln!("orchestrator: warning: {e}");
    }
    resources::remove_empty_dirs(&station.ipc_root);
    let shm = resources::shm_files(&station.ipc_prefix);
    let files = resources::root_files(&station.ipc_root, &station.ipc_prefix);
    if !shm.is_empty() || !files.is_empty() {
        eprintln!(
            "orchestrator: warning: {} shared-memory and {} iceoryx2 file(s) remain (another process of this station still runs?)",
            shm.len(),
            files.len()
        );
    } else {
        println!(
            "orchestrator: station {} stopped, no iceoryx2 file left",
            station.name
        );
    }
}

fn process_alive(pid: i32) -> bool {
    // Signal 0 checks existence; a zombie child still counts until reaped, which is what we want.
    kill(Pid::from_raw(pid), None).is_ok()
}

struct Supervisor<'a> {
    ipc: &'a Ipc,
    station: Station,
    config: station_ipc::iceoryx2::config::Config,
    services: Vec<Supervised>,
    status_pub: Publisher<OrchestratorStatus>,
    /// Indices in the order they were first launched: stopping goes the other way.
    launch_order: Vec<usize>,
    started_ns: u64,
    status_seq: u64,
    shm_total: u64,
    /// Index of the station's policy service (the one with a `[service.policy]` table).
    policy: Option<usize>,
    control_pub: Option<Publisher<ExecutorControl>>,
    /// Controls others send (`station-cmd mode`), read to remember the mode they set.
    control_sub: Option<Subscriber<ExecutorControl>>,
    /// The last control sent. iceoryx2 hands its history to a subscriber that connected since
    /// only when the publisher next sends, so it is sent again with the status.
    control: ExecutorControl,
    /// The newest mode a client set, as it sent it (its own stamp). The client's publisher and
    /// its history are gone once the client exits; re-sent with the live instance, it reaches
    /// a restarted executor too. Its old stamp keeps it from undoing a newer command.
    client_mode: Option<ExecutorControl>,
    /// The instance the executor is told to play.
    live_instance: u64,
    /// Highest instance number handed out: a new one is never reused, so a late chunk of a
    /// failed candidate cannot be taken for a later one's.
    highest_instance: u64,
    swap: Option<Swap>,
    swap_requests: Subscriber<SwapRequest>,
    swap_progress: Publisher<SwapProgress>,
    progress_seq: u64,
}

/// A hot swap in progress: `Starting -> [Shadow ->] Switching -> StoppingOld`, or, on any failure
/// before the executor played the new instance, the candidate is stopped and the old one stays.
struct Swap {
    request_id: u64,
    /// The service being swapped (index into `services`).
    service: usize,
    checkpoint: PathBuf,
    instance: u64,
    /// The instance that was live when the swap began (restored if the switch fails).
    old_instance: u64,
    child: Option<Child>,
    pid: u32,
    /// How and when the candidate exited, while its last stderr lines come in.
    exited: Option<(String, Instant)>,
    stderr_tail: StderrTail,
    heartbeat: Option<Subscriber<Heartbeat>>,
    last_beat: Option<Heartbeat>,
    last_beat_at: Option<Instant>,
    phase: SwapPhase,
    /// Limit of each wait (ready, shadow, switch).
    timeout: Duration,
    phase_started: Instant,
    spawned_at: Instant,
    shadow_wanted: u32,
    chunks: Option<Subscriber<ActionChunk>>,
    pairs: ShadowPairs,
    executor: Option<Subscriber<ExecutorStatus>>,
    /// Processes told to stop (the old instance, or a failed candidate) and when to SIGKILL them.
    stopping: Vec<(String, Child, Instant)>,
    /// Set once the swap's result is known; sent when `stopping` is empty.
    outcome: Option<(SwapOutcome, String)>,
}

/// The last lines a process wrote to stderr, and whether its stderr has closed.
#[derive(Clone, Default)]
struct StderrTail(Arc<Mutex<(VecDeque<String>, bool)>>);

const STDERR_TAIL_LINES: usize = 4;
const STDERR_GRACE: Duration = Duration::from_millis(500);

impl StderrTail {
    fn push(&self, line: &str) {
        let Ok(mut tail) = self.0.lock() else { return };
        if tail.0.len() == STDERR_TAIL_LINES {
            tail.0.pop_front();
        }
        tail.0.push_back(line.to_string());
    }

    fn close(&self) {
        if let Ok(mut tail) = self.0.lock() {
            tail.1 = true;
        }
    }

    /// True once the process's stderr reached its end: every line is in.
    fn closed(&self) -> bool {
        self.0.lock().map_or(true, |t| t.1)
    }

    /// The last non-empty line, which is where our binaries put their final error.
    fn last(&self) -> Option<String> {
        let tail = self.0.lock().ok()?;
        tail.0.iter().rev().find(|l| !l.trim().is_empty()).cloned()
    }

    fn clear(&self) {
        if let Ok(mut tail) = self.0.lock() {
            *tail = Default::default();
        }
    }
}

impl Supervisor<'_> {
    fn run(&mut self) -> Exit {
        let mut next_status = Instant::now();
        let mut next_resources = Instant::now();
        let mut announced_ready = false;
        loop {
            if shutdown::requested() {
                println!(
                    "orchestrator: {} received, stopping the station",
                    shutdown::signal().map_or("stop request".into(), |s| s.to_string())
                );
                return Exit::Requested;
            }
            let now = Instant::now();
            if let Some(exit) = self.launch_ready_dependents() {
                return exit;
            }
            for i in 0..self.services.len() {
                if let Some(exit) = self.watch(i, now) {
                    return exit;
                }
            }
            self.take_swap_requests();
            // Every turn: a client's control is readable only while its publisher lives.
            self.take_client_modes();
            self.tick_swap(Instant::now());
            if now >= next_resources {
                self.check_resources();
                next_resources = now + RESOURCE_PERIOD;
            }
            if now >= next_status {
                self.publish_status();
                self.resend_control();
                next_status = now + STATUS_PERIOD;
            }
            if !announced_ready
                && self
                    .services
                    .iter()
                    .all(|s| s.state == SupervisedState::Ready)
            {
                announced_ready = true;
                println!("orchestrator: all {} services ready", self.services.len());
            }
            std::thread::sleep(LOOP_PERIOD);
        }
    }

    /// Launches every pending service whose dependencies are all ready, in start order.
    fn launch_ready_dependents(&mut self) -> Option<Exit> {
        for k in 0..self.station.start_order.len() {
            let i = self.station.start_order[k];
            if self.services[i].state != SupervisedState::Pending {
                continue;
            }
            let deps_ready = self.services[i].spec.depends_on.iter().all(|d| {
                self.services
                    .iter()
                    .any(|s| &s.spec.name == d && s.state == SupervisedState::Ready)
            });
            if !deps_ready {
                continue;
            }
            if let Err(e) = self.spawn(i) {
                return Some(Exit::StartupFailed(format!(
                    "{}: {e:#}",
                    self.services[i].spec.name
                )));
            }
            self.launch_order.push(i);
        }
        None
    }

    fn spawn(&mut self, i: usize) -> anyhow::Result<()> {
        let svc = &mut self.services[i];
        svc.stderr_tail.clear();
        let child = spawn_process(
            &self.station.path,
            &svc.spec,
            svc.instance,
            svc.checkpoint.as_deref(),
            &svc.stderr_tail,
        )?;
        svc.pid = child.id();
        svc.child = Some(child);
        svc.state = SupervisedState::Starting;
        svc.started = Some(Instant::now());
        svc.started_ns = monotonic_ns();
        svc.restart_at = None;
        svc.last_beat = None;
        svc.last_beat_at = None;
        println!(
            "orchestrator: started {} (pid {})",
            process_name(&svc.spec.name, svc.instance),
            svc.pid
        );
        Ok(())
    }

    /// One look at one service: its process, its heartbeat, its schedule.
    fn watch(&mut self, i: usize, now: Instant) -> Option<Exit> {
        let heartbeat_timeout = self.station.heartbeat_timeout;
        let ready_timeout = self.station.ready_timeout;
        let svc = &mut self.services[i];

        // Heartbeats: only those of the current process count (a restarted service's
        // predecessor may still have one in the history).
        while let Ok(Some(sample)) = svc.heartbeat.receive() {
            let beat = *sample;
            if beat.pid == svc.pid && svc.child.is_some() {
                // A new error is one the process counted since its previous heartbeat.
                let counted = svc
                    .last_beat
                    .filter(|b| b.pid == beat.pid)
                    .map_or(0, |b| b.errors);
                if beat.errors > counted && !beat.last_error.is_empty() {
                    svc.set_error(beat.last_error.as_str().to_string(), now);
                }
                svc.last_beat = Some(beat);
                svc.last_beat_at = Some(now);
            }
        }

        let exited = match svc.child.as_mut().map(|c| c.try_wait()) {
            Some(Ok(Some(status))) => Some(describe_exit(status)),
            Some(Err(e)) => Some((format!("cannot be waited for: {e}"), false)),
            _ => None,
        };
        if let Some((why, success)) = exited {
            svc.child = None;
            return self.lost(i, why, success);
        }

        match svc.state {
            SupervisedState::Starting => {
                if svc
                    .last_beat
                    .is_some_and(|b| b.state == ServiceState::Active as u32)
                {
                    svc.state = SupervisedState::Ready;
                    svc.was_ready = true;
                    let took = svc.started.map_or(Duration::ZERO, |s| now - s);
                    println!(
                        "orchestrator: {} ready after {}",
                        svc.spec.name,
                        human_ns(took.as_nanos() as u64)
                    );
                } else if svc.started.is_some_and(|s| now - s > ready_timeout) {
                    let why = format!(
                        "did not report ready within {} ms",
                        ready_timeout.as_millis()
                    );
                    return self.kill_and_lose(i, why);
                }
            }
            SupervisedState::Ready | SupervisedState::Unresponsive => {
                let silent = svc.last_beat_at.map_or(Duration::MAX, |t| now - t);
                if silent > heartbeat_timeout {
                    svc.state = SupervisedState::Unresponsive;
                    let why = format!("no heartbeat for {} ms", silent.as_millis());
                    return self.kill_and_lose(i, why);
                }
            }
            SupervisedState::Backoff if svc.restart_at.is_some_and(|t| now >= t) => {
                // A killed predecessor cannot remove its own node: do it before the new
                // process opens the same services.
                let node = process_name(&self.services[i].spec.name, self.services[i].instance);
                if let Err(e) = remove_dead_nodes(&self.config, Some(&node)) {
                    eprintln!("orchestrator: warning: cleaning {node}: {e}");
                }
                self.services[i].restarts += 1;
                if let Err(e) = self.spawn(i) {
                    let why = format!("restart failed: {e:#}");
                    return self.lost(i, why, false);
                }
            }
            _ => {}
        }
        None
    }

    fn kill_and_lose(&mut self, i: usize, why: String) -> Option<Exit> {
        let svc = &mut self.services[i];
        if let Some(mut child) = svc.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
        self.lost(i, why, false)
    }

    /// A service's process is gone: decide what happens next.
    fn lost(&mut self, i: usize, why: String, success: bool) -> Option<Exit> {
        let svc = &mut self.services[i];
        let name = svc.spec.name.clone();
        eprintln!("orchestrator: {name} {why}");
        svc.set_error(why.clone(), Instant::now());
        svc.pid = 0;
        if !svc.was_ready {
            svc.state = SupervisedState::Failed;
            return Some(Exit::StartupFailed(format!("{name} {why}")));
        }
        if svc.spec.critical {
            svc.state = SupervisedState::Failed;
            return Some(Exit::CriticalLost(format!("critical service {name} {why}")));
        }
        if svc.started.is_some_and(|s| s.elapsed() > STABLE_AFTER) {
            svc.consecutive_failures = 0;
        }
        let restart = svc.spec.restart.clone();
        let wants_restart = match restart.policy {
            RestartPolicy::Never => false,
            RestartPolicy::OnFailure => !success,
            RestartPolicy::Always => true,
        };
        if !wants_restart {
            svc.state = if success {
                SupervisedState::Stopped
            } else {
                SupervisedState::Failed
            };
            return None;
        }
        if svc.consecutive_failures >= restart.max_restarts {
            svc.state = SupervisedState::Failed;
            svc.set_error(
                format!(
                    "{why}; gave up after {} restarts in a row",
                    restart.max_restarts
                ),
                Instant::now(),
            );
            eprintln!(
                "orchestrator: {name}: restart cap of {} reached, not restarting",
                restart.max_restarts
            );
            return None;
        }
        let delay = backoff(
            restart.backoff_initial,
            restart.backoff_max,
            svc.consecutive_failures,
        );
        svc.consecutive_failures += 1;
        svc.state = SupervisedState::Backoff;
        svc.restart_at = Some(Instant::now() + delay);
        eprintln!(
            "orchestrator: restarting {name} in {} ms",
            delay.as_millis()
        );
        None
    }

    /// Node liveness, dead-node cleanup and memory accounting, a few times a second.
    fn check_resources(&mut self) {
        let prefix = self.station.ipc_prefix.clone();
        match list_nodes(&self.config) {
            Ok(nodes) => {
                for svc in &mut self.services {
                    if svc.state != SupervisedState::Ready || svc.pid == 0 {
                        continue;
                    }
                    let node = process_name(&svc.spec.name, svc.instance);
                    let alive = nodes
                        .iter()
                        .any(|n| n.alive && n.name == node && n.pid == Some(svc.pid as i32));
                    if !alive {
                        svc.set_error(
                            "process runs but its iceoryx2 node is gone".into(),
                            Instant::now(),
                        );
                    }
                }
                if nodes.iter().any(|n| !n.alive)
                    && let Ok(cleanup) = remove_dead_nodes(&self.config, None)
                    && !cleanup.removed.is_empty()
                {
                    println!(
                        "orchestrator: cleaned dead node(s): {}",
                        cleanup.removed.join(", ")
                    );
                }
            }
            Err(e) => eprintln!("orchestrator: warning: {e}"),
        }
        for svc in &mut self.services {
            svc.shm_mapped_bytes = if svc.pid > 0 {
                resources::mapped_shm_bytes(svc.pid as i32, &prefix)
            } else {
                0
            };
        }
        self.shm_total = resources::shm_files(&prefix)
            .iter()
            .map(|(_, size)| size)
            .sum();
    }

    fn publish_status(&mut self) {
        let now_ns = monotonic_ns();
        self.status_seq += 1;
        let mut status = OrchestratorStatus {
            seq: self.status_seq,
            stamp_ns: now_ns,
            orchestrator_pid: std::process::id(),
            service_count: self.services.len() as u32,
            started_ns: self.started_ns,
            shm_total_bytes: self.shm_total,
            ..Default::default()
        };
        status.station.set(&self.station.name);
        status.policy = self.policy_status();
        for (slot, svc) in status.services.iter_mut().zip(&self.services) {
            let beat = svc.last_beat.unwrap_or_default();
            *slot = ServiceStatus {
                pid: svc.pid,
                state: svc.state as u32,
                started_ns: if svc.pid > 0 { svc.started_ns } else { 0 },
                restarts: svc.restarts,
                critical: svc.spec.critical as u32,
                lifecycle: beat.state,
                loop_rate_hz: beat.loop_rate_hz,
                latency_p50_ns: beat.latency_p50_ns,
                latency_p99_ns: beat.latency_p99_ns,
                deadline_misses: beat.deadline_misses,
                errors: beat.errors,
                last_error_age_ns: svc
                    .last_error_at
                    .map_or(0, |t| t.elapsed().as_nanos() as u64),
                heartbeat_age_ns: svc
                    .last_beat_at
                    .map_or(0, |t| t.elapsed().as_nanos() as u64),
                shm_mapped_bytes: svc.shm_mapped_bytes,
                ..Default::default()
            };
            slot.name.set(&svc.spec.name);
            slot.last_error.set(&svc.last_error);
        }
        if let Err(e) = self.status_pub.send(&status) {
            eprintln!("orchestrator: warning: status not published: {e}");
        }
    }

    /// Stops every running service in reverse launch order: SIGTERM, then SIGKILL after the
    /// station's stop timeout.
    fn stop_all(&mut self) {
        let stop_timeout = self.station.stop_timeout;
        let order: Vec<usize> = self.launch_order.iter().rev().copied().collect();
        for i in order {
            let svc = &mut self.services[i];
            let Some(mut child) = svc.child.take() else {
                if svc.state != SupervisedState::Failed {
                    svc.state = SupervisedState::Stopped;
                }
                continue;
            };
            svc.state = SupervisedState::Stopping;
            let pid = Pid::from_raw(child.id() as i32);
            let _ = kill(pid, Signal::SIGTERM);
            let deadline = Instant::now() + stop_timeout;
            let status = loop {
                match child.try_wait() {
                    Ok(Some(status)) => break Some(status),
                    Ok(None) if Instant::now() < deadline => {
                        std::thread::sleep(Duration::from_millis(5))
                    }
                    _ => break None,
                }
            };
            match status {
                Some(status) => println!(
                    "orchestrator: stopped {} ({})",
                    process_name(&svc.spec.name, svc.instance),
                    describe_exit(status).0
                ),
                None => {
                    eprintln!(
                        "orchestrator: {} ignored SIGTERM for {} ms, killing it",
                        svc.spec.name,
                        stop_timeout.as_millis()
                    );
                    let _ = child.kill();
                    let _ = child.wait();
                }
            }
            svc.pid = 0;
            svc.state = SupervisedState::Stopped;
        }
        // Services that were killed could not remove their nodes.
        let _ = remove_dead_nodes(&self.config, None);
    }
}

/// The hot swap (DESIGN section 3), one step per loop iteration.
impl Supervisor<'_> {
    /// Tells the executor which instance to play (history 1: a restarted executor learns it too).
    fn publish_live_instance(&mut self) {
        self.control = ExecutorControl {
            seq: self.control.seq + 1,
            stamp_ns: monotonic_ns(),
            mode: ExecutorControl::KEEP_MODE,
            live_policy_instance: self.live_instance,
            ..Default::default()
        };
        self.resend_control();
    }

    /// Sends the last control again, unchanged (same seq and stamp: not a new command), and the
    /// mode a client set last (read every turn of the loop, [`Self::take_client_modes`]).
    fn resend_control(&self) {
        let Some(publisher) = &self.control_pub else {
            return;
        };
        for control in std::iter::once(&self.control).chain(self.client_mode.as_ref()) {
            if let Err(e) = publisher.send(control) {
                eprintln!("orchestrator: warning: executor control not published: {e}");
            }
        }
    }

    /// Remembers the newest mode that another process (`station-cmd mode`) set.
    fn take_client_modes(&mut self) {
        let Some(subscriber) = &self.control_sub else {
            return;
        };
        loop {
            let control = match subscriber.receive() {
                Ok(Some(sample)) => *sample,
                Ok(None) => break,
                Err(e) => {
                    eprintln!("orchestrator: warning: executor controls not read: {e}");
                    break;
                }
            };
            let ours = control == self.control || Some(control) == self.client_mode;
            let newer = self
                .client_mode
                .is_none_or(|m| control.stamp_ns >= m.stamp_ns);
            if control.mode != ExecutorControl::KEEP_MODE && !ours && newer {
                self.client_mode = Some(ExecutorControl {
                    live_policy_instance: ExecutorControl::KEEP_INSTANCE,
                    ..control
                });
            }
        }
    }

    fn set_live_instance(&mut self, instance: u64) {
        if instance != self.live_instance {
            self.live_instance = instance;
            self.publish_live_instance();
        }
    }

    /// One line for the client that asked, and the same in the orchestrator's log.
    fn progress(&mut self, request_id: u64, outcome: SwapOutcome, text: &str) {
        self.progress_seq += 1;
        let mut line = SwapProgress {
            seq: self.progress_seq,
            stamp_ns: monotonic_ns(),
            request_id,
            outcome: outcome as u32,
            ..Default::default()
        };
        line.text.set(text);
        if let Err(e) = self.swap_progress.send(&line) {
            eprintln!("orchestrator: warning: swap progress not published: {e}");
        }
        match outcome {
            SwapOutcome::Failed => eprintln!("orchestrator: swap: {text}"),
            _ => println!("orchestrator: swap: {text}"),
        }
    }

    fn take_swap_requests(&mut self) {
        loop {
            let request = match self.swap_requests.receive() {
                Ok(Some(sample)) => *sample,
                Ok(None) => return,
                Err(e) => {
                    eprintln!("orchestrator: warning: {e}");
                    return;
                }
            };
            if let Err(why) = self.begin_swap(&request) {
                self.progress(request.request_id, SwapOutcome::Failed, &why);
            }
        }
    }

    /// Checks a request and starts the new instance; an error refuses it with nothing started.
    fn begin_swap(&mut self, request: &SwapRequest) -> Result<(), String> {
        let name = request.service.as_str();
        let checkpoint = PathBuf::from(request.checkpoint.as_str());
        let Some(i) = self.services.iter().position(|s| s.spec.name == name) else {
            return Err(format!(
                "refused: station {} has no service {name:?}",
                self.station.path.display()
            ));
        };
        let Some(policy) = &self.services[i].spec.policy else {
            return Err(format!(
                "refused: service {name} has no [service.policy] table, only a policy can be swapped"
            ));
        };
        if let Some(swap) = &self.swap {
            return Err(format!(
                "refused: a swap of {name} to {} (instance {}) is already running ({})",
                swap.checkpoint.display(),
                swap.instance,
                swap.phase.label()
            ));
        }
        let old_instance = self.live_instance;
        check_checkpoint(&checkpoint)
            .map_err(|e| format!("refused: {e}; {name} instance {old_instance} stays live"))?;
        let budget = policy.chunk_budget;
        let instance = self.highest_instance + 1;
        let process = process_name(name, instance);
        let open_err = |e: station_ipc::IpcError| format!("{process}: {e}");
        // Every port is open before the process exists, so nothing it says is missed.
        let heartbeat = self
            .ipc
            .subscriber(&station_msgs::heartbeat(&process))
            .map_err(open_err)?;
        let chunks = match request.shadow_pairs {
            0 => None,
            _ => Some(
                self.ipc
                    .subscriber(&station_msgs::policy_chunk())
                    .map_err(open_err)?,
            ),
        };
        let executor = self
            .ipc
            .subscriber(&station_msgs::executor_status())
            .map_err(open_err)?;
        let stderr_tail = StderrTail::default();
        let spec = self.services[i].spec.clone();
        let child = spawn_process(
            &self.station.path,
            &spec,
            instance,
            Some(&checkpoint),
            &stderr_tail,
        )
        .map_err(|e| format!("{process}: {e:#}"))?;
        self.highest_instance = instance;
        let timeout = match request.timeout_ms {
            0 => self.station.ready_timeout,
            ms => Duration::from_millis(ms),
        };
        let now = Instant::now();
        let pid = child.id();
        self.swap = Some(Swap {
            request_id: request.request_id,
            service: i,
            checkpoint: checkpoint.clone(),
            instance,
            old_instance,
            child: Some(child),
            pid,
            exited: None,
            stderr_tail,
            heartbeat: Some(heartbeat),
            last_beat: None,
            last_beat_at: None,
            phase: SwapPhase::Starting,
            timeout,
            phase_started: now,
            spawned_at: now,
            shadow_wanted: request.shadow_pairs,
            chunks,
            pairs: ShadowPairs::default(),
            executor: Some(executor),
            stopping: Vec::new(),
            outcome: None,
        });
        self.progress(
            request.request_id,
            SwapOutcome::Progress,
            &format!(
                "started {process} (pid {pid}) from {}; waiting up to {} ms for it to load and warm up (chunk budget {} ms); instance {old_instance} stays live",
                checkpoint.display(),
                timeout.as_millis(),
                budget.as_millis()
            ),
        );
        Ok(())
    }

    fn tick_swap(&mut self, now: Instant) {
        let Some(mut swap) = self.swap.take() else {
            return;
        };
        if self.step_swap(&mut swap, now) {
            self.swap = Some(swap);
        }
    }

    /// Advances the swap by what happened since the last look; false once it is over.
    fn step_swap(&mut self, swap: &mut Swap, now: Instant) -> bool {
        if swap.outcome.is_some() {
            reap(&mut swap.stopping, now);
            if !swap.stopping.is_empty() {
                return true;
            }
            let (outcome, text) = swap
                .outcome
                .take()
                .unwrap_or((SwapOutcome::Failed, String::new()));
            self.progress(swap.request_id, outcome, &text);
            return false;
        }
        let name = self.services[swap.service].spec.name.clone();
        let process = process_name(&name, swap.instance);
        if let Some(heartbeat) = &swap.heartbeat {
            while let Ok(Some(beat)) = heartbeat.receive() {
                if beat.pid == swap.pid {
                    swap.last_beat = Some(*beat);
                    swap.last_beat_at = Some(now);
                }
            }
        }
        if let Some(Ok(Some(status))) = swap.child.as_mut().map(|c| c.try_wait()) {
            swap.child = None;
            swap.exited = Some((describe_exit(status).0, now));
        }
        // Its last words may still be in the pipe when the exit is seen: give them a moment.
        if let Some((how, at)) = &swap.exited {
            if !swap.stderr_tail.closed() && now - *at < STDERR_GRACE {
                return true;
            }
            let said = swap
                .stderr_tail
                .last()
                .map_or(String::new(), |l| format!(": {l}"));
            let why = format!("{process} {how}{said}");
            self.fail_swap(swap, why, now);
            return true;
        }
        let waited = now - swap.phase_started;
        let silent = swap.last_beat_at.map_or(Duration::ZERO, |t| now - t);
        if swap.phase != SwapPhase::Starting && silent > self.station.heartbeat_timeout {
            let why = format!("{process} sent no heartbeat for {} ms", silent.as_millis());
            self.fail_swap(swap, why, now);
            return true;
        }
        match swap.phase {
            SwapPhase::Starting => {
                let Some(beat) = swap
                    .last_beat
                    .filter(|b| b.state == ServiceState::Active as u32)
                else {
                    if waited > swap.timeout {
                        let why = format!(
                            "{process} did not report ready within {} ms",
                            swap.timeout.as_millis()
                        );
                        self.fail_swap(swap, why, now);
                    }
                    return true;
                };
                // The policy records its warm-up inferences just before it reports ready, so the
                // Ready heartbeat carries them. The median must fit: the first, cold inference
                // may be slower than any that follows.
                let budget = self.services[swap.service]
                    .spec
                    .policy
                    .as_ref()
                    .map_or(Duration::MAX, |p| p.chunk_budget);
                let warm = format!(
                    "warm-up inference p50 {} p99 {} max {} (chunk budget {} ms)",
                    human_ns(beat.latency_p50_ns),
                    human_ns(beat.latency_p99_ns),
                    human_ns(beat.latency_max_ns),
                    budget.as_millis()
                );
                if beat.latency_p50_ns == 0 {
                    let why = format!("{process} reported ready without warm-up latencies");
                    self.fail_swap(swap, why, now);
                    return true;
                }
                if Duration::from_nanos(beat.latency_p50_ns) > budget {
                    let why = format!("{process} is too slow: {warm}");
                    self.fail_swap(swap, why, now);
                    return true;
                }
                let took = human_ns((now - swap.spawned_at).as_nanos() as u64);
                self.progress(
                    swap.request_id,
                    SwapOutcome::Progress,
                    &format!("{process} ready after {took}; {warm}"),
                );
                if swap.shadow_wanted > 0 {
                    swap.phase = SwapPhase::Shadow;
                    swap.phase_started = now;
                    self.progress(
                        swap.request_id,
                        SwapOutcome::Progress,
                        &format!(
                            "shadow: comparing {} pairs of chunks (same request) of instances {} and {}",
                            swap.shadow_wanted, swap.old_instance, swap.instance
                        ),
                    );
                } else {
                    self.switch_to(swap, now);
                }
            }
            SwapPhase::Shadow => {
                if let Some(chunks) = &swap.chunks {
                    while let Ok(Some(chunk)) = chunks.receive() {
                        swap.pairs.see(&chunk, swap.old_instance, swap.instance);
                    }
                }
                if swap.pairs.divergence.pairs >= swap.shadow_wanted {
                    swap.chunks = None;
                    for line in swap.pairs.divergence.lines() {
                        self.progress(swap.request_id, SwapOutcome::Progress, &line);
                    }
                    self.switch_to(swap, now);
                } else if waited > swap.timeout {
                    let why = format!(
                        "shadow: only {} of {} pairs of chunks within {} ms (is the executor asking for chunks?)",
                        swap.pairs.divergence.pairs,
                        swap.shadow_wanted,
                        swap.timeout.as_millis()
                    );
                    self.fail_swap(swap, why, now);
                }
            }
            SwapPhase::Switching => {
                let mut switched = None;
                if let Some(executor) = &swap.executor {
                    while let Ok(Some(st)) = executor.receive() {
                        // An executor that plays nothing (hold, teleop) switches on receipt.
                        let playing = st.playing_policy_instance == swap.instance
                            || st.mode != ExecutorMode::Policy as u32;
                        if st.live_policy_instance == swap.instance && playing {
                            switched = Some(*st);
                        }
                    }
                }
                if let Some(st) = switched {
                    let mode = ExecutorMode::from_code(st.mode).map_or("?", |m| m.label());
                    let what = if st.playing_policy_instance == swap.instance {
                        format!(
                            "executor plays instance {} (chunk seq {})",
                            swap.instance, st.playing_chunk_seq
                        )
                    } else {
                        format!("executor ({mode}) takes instance {}", swap.instance)
                    };
                    self.progress(swap.request_id, SwapOutcome::Progress, &what);
                    self.take_over(swap, now);
                } else if waited > swap.timeout {
                    let why = format!(
                        "the executor did not switch to instance {} within {} ms",
                        swap.instance,
                        swap.timeout.as_millis()
                    );
                    self.fail_swap(swap, why, now);
                }
            }
            SwapPhase::Idle | SwapPhase::StoppingOld => {}
        }
        true
    }

    /// The candidate is ready (and compared): make it live, from the executor's next chunk on.
    fn switch_to(&mut self, swap: &mut Swap, now: Instant) {
        swap.phase = SwapPhase::Switching;
        swap.phase_started = now;
        self.set_live_instance(swap.instance);
        self.progress(
            swap.request_id,
            SwapOutcome::Progress,
            &format!(
                "instance {} is live; waiting for the executor to play it",
                swap.instance
            ),
        );
    }

    /// The executor plays the new instance: it becomes the service's supervised process and the
    /// old one is told to stop.
    fn take_over(&mut self, swap: &mut Swap, now: Instant) {
        let stop_timeout = self.station.stop_timeout;
        let svc = &mut self.services[swap.service];
        let old_name = process_name(&svc.spec.name, svc.instance);
        let old_instance = svc.instance;
        let old_checkpoint = svc.checkpoint.clone();
        let old_child = svc.child.take();
        let (Some(child), Some(heartbeat)) = (swap.child.take(), swap.heartbeat.take()) else {
            return;
        };
        svc.child = Some(child);
        svc.pid = swap.pid;
        svc.heartbeat = heartbeat;
        svc.instance = swap.instance;
        svc.checkpoint = Some(swap.checkpoint.clone());
        svc.stderr_tail = swap.stderr_tail.clone();
        svc.last_beat = swap.last_beat;
        svc.last_beat_at = swap.last_beat_at;
        svc.state = SupervisedState::Ready;
        svc.was_ready = true;
        svc.started = Some(swap.spawned_at);
        svc.started_ns = monotonic_ns().saturating_sub((now - swap.spawned_at).as_nanos() as u64);
        svc.restart_at = None;
        svc.consecutive_failures = 0;
        svc.last_error.clear();
        svc.last_error_at = None;
        let name = svc.spec.name.clone();
        if let Some(old) = old_child {
            let _ = kill(Pid::from_raw(old.id() as i32), Signal::SIGTERM);
            swap.stopping
                .push((old_name.clone(), old, now + stop_timeout));
        }
        swap.executor = None;
        swap.phase = SwapPhase::StoppingOld;
        swap.phase_started = now;
        swap.outcome = Some((
            SwapOutcome::Succeeded,
            format!(
                "{name} swapped: instance {} ({}) is live, instance {old_instance} ({}) stopped",
                swap.instance,
                swap.checkpoint.display(),
                old_checkpoint.map_or("-".into(), |c| c.display().to_string())
            ),
        ));
        println!(
            "orchestrator: {name} is now {} (pid {}); stopping {old_name}",
            process_name(&name, swap.instance),
            swap.pid
        );
    }

    /// The candidate failed: the old instance stays (or becomes again) live and the candidate is
    /// stopped; the client hears why once it is gone.
    fn fail_swap(&mut self, swap: &mut Swap, why: String, now: Instant) {
        let name = self.services[swap.service].spec.name.clone();
        // Only the switch phase published the candidate; the executor keeps playing its current
        // chunk, so going back loses nothing.
        if self.live_instance == swap.instance {
            self.set_live_instance(swap.old_instance);
        }
        if let Some(child) = swap.child.take() {
            let _ = kill(Pid::from_raw(child.id() as i32), Signal::SIGTERM);
            let process = process_name(&name, swap.instance);
            swap.stopping
                .push((process, child, now + self.station.stop_timeout));
        }
        swap.heartbeat = None;
        swap.chunks = None;
        swap.executor = None;
        swap.outcome = Some((
            SwapOutcome::Failed,
            format!(
                "swap failed, {name} instance {} stays live: {why}",
                swap.old_instance
            ),
        ));
    }

    /// On the way down: end a running swap now, waiting for its processes.
    fn abort_swap(&mut self, why: &str) {
        let Some(mut swap) = self.swap.take() else {
            return;
        };
        if swap.outcome.is_none() {
            self.fail_swap(&mut swap, why.to_string(), Instant::now());
        }
        while !swap.stopping.is_empty() {
            reap(&mut swap.stopping, Instant::now());
            std::thread::sleep(Duration::from_millis(5));
        }
        if let Some((outcome, text)) = swap.outcome.take() {
            self.progress(swap.request_id, outcome, &text);
        }
    }

    fn policy_status(&self) -> PolicyStatus {
        let Some(i) = self.policy else {
            return PolicyStatus::default();
        };
        let svc = &self.services[i];
        let mut status = PolicyStatus {
            service: FixedStr::new(&svc.spec.name),
            live_instance: self.live_instance,
            live_pid: svc.pid,
            ..Default::default()
        };
        let checkpoint = |p: Option<&Path>| p.map_or(String::new(), |c| c.display().to_string());
        status
            .checkpoint
            .set(&checkpoint(svc.checkpoint.as_deref()));
        if let Some(swap) = self
            .swap
            .as_ref()
            .filter(|s| s.outcome.is_none() || s.phase == SwapPhase::StoppingOld)
        {
            status.swap_phase = swap.phase as u32;
            status.swap_instance = swap.instance;
            status.swap_pid = swap.pid;
            status
                .swap_checkpoint
                .set(&checkpoint(Some(&swap.checkpoint)));
            // While the executor is being switched the candidate is already the live one.
            if swap.phase == SwapPhase::Switching {
                status.live_pid = swap.pid;
                status.checkpoint = status.swap_checkpoint;
            }
        }
        status
    }
}

/// Waits on processes told to stop; SIGKILL past their deadline.
fn reap(stopping: &mut Vec<(String, Child, Instant)>, now: Instant) {
    stopping.retain_mut(|(name, child, deadline)| match child.try_wait() {
        Ok(Some(status)) => {
            println!("orchestrator: stopped {name} ({})", describe_exit(status).0);
            false
        }
        Ok(None) if now < *deadline => true,
        _ => {
            eprintln!("orchestrator: {name} ignored SIGTERM, killing it");
            let _ = child.kill();
            let _ = child.wait();
            false
        }
    });
}

/// Starts one process of a service: `--station <file> --service <name>`, for a policy service
/// `--checkpoint <dir> --instance <N>`, then the station file's own arguments.
fn spawn_process(
    station_path: &Path,
    spec: &ServiceSpec,
    instance: u64,
    checkpoint: Option<&Path>,
    stderr_tail: &StderrTail,
) -> anyhow::Result<Child> {
    let mut cmd = Command::new(&spec.binary);
    cmd.arg("--station")
        .arg(station_path)
        .arg("--service")
        .arg(&spec.name);
    if let Some(checkpoint) = checkpoint {
        cmd.arg("--checkpoint")
            .arg(checkpoint)
            .arg("--instance")
            .arg(instance.to_string());
    }
    cmd.args(&spec.args)
        .envs(&spec.env)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        // Its own process group: Ctrl-C reaches the orchestrator only, which then stops the
        // services in order instead of all at once.
        .process_group(0);
    let parent = std::process::id();
    // SAFETY: runs between fork and exec; prctl and getppid are async-signal-safe syscalls and
    // nothing here allocates.
    unsafe {
        cmd.pre_exec(move || {
            // If the orchestrator dies (even by SIGKILL) its services get SIGTERM and stop
            // cleanly instead of running unsupervised.
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            if libc::getppid() as u32 != parent {
                libc::_exit(1);
            }
            Ok(())
        });
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("cannot start {}", spec.binary.display()))?;
    forward_output(&process_name(&spec.name, instance), &mut child, stderr_tail);
    Ok(child)
}

/// `initial * 2^failures`, capped.
fn backoff(initial: Duration, max: Duration, failures: u32) -> Duration {
    initial
        .saturating_mul(1u32.checked_shl(failures.min(31)).unwrap_or(u32::MAX))
        .min(max)
}

fn describe_exit(status: ExitStatus) -> (String, bool) {
    match (status.code(), status.signal()) {
        (Some(0), _) => ("exited cleanly".into(), true),
        (Some(code), _) => (format!("exited with code {code}"), false),
        (None, Some(sig)) => {
            let name = Signal::try_from(sig).map_or_else(|_| sig.to_string(), |s| s.to_string());
            (format!("was killed by {name}"), false)
        }
        _ => ("ended".into(), false),
    }
}

/// Prefixes each line a service prints with its process name, so the orchestrator's terminal reads as
/// one log of the station. The last stderr lines are kept in `tail`.
fn forward_output(name: &str, child: &mut Child, tail: &StderrTail) {
    fn pump(name: String, reader: impl std::io::Read + Send + 'static, tail: Option<StderrTail>) {
        std::thread::spawn(move || {
            for line in BufReader::new(reader).lines().map_while(Result::ok) {
                match &tail {
                    Some(tail) => {
                        eprintln!("[{name}] {line}");
                        tail.push(&line);
                    }
                    None => println!("[{name}] {line}"),
                }
            }
            if let Some(tail) = tail {
                tail.close();
            }
        });
    }
    if let Some(out) = child.stdout.take() {
        pump(name.to_string(), out, None);
    }
    if let Some(err) = child.stderr.take() {
        pump(name.to_string(), err, Some(tail.clone()));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backoff_doubles_and_caps() {
        let (i, m) = (Duration::from_millis(50), Duration::from_millis(2000));
        assert_eq!(backoff(i, m, 0), Duration::from_millis(50));
        assert_eq!(backoff(i, m, 1), Duration::from_millis(100));
        assert_eq!(backoff(i, m, 3), Duration::from_millis(400));
        assert_eq!(backoff(i, m, 10), m);
        assert_eq!(backoff(i, m, 200), m);
    }
}
