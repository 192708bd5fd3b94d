//! The recorder on the service lifecycle: every 5 ms it drains every tap into the open episode
//! (if any), handles the episode events that came, writes the open chunk out when its flush
//! interval has passed, watches the disk, and publishes its status at 10 Hz and after each event.
//!
//! A fixed 5 ms drain rather than a wait on every topic's event: the recorder reads about fifteen
//! topics, over 2 kHz together, and a wake-up per sample would re-arm every listener at each one.
//! The fastest topics (1 kHz states) queue 1024 samples for the recorder (a deep subscriber): a
//! second; the cameras 8 frames: half a second at 15 Hz. A recorder stalled for less loses nothing.

use crate::RecorderError;
use crate::episode::{ClockAnchor, EpisodeFile};
use crate::jpeg::JpegWorker;
use crate::taps::{FrameTap, Observed, Tap, TypedTap};
use episode_store::{EpisodeMeta, FileStatus, Label, Store, StoreError};
use station_config::{Graph, RecorderSpec, Station};
use station_ipc::{Ipc, Publisher, Subscriber};
use station_msgs::roles::{self, Role, TopicId};
use station_msgs::{
    EpisodeEvent, EpisodeEventKind, EpisodeEventOutcome, EpisodeKind, RecorderStatus,
    StagedFailure, monotonic_ns,
};
use station_rt::PeriodicTimer;
use station_service::{Health, Lifecycle};
use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

const DRAIN_PERIOD: Duration = Duration::from_millis(5);
const STATUS_EVERY: Duration = Duration::from_millis(100);
const DISK_CHECK_EVERY: Duration = Duration::from_secs(1);
/// Event `(stamp_ns, seq)`s remembered, so a client's resend is handled once.
const EVENTS_REMEMBERED: usize = 16;

/// Free bytes for an unprivileged writer on the file system of `dir`.
pub fn disk_free_bytes(dir: &Path) -> Option<u64> {
    let s = nix::sys::statvfs::statvfs(dir).ok()?;
    Some(s.blocks_available() as u64 * s.fragment_size() as u64)
}

/// The topics of `station` the recorder reads: those of its role that some service of the station
/// publishes, and those clients outside the station file send (requests, episode events).
pub fn recorded_topics(station: &Station) -> Vec<TopicId> {
    let graph = Graph::of(station);
    let published: BTreeSet<TopicId> = graph
        .nodes
        .iter()
        .flat_map(|n| n.publishes.iter().map(|t| t.id))
        .collect();
    roles::RECORDER
        .subscribes
        .iter()
        .map(|p| p.topic)
        .filter(|t| {
            published.contains(t) || matches!(t, TopicId::ExecutorRequest | TopicId::EpisodeEvent)
        })
        .collect()
}

/// What makes an episode's metadata beside its events.
struct EpisodeDefaults {
    station: String,
    scene: Option<String>,
    sim_seed: Option<u64>,
    task_config: Option<episode_store::TaskConfigRecord>,
    task: String,
    operator: String,
}

pub struct Recorder {
    store: Store,
    spec: RecorderSpec,
    defaults: EpisodeDefaults,
    taps: Vec<Box<dyn Tap>>,
    jpeg: Option<JpegWorker>,
    events: Subscriber<EpisodeEvent>,
    status_pub: Publisher<RecorderStatus>,
    status: RecorderStatus,
    timer: PeriodicTimer,
    episode: Option<EpisodeFile>,
    /// The episode recording or last recorded, for labels after a stop.
    last_episode: Option<u32>,
    observed: Observed,
    handled: [(u64, u64); EVENTS_REMEMBERED],
    handled_next: usize,
    lost_total: u64,
    disk_free: Option<u64>,
    disk_checked: Instant,
    status_sent: Instant,
}

