//! The hot swap (docs/architecture.md section 5) as `up` runs it: a state machine, one step per turn of the
//! supervision loop, so supervision never waits on it. `Starting -> [Shadow ->] Switching ->
//! StoppingOld`, or, on any failure before the executor played the new instance, the candidate is
//! stopped and the old one stays live.
//!
//! The orchestrator is the one writer of `executor/control`: it tells the executor which
//! instance is live, and re-sends that so a restarted executor learns it too.

use super::{ShadowPairs, check_checkpoint};
use crate::human_ns;
use crate::process::{STDERR_GRACE, StderrTail, describe_exit, reap, spawn_process};
use crate::supervisor::Supervisor;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_ipc::Subscriber;
use station_msgs::{
    ActionChunk, ExecutorControl, ExecutorMode, ExecutorStatus, Heartbeat, ServiceState,
    SupervisedState, SwapOutcome, SwapPhase, SwapProgress, SwapRequest, monotonic_ns,
};
use station_service::process_name;
use std::path::PathBuf;
use std::process::Child;
use std::time::{Duration, Instant};

/// A hot swap in progress: `Starting -> [Shadow ->] Switching -> StoppingOld`, or, on any failure
/// before the executor played the new instance, the candidate is stopped and the old one stays.
pub(crate) struct Swap {
    pub(crate) request_id: u64,
    /// The service being swapped (index into `services`).
    pub(crate) service: usize,
    pub(crate) checkpoint: PathBuf,
    pub(crate) instance: u64,
    /// The instance that was live when the swap began (restored if the switch fails).
    pub(crate) old_instance: u64,
    pub(crate) child: Option<Child>,
    pub(crate) pid: u32,
    /// How and when the candidate exited, while its last stderr lines come in.
    pub(crate) exited: Option<(String, Instant)>,
    pub(crate) stderr_tail: StderrTail,
    pub(crate) heartbeat: Option<Subscriber<Heartbeat>>,
    pub(crate) last_beat: Option<Heartbeat>,
    pub(crate) last_beat_at: Option<Instant>,
    pub(crate) phase: SwapPhase,
    /// Limit of each wait (ready, shadow, switch).
    pub(crate) timeout: Duration,
    pub(crate) phase_started: Instant,
    pub(crate) spawned_at: Instant,
    pub(crate) shadow_wanted: u32,
    pub(crate) chunks: Option<Subscriber<ActionChunk>>,
    pub(crate) pairs: ShadowPairs,
    pub(crate) executor: Option<Subscriber<ExecutorStatus>>,
    /// Processes told to stop (the old instance, or a failed candidate) and when to SIGKILL them.
    pub(crate) stopping: Vec<(String, Child, Instant)>,
    /// Set once the swap's result is known; sent when `stopping` is empty.
    pub(crate) outcome: Option<(SwapOutcome, String)>,
}

impl Supervisor<'_> {
    /// Tells the executor which instance to play (history 1: a restarted executor learns it too).
    pub(crate) fn publish_live_instance(&mut self) {
        self.control = ExecutorControl {
            seq: self.control.seq + 1,
            stamp_ns: monotonic_ns(),
            mode: ExecutorControl::KEEP_MODE,
            live_policy_instance: self.live_instance,
            ..Default::default()
        };
        self.resend_control();
    }

    /// Sends the last control again, unchanged (same seq and stamp: not a new command).
    pub(crate) fn resend_control(&self) {
        let Some(publisher) = &self.control_pub else {
            return;
        };
        if let Err(e) = publisher.send(&self.control) {
            eprintln!("orchestrator: warning: executor control not published: {e}");
        }
    }

    pub(crate) fn set_live_instance(&mut self, instance: u64) {
        if instance != self.live_instance {
            self.live_instance = instance;
            self.publish_live_instance();
        }
    }

    /// One line for the client that asked, and the same in the orchestrator's log.
    pub(crate) fn progress(&mut self, request_id: u64, outcome: SwapOutcome, text: &str) {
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

    pub(crate) fn take_swap_requests(&mut self) {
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
    pub(crate) fn begin_swap(&mut self, request: &SwapRequest) -> Result<(), String> {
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
            self.station.overlay.as_deref(),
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

    pub(crate) fn tick_swap(&mut self, now: Instant) {
        let Some(mut swap) = self.swap.take() else {
            return;
        };
        if self.step_swap(&mut swap, now) {
            self.swap = Some(swap);
        }
    }

    /// Advances the swap by what happened since the last look; false once it is over.
    pub(crate) fn step_swap(&mut self, swap: &mut Swap, now: Instant) -> bool {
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
    pub(crate) fn switch_to(&mut self, swap: &mut Swap, now: Instant) {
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
    pub(crate) fn take_over(&mut self, swap: &mut Swap, now: Instant) {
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
    pub(crate) fn fail_swap(&mut self, swap: &mut Swap, why: String, now: Instant) {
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
    pub(crate) fn abort_swap(&mut self, why: &str) {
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
}
