//! `orchestrator up`: the supervision loop, and the supervision of each service's process.
//!
//! Every service moves through `Pending -> Starting -> Ready`, and on loss through `Backoff`
//! (a restart is scheduled) or `Failed` (policy says no, or the restart cap is reached). A service
//! is launched once all its dependencies are `Ready`, so the start order follows the file's
//! dependency graph and every service is watched from the moment it exists.
//!
//! A service with a `[service.policy]` table runs as instance N (`--checkpoint <dir> --instance
//! <N>`, node and heartbeat `service#N`, see [`station_service::process_name`]); a restart keeps its
//! checkpoint and instance. `orchestrator swap` starts instance N+1 beside it; the swap is a state
//! machine ticked from the supervision loop (see [`crate::swap::machine`]), so supervision never
//! waits on it.
//!
//! The rest of `up` lives beside this file: [`crate::process`] (spawning a process, its output),
//! [`crate::cleanup`] (what dead processes leave), [`crate::report`] (the station table it
//! publishes).

use crate::cleanup::{finish_clean, prepare_clean_slate};
use crate::process::{StderrTail, describe_exit, spawn_process};
use crate::swap::machine::Swap;
use crate::{ORCHESTRATOR_NODE, human_ns, ipc_settings, load_station};
use anyhow::{Context, bail};
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_config::{RestartPolicy, ServiceSpec, Station};
use station_ipc::resources::remove_dead_nodes;
use station_ipc::{Ipc, Publisher, Subscriber, shutdown};
use station_msgs::{
    ExecutorControl, Heartbeat, MAX_SERVICES, OrchestratorStatus, ServiceState, SupervisedState,
    SwapProgress, SwapRequest, monotonic_ns,
};
use station_service::process_name;
use std::path::{Path, PathBuf};
use std::process::Child;
use std::time::{Duration, Instant};

const LOOP_PERIOD: Duration = Duration::from_millis(10);
const STATUS_PERIOD: Duration = Duration::from_millis(200);
const RESOURCE_PERIOD: Duration = Duration::from_millis(500);
/// A service that ran this long without failing starts its backoff from the beginning again.
const STABLE_AFTER: Duration = Duration::from_secs(10);

pub(crate) struct Supervised {
    pub(crate) spec: ServiceSpec,
    pub(crate) state: SupervisedState,
    pub(crate) child: Option<Child>,
    pub(crate) pid: u32,
    /// Which instance the process is (1 unless a swap replaced it); kept across restarts.
    pub(crate) instance: u64,
    /// A policy service's current checkpoint; kept across restarts.
    pub(crate) checkpoint: Option<PathBuf>,
    /// The process's last lines on stderr, to say why it died.
    pub(crate) stderr_tail: StderrTail,
    pub(crate) started: Option<Instant>,
    pub(crate) started_ns: u64,
    /// Restarts so far (shown in status).
    pub(crate) restarts: u32,
    /// Failures in a row without a stable run: the exponent of the backoff and what the cap counts.
    pub(crate) consecutive_failures: u32,
    pub(crate) restart_at: Option<Instant>,
    /// Ready at least once: a critical service failing before that fails the start.
    pub(crate) was_ready: bool,
    pub(crate) heartbeat: Subscriber<Heartbeat>,
    pub(crate) last_beat: Option<Heartbeat>,
    pub(crate) last_beat_at: Option<Instant>,
    pub(crate) last_error: String,
    /// When `last_error` happened (as the orchestrator saw it): status shows its age.
    pub(crate) last_error_at: Option<Instant>,
    pub(crate) shm_mapped_bytes: u64,
}

impl Supervised {
    pub(crate) fn set_error(&mut self, text: String, at: Instant) {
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

pub fn up(station_path: &Path, overlay: Option<&Path>) -> anyhow::Result<()> {
    let station = load_station(station_path, overlay)?;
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
    // The one writer of executor control (max publishers 1).
    let control_pub = match policy {
        Some(_) => Some(
            ipc.publisher(&station_msgs::executor_control())
                .with_context(|| {
                    format!(
                        "station {}: cannot be the one writer of executor control",
                        station.path.display()
                    )
                })?,
        ),
        None => None,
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
        control: ExecutorControl::default(),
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
        swap_requests,
        swap_progress,
        ..
    } = sup;
    drop((status_pub, control_pub, swap_requests, swap_progress));
    drop(services);
    drop(ipc);
    finish_clean(&station, &config);
    match exit {
        Exit::Requested => Ok(()),
        Exit::CriticalLost(why) => bail!("station stopped (safe state): {why}"),
        Exit::StartupFailed(why) => bail!("station did not start: {why}"),
    }
}

pub(crate) struct Supervisor<'a> {
    pub(crate) ipc: &'a Ipc,
    pub(crate) station: Station,
    pub(crate) config: station_ipc::iceoryx2::config::Config,
    pub(crate) services: Vec<Supervised>,
    pub(crate) status_pub: Publisher<OrchestratorStatus>,
    /// Indices in the order they were first launched: stopping goes the other way.
    pub(crate) launch_order: Vec<usize>,
    pub(crate) started_ns: u64,
    pub(crate) status_seq: u64,
    pub(crate) shm_total: u64,
    /// Index of the station's policy service (the one with a `[service.policy]` table).
    pub(crate) policy: Option<usize>,
    pub(crate) control_pub: Option<Publisher<ExecutorControl>>,
    /// The last control sent. iceoryx2 hands its history to a subscriber that connected since
    /// only when the publisher next sends, so it is sent again with the status (a restarted
    /// executor learns the live instance so). Modes are the executor's own business.
    pub(crate) control: ExecutorControl,
    /// The instance the executor is told to play.
    pub(crate) live_instance: u64,
    /// Highest instance number handed out: a new one is never reused, so a late chunk of a
    /// failed candidate cannot be taken for a later one's.
    pub(crate) highest_instance: u64,
    pub(crate) swap: Option<Swap>,
    pub(crate) swap_requests: Subscriber<SwapRequest>,
    pub(crate) swap_progress: Publisher<SwapProgress>,
    pub(crate) progress_seq: u64,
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
            self.station.overlay.as_deref(),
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
        // A critical service the station cannot run without fails the start; any other goes
        // through its restart policy even before its first ready (a camera not plugged in yet
        // must not keep the arm and the hand from coming up; its dependents wait for it).
        if !svc.was_ready && svc.spec.critical {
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

/// `initial * 2^failures`, capped.
fn backoff(initial: Duration, max: Duration, failures: u32) -> Duration {
    initial
        .saturating_mul(1u32.checked_shl(failures.min(31)).unwrap_or(u32::MAX))
        .min(max)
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
