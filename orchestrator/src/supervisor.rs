//! `orchestrator up`: the supervision loop.
//!
//! Every service moves through `Pending -> Starting -> Ready`, and on loss through `Backoff`
//! (a restart is scheduled) or `Failed` (policy says no, or the restart cap is reached). A service
//! is launched once all its dependencies are `Ready`, so the start order follows the file's
//! dependency graph and every service is watched from the moment it exists.

use crate::{ORCHESTRATOR_NODE, human_ns, ipc_settings, load_station};
use anyhow::{Context, bail};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_config::{RestartPolicy, ServiceSpec, Station};
use station_ipc::resources::{self, list_nodes, remove_dead_nodes};
use station_ipc::{Ipc, Publisher, Subscriber, shutdown};
use station_msgs::{
    Heartbeat, MAX_SERVICES, OrchestratorStatus, ServiceState, ServiceStatus, SupervisedState,
    monotonic_ns,
};
use std::io::{BufRead, BufReader};
use std::os::unix::process::{CommandExt, ExitStatusExt};
use std::path::Path;
use std::process::{Child, Command, ExitStatus, Stdio};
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
    shm_mapped_bytes: u64,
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
            shm_mapped_bytes: 0,
        });
    }
    println!(
        "orchestrator: station {} ({} services) from {}",
        station.name,
        services.len(),
        station.path.display()
    );

    let mut sup = Supervisor {
        station,
        config,
        services,
        status_pub,
        launch_order: Vec::new(),
        started_ns: monotonic_ns(),
        status_seq: 0,
        shm_total: 0,
    };
    let exit = sup.run();
    sup.stop_all();
    sup.publish_status();
    let Supervisor {
        station,
        config,
        status_pub,
        services,
        ..
    } = sup;
    drop(status_pub);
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
        .filter(|n| n.alive && station.service(&n.name).is_some())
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

struct Supervisor {
    station: Station,
    config: station_ipc::iceoryx2::config::Config,
    services: Vec<Supervised>,
    status_pub: Publisher<OrchestratorStatus>,
    /// Indices in the order they were first launched: stopping goes the other way.
    launch_order: Vec<usize>,
    started_ns: u64,
    status_seq: u64,
    shm_total: u64,
}

impl Supervisor {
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
            if now >= next_resources {
                self.check_resources();
                next_resources = now + RESOURCE_PERIOD;
            }
            if now >= next_status {
                self.publish_status();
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
        let station_path = self.station.path.clone();
        let svc = &mut self.services[i];
        let spec = &svc.spec;
        let mut cmd = Command::new(&spec.binary);
        cmd.arg("--station")
            .arg(&station_path)
            .arg("--service")
            .arg(&spec.name)
            .args(&spec.args)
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
        forward_output(&spec.name, &mut child);
        svc.pid = child.id();
        svc.child = Some(child);
        svc.state = SupervisedState::Starting;
        svc.started = Some(Instant::now());
        svc.started_ns = monotonic_ns();
        svc.restart_at = None;
        svc.last_beat = None;
        svc.last_beat_at = None;
        println!("orchestrator: started {} (pid {})", svc.spec.name, svc.pid);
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
                if !beat.last_error.is_empty() {
                    svc.last_error = beat.last_error.as_str().to_string();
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
                    .is_some_and(|b| b.state == ServiceState::Ready as u32)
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
                if let Err(e) = remove_dead_nodes(&self.config, Some(&self.services[i].spec.name)) {
                    eprintln!(
                        "orchestrator: warning: cleaning {}: {e}",
                        self.services[i].spec.name
                    );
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
        svc.last_error = why.clone();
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
        let restart = &svc.spec.restart;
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
            svc.last_error = format!(
                "{why}; gave up after {} restarts in a row",
                restart.max_restarts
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
                    let alive = nodes.iter().any(|n| {
                        n.alive && n.name == svc.spec.name && n.pid == Some(svc.pid as i32)
                    });
                    if !alive {
                        svc.last_error = "process runs but its iceoryx2 node is gone".into();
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
        for (slot, svc) in status.services.iter_mut().zip(&self.services) {
            let beat = svc.last_beat.unwrap_or_default();
            *slot = ServiceStatus {
                pid: svc.pid,
                state: svc.state as u32,
                started_ns: if svc.pid > 0 { svc.started_ns } else { 0 },
                restarts: svc.restarts,
                critical: svc.spec.critical as u32,
                loop_rate_hz: beat.loop_rate_hz,
                latency_p50_ns: beat.latency_p50_ns,
                latency_p99_ns: beat.latency_p99_ns,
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
                    svc.spec.name,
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

/// Prefixes each line a service prints with its name, so the orchestrator's terminal reads as
/// one log of the station.
fn forward_output(name: &str, child: &mut Child) {
    fn pump(name: String, reader: impl std::io::Read + Send + 'static, to_stderr: bool) {
        std::thread::spawn(move || {
            for line in BufReader::new(reader).lines().map_while(Result::ok) {
                if to_stderr {
                    eprintln!("[{name}] {line}");
                } else {
                    println!("[{name}] {line}");
                }
            }
        });
    }
    if let Some(out) = child.stdout.take() {
        pump(name.to_string(), out, false);
    }
    if let Some(err) = child.stderr.take() {
        pump(name.to_string(), err, true);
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