impl Recorder {
    /// Opens the folder (marking episodes a dead recorder left `interrupted`) and every tap.
    pub fn configure(
        ipc: &Ipc,
        station: &Station,
        spec: &RecorderSpec,
    ) -> Result<Self, RecorderError> {
        let store = Store::open(&spec.dir)?;
        for index in store.recover_interrupted()? {
            eprintln!(
                "recorder: episode {index} in {} was cut short by a stop of the recorder; marked \
                 interrupted (readable up to its last flushed chunk)",
                spec.dir.display()
            );
        }
        let last_episode = store.indexes()?.last().copied();
        let jpeg = if spec.jpeg_cameras.is_empty() {
            None
        } else {
            Some(
                JpegWorker::start(spec.jpeg_quality).map_err(|e| RecorderError::Write {
                    path: spec.dir.clone(),
                    message: format!("cannot start the JPEG worker: {e}"),
                })?,
            )
        };
        let mut taps: Vec<Box<dyn Tap>> = Vec::new();
        for topic in recorded_topics(station) {
            use station_msgs as m;
            let tap: Box<dyn Tap> = match topic {
                TopicId::ArmState => Box::new(TypedTap::open(ipc, &m::arm_state(), true)?),
                TopicId::ArmTarget => Box::new(TypedTap::open(ipc, &m::arm_target(), true)?),
                TopicId::HandState => Box::new(TypedTap::open(ipc, &m::hand_state(), true)?),
                TopicId::HandTarget => Box::new(TypedTap::open(ipc, &m::hand_target(), true)?),
                TopicId::TeleopCommand => {
                    Box::new(TypedTap::open(ipc, &m::teleop_command(), true)?)
                }
                TopicId::PolicyRequest => {
                    Box::new(TypedTap::open(ipc, &m::policy_request(), true)?)
                }
                TopicId::PolicyChunk => Box::new(TypedTap::open(ipc, &m::policy_chunk(), true)?),
                TopicId::ExecutorControl => {
                    Box::new(TypedTap::open(ipc, &m::executor_control(), true)?)
                }
                TopicId::ExecutorStatus => {
                    Box::new(TypedTap::open(ipc, &m::executor_status(), true)?)
                }
                TopicId::ExecutorRequest => {
                    Box::new(TypedTap::open(ipc, &m::executor_request(), false)?)
                }
                TopicId::SimWorldState => {
                    Box::new(TypedTap::open(ipc, &m::sim_world_state(), true)?)
                }
                TopicId::SimTaskOutcome => {
                    Box::new(TypedTap::open(ipc, &m::sim_task_outcome(), true)?)
                }
                TopicId::CameraFrame => {
                    for (_, camera) in station.cameras() {
                        let lane = match &jpeg {
                            Some(w) if spec.jpeg_cameras.contains(&camera.name) => Some(w.lane()),
                            _ => None,
                        };
                        taps.push(Box::new(FrameTap::open(
                            ipc,
                            &camera.name,
                            camera.max_readers,
                            lane,
                        )?));
                    }
                    continue;
                }
                // Handled by the recorder itself (and written into the episode there).
                TopicId::EpisodeEvent => continue,
                other => unreachable!("the recorder's role table has no {other:?}"),
            };
            taps.push(tap);
        }
        let sim = station.services.iter().find(|s| s.role == Role::Sim);
        let sim_seed = sim.and_then(|s| s.sim.as_ref()).map(|t| t.seed);
        // Drawn once: the sim keeps its scene and seed for the station's run.
        let task_config = match (station.scene, sim_seed) {
            (Some(scene), Some(seed)) => match crate::task_config::of_sim(scene, seed) {
                Ok(c) => Some(c),
                Err(e) => {
                    eprintln!(
                        "recorder: cannot draw the task config of scene {} seed {seed}: {e}; episodes go without it",
                        scene.name()
                    );
                    None
                }
            },
            _ => None,
        };
        Ok(Self {
            defaults: EpisodeDefaults {
                station: station.name.clone(),
                scene: station.scene.map(|s| s.name().to_string()),
                sim_seed,
                task_config,
                task: spec.task.clone(),
                operator: spec.operator.clone(),
            },
            store,
            spec: spec.clone(),
            taps,
            jpeg,
            events: ipc.subscriber(&station_msgs::episode_event())?,
            status_pub: ipc.publisher(&station_msgs::recorder_status())?,
            status: RecorderStatus {
                episode_index: last_episode.unwrap_or(0),
                ..Default::default()
            },
            timer: PeriodicTimer::new(DRAIN_PERIOD),
            episode: None,
            last_episode,
            observed: Observed::default(),
            handled: [(0, 0); EVENTS_REMEMBERED],
            handled_next: 0,
            lost_total: 0,
            disk_free: None,
            disk_checked: Instant::now() - DISK_CHECK_EVERY,
            status_sent: Instant::now() - STATUS_EVERY,
        })
    }

    /// The topics tapped (frames one per camera).
    pub fn topics(&self) -> Vec<&str> {
        self.taps.iter().map(|t| t.topic()).collect()
    }

    fn drain(&mut self, health: &mut Health) -> Result<(), RecorderError> {
        for tap in &mut self.taps {
            match tap.drain(&mut self.episode, &mut self.observed) {
                Ok((_, 0)) => {}
                Ok((_, lost)) => {
                    self.lost_total += lost;
                    health.error_fmt(format_args!(
                        "lost {lost} samples of {} (a queue overflowed before the recorder read it)",
                        tap.topic()
                    ));
                }
                Err(e) => {
                    // The file cannot take more: end the episode, loudly, keeping what it has.
                    health.error_fmt(format_args!("{e}"));
                    self.end_episode(health, Some("a write failed"), false);
                    return Ok(());
                }
            }
        }
        self.write_encoded(health, false);
        health.set_samples_lost(self.lost_total);
        Ok(())
    }

    /// Writes the frames the JPEG worker has done into the episode they were taken for; with
    /// `settle`, waits for every frame in flight first (an episode ends with all its frames).
    fn write_encoded(&mut self, health: &mut Health, settle: bool) {
        let Some(worker) = &self.jpeg else { return };
        loop {
            let job = if settle {
                worker.wait_done(Duration::from_secs(2))
            } else {
                worker.try_done()
            };
            let Some(job) = job else { break };
            match (&mut self.episode, &job.error) {
                (Some(ep), None) if ep.meta().index == job.episode => {
                    if let Err(e) = ep.write_jpeg(
                        &job.topic,
                        &job.header,
                        &job.jpeg,
                        job.received_ns,
                        &job.camera,
                    ) {
                        health.error_fmt(format_args!("{e}"));
                        ep.count_lost(&job.topic, 1);
                        self.lost_total += 1;
                    }
                }
                (Some(ep), Some(e)) => {
                    health.error_fmt(format_args!("{}: cannot encode a JPEG: {e}", job.topic));
                    ep.count_lost(&job.topic, 1);
                    self.lost_total += 1;
                }
                // Its episode ended without waiting for it (a failed write): nothing to add to.
                _ => {}
            }
            worker.recycle(job);
        }
    }

    /// Finishes the open episode (if any); `reason` is why, when not a stop event; `discarded`
    /// marks it so.
    fn end_episode(&mut self, health: &mut Health, reason: Option<&str>, discarded: bool) {
        if self.episode.is_none() {
            return;
        }
        self.write_encoded(health, true);
        let Some(mut episode) = self.episode.take() else {
            return;
        };
        episode.meta_mut().discarded |= discarded;
        episode.meta_mut().policy_id = self.observed.policy_id.take();
        episode.meta_mut().chunk_latency = self.observed.take_latency();
        // The sim's judgement as the episode ended (one measured during it: cleared at start).
        episode.meta_mut().sim_outcome = self
            .observed
            .task_outcome
            .take()
            .map(|o| outcome_record(&o));
        self.observed.tracing = false;
        let index = episode.meta().index;
        match episode.finish(&self.store, reason) {
            Ok(meta) => eprintln!(
                "recorder: episode {index} ended ({}): {} messages, {} lost, {} bytes",
                reason.unwrap_or("stopped"),
                meta.messages.values().sum::<u64>(),
                meta.total_lost(),
                meta.bytes
            ),
            Err(e) => {
                // The file stays readable up to its last flushed chunk.
                health.error_fmt(format_args!("episode {index}: cannot finish: {e}"));
                if let Ok(mut meta) = self.store.load(index) {
                    meta.status = FileStatus::Interrupted;
                    meta.end_reason = Some(format!("could not be finished: {e}"));
                    let _ = self.store.save(&meta);
                }
            }
        }
        self.last_episode = Some(index);
    }

    fn start_episode(&mut self, health: &mut Health, event: &EpisodeEvent) -> EpisodeEventOutcome {
        self.observed.task_outcome = None;
        let (Some(kind), Some(failure)) = (
            EpisodeKind::from_code(event.episode_kind),
            StagedFailure::from_code(event.staged_failure),
        ) else {
            return EpisodeEventOutcome::UnknownCode;
        };
        self.end_episode(health, Some("a new episode started"), false);
        if self.disk_is_full(true) {
            health.error("episode not started: the disk is almost full");
            return EpisodeEventOutcome::DiskFull;
        }
        let index = match self.store.next_index() {
            Ok(i) => i,
            Err(e) => {
                health.error_fmt(format_args!("episode not started: {e}"));
                return EpisodeEventOutcome::CannotWrite;
            }
        };
        let anchor = ClockAnchor::now();
        let pick = |given: &str, default: &str| {
            if given.is_empty() {
                default.to_string()
            } else {
                given.to_string()
            }
        };
        let d = &self.defaults;
        let task = pick(event.task.as_str(), &d.task);
        let meta = EpisodeMeta {
            scene: d.scene.clone(),
            sim_seed: d.sim_seed,
            task_config: d.task_config.clone(),
            task_note: event.note.as_str().to_string(),
            operator: pick(event.operator.as_str(), &d.operator),
            kind: kind.label().to_string(),
            staged_failure: (failure != StagedFailure::None).then(|| failure.label().to_string()),
            // The store's name of the file (`mcap_path`) and the metadata's are one: `stem`.
            ..EpisodeMeta::recording(
                index,
                &d.station,
                &task,
                anchor.unix_ns,
                anchor.monotonic_ns,
            )
        };
        match EpisodeFile::create(
            &self.store,
            meta,
            self.spec.compression,
            self.spec.flush,
            anchor,
        ) {
            Ok(episode) => {
                eprintln!(
                    "recorder: episode {index} recording to {}",
                    episode.path().display()
                );
                self.observed.policy_id = None;
                self.observed.chunks.clear();
                self.observed.tracing = true;
                self.episode = Some(episode);
                self.last_episode = Some(index);
                EpisodeEventOutcome::Taken
            }
            Err(e) => {
                health.error_fmt(format_args!("episode {index} not started: {e}"));
                EpisodeEventOutcome::CannotWrite
            }
        }
    }

    /// Labels the episode recording, or else the last one.
    fn label(&mut self, health: &mut Health, label: Label, note: &str) -> EpisodeEventOutcome {
        if let Some(ep) = &mut self.episode {
            ep.meta_mut().label = label;
            ep.meta_mut().label_note = note.to_string();
            return EpisodeEventOutcome::Taken;
        }
        self.amend_last(health, "label", |m| {
            m.label = label;
            m.label_note = note.to_string();
        })
    }

    /// Changes the metadata of the last episode recorded (none is recording).
    fn amend_last(
        &mut self,
        health: &mut Health,
        what: &str,
        change: impl FnOnce(&mut EpisodeMeta),
    ) -> EpisodeEventOutcome {
        let Some(index) = self.last_episode else {
            return EpisodeEventOutcome::NoEpisode;
        };
        let result = self.store.load(index).and_then(|mut meta| {
            change(&mut meta);
            self.store.save(&meta)
        });
        match result {
            Ok(()) => EpisodeEventOutcome::Taken,
            Err(StoreError::NoEpisode { .. }) => EpisodeEventOutcome::NoEpisode,
            Err(e) => {
                health.error_fmt(format_args!("episode {index}: cannot {what}: {e}"));
                EpisodeEventOutcome::CannotWrite
            }
        }
    }

    fn handle(&mut self, health: &mut Health, event: &EpisodeEvent) -> EpisodeEventOutcome {
        let received_ns = monotonic_ns();
        if let Some(ep) = &mut self.episode
            && let Err(e) = ep.write_json(
                station_msgs::episode_event().name(),
                event.seq,
                received_ns,
                event.stamp_ns,
                event,
            )
        {
            health.error_fmt(format_args!("{e}"));
        }
        let outcome = match EpisodeEventKind::from_code(event.kind) {
            None => EpisodeEventOutcome::UnknownCode,
            Some(EpisodeEventKind::Start) => self.start_episode(health, event),
            Some(EpisodeEventKind::Stop) if self.episode.is_some() => {
                self.end_episode(health, None, false);
                EpisodeEventOutcome::Taken
            }
            Some(EpisodeEventKind::Discard) if self.episode.is_some() => {
                self.end_episode(health, Some("discarded by the operator"), true);
                EpisodeEventOutcome::Taken
            }
            Some(EpisodeEventKind::Discard) => {
                self.amend_last(health, "discard", |m| m.discarded = true)
            }
            Some(EpisodeEventKind::Stop) => EpisodeEventOutcome::NoEpisode,
            Some(EpisodeEventKind::Success) => {
                self.label(health, Label::Success, event.note.as_str())
            }
            Some(EpisodeEventKind::Failure) => {
                self.label(health, Label::Failure, event.note.as_str())
            }
        };
        if outcome != EpisodeEventOutcome::Taken {
            health.error_fmt(format_args!(
                "episode event {}: {}",
                EpisodeEventKind::from_code(event.kind).map_or("?", |k| k.label()),
                outcome.label()
            ));
        }
        outcome
    }

    fn take_events(&mut self, health: &mut Health) -> Result<bool, RecorderError> {
        let mut any = false;
        while let Some(sample) = self.events.receive()? {
            let event = *sample.payload();
            let key = (event.stamp_ns, event.seq);
            if self.handled.contains(&key) {
                continue;
            }
            self.handled[self.handled_next] = key;
            self.handled_next = (self.handled_next + 1) % EVENTS_REMEMBERED;
            let outcome = self.handle(health, &event);
            self.status.event_stamp_ns = event.stamp_ns;
            self.status.event_seq = event.seq;
            self.status.event_outcome = outcome.code();
            any = true;
        }
        Ok(any)
    }

    /// True when the disk has less free space than the guard allows (checked once a second, or
    /// now with `now`).
    fn disk_is_full(&mut self, now: bool) -> bool {
        if now || self.disk_checked.elapsed() >= DISK_CHECK_EVERY {
            self.disk_free = disk_free_bytes(self.store.dir());
            self.disk_checked = Instant::now();
        }
        self.disk_free.is_some_and(|f| f < self.spec.min_free_bytes)
    }

    fn publish_status(&mut self) {
        let s = &mut self.status;
        s.seq += 1;
        s.stamp_ns = monotonic_ns();
        s.recording = self.episode.is_some() as u32;
        s.disk_free_bytes = self.disk_free.unwrap_or(0);
        match &self.episode {
            Some(ep) => {
                s.episode_index = ep.meta().index;
                s.messages = ep.messages();
                s.bytes = ep.bytes();
                s.samples_lost = ep.lost();
                s.file.set(&ep.path().display().to_string());
            }
            None => {
                s.episode_index = self.last_episode.unwrap_or(0);
            }
        }
        let _ = self.status_pub.send(s);
        self.status_sent = Instant::now();
    }
}

impl Lifecycle for Recorder {
    type Error = RecorderError;

    fn target_rate_hz(&self) -> f64 {
        1e9 / DRAIN_PERIOD.as_nanos() as f64
    }

    fn activate(&mut self, _health: &mut Health) -> Result<(), RecorderError> {
        self.timer = PeriodicTimer::new(DRAIN_PERIOD);
        self.disk_is_full(true);
        self.publish_status();
        Ok(())
    }

    fn process(&mut self, health: &mut Health) -> Result<(), RecorderError> {
        let tick = self.timer.wait();
        if tick.interrupted {
            return Ok(());
        }
        let started = monotonic_ns();
        self.drain(health)?;
        let events = self.take_events(health)?;
        if let Some(ep) = &mut self.episode
            && let Err(e) = ep.flush_due()
        {
            health.error_fmt(format_args!("{e}"));
            self.end_episode(health, Some("a write failed"), false);
        }
        if self.episode.is_some() && self.disk_is_full(false) {
            health.error_fmt(format_args!(
                "the disk of {} has less than {} MiB free: episode ended",
                self.store.dir().display(),
                self.spec.min_free_bytes / (1024 * 1024)
            ));
            self.end_episode(health, Some("the disk is almost full"), false);
        }
        if events || self.status_sent.elapsed() >= STATUS_EVERY {
            self.publish_status();
        }
        let done = monotonic_ns();
        health.record_iteration(done - started, tick.lateness_ns);
        health.record_deadline_misses(tick.skipped);
        health.set_publish_failures(self.status_pub.failures());
        health.tick(done);
        Ok(())
    }

    /// A stop of the recorder ends the open episode cleanly.
    fn deactivate(&mut self, health: &mut Health) -> Result<(), RecorderError> {
        self.drain(health)?;
        self.end_episode(health, Some("the recorder stopped"), false);
        self.publish_status();
        Ok(())
    }
}

/// The sim's judgement in the words of the episode's metadata.
fn outcome_record(o: &station_msgs::SimTaskOutcome) -> episode_store::SimOutcomeRecord {
    use station_msgs::{TaskFailure, TaskVerdict};
    let label = |code, name: Option<&'static str>| {
        name.map_or(format!("unknown code {code}"), str::to_string)
    };
    episode_store::SimOutcomeRecord {
        verdict: label(
            o.verdict,
            TaskVerdict::from_code(o.verdict).map(|v| v.label()),
        ),
        failure: (o.failure != TaskFailure::None as u32).then(|| {
            label(
                o.failure,
                TaskFailure::from_code(o.failure).map(|f| f.label()),
            )
        }),
        sim_step: o.seq,
        object_pos_m: o.object_pos_m,
        max_lift_m: o.max_lift_m,
        impact_speed_m_s: o.impact_speed_m_s,
    }
}
