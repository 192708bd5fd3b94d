//! The action scheduler itself: pure, driven by the caller's clock (every call takes the time of
//! the current tick), so each rule can be tested without processes or sleeping.
//!
//! Policy mode plays each action of a chunk at `first_action_ns + i * action_period_ns`, made
//! absolute with the chunk's own base pose; actions whose time has passed when the chunk arrives
//! are dropped. A new chunk is blended with the chunks still playing over their overlap
//! (positions linearly, rotations by slerp, hand angles linearly). When nothing has an action for
//! the tick, the executor holds the last target and counts the tick as starved; before the first
//! chunk of a stint of policy mode it holds without counting (`waiting_first_chunk`).
//!
//! Targets set by hand ([`Scheduler::on_request`]) are a source of their own: the executor goes
//! to hold mode and holds the manual arm pose and hand angles until the mode changes.

use action_repr::{ReprError, decode_action_row, isometry_from_pose, pose_from_isometry};
use nalgebra::Isometry3;
use station_msgs::{
    ActionChunk, ArmState, ArmTarget, CHUNK_ACTIONS, ExecutorControl, ExecutorMode,
    ExecutorRequest, ExecutorStatus, HAND_ACTUATED, HandState, HandTarget, PolicyRequest,
    RequestKind, RequestOutcome, TeleopCommand,
};

/// Where a tick's target came from (its code is `ExecutorStatus::source`).
pub use station_msgs::ExecutorSource as Source;

/// Chunks kept for blending: the newest and the ones it (and its predecessors) still blend with.
pub const MAX_CHUNKS: usize = 4;

/// How a new chunk takes over from the chunks still playing, over the ticks where both have an
/// action (the overlap).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Blend {
    /// The new chunk replaces the old one from its first action on.
    None,
    /// The new chunk's weight ramps `(k + 1) / (n + 1)` over the `n` ticks of the overlap.
    Linear,
    /// The new chunk's weight is `1 - exp(-(k + 1) / tau)`, `tau` in actions.
    Exponential { tau_actions: f64 },
}

impl Blend {
    /// Weight of the new chunk at step `k` (0-based) of an overlap of `n` ticks; 1 past it.
    pub fn weight(self, k: usize, n: usize) -> f64 {
        if k >= n {
            return 1.0;
        }
        match self {
            Blend::None => 1.0,
            Blend::Linear => (k + 1) as f64 / (n + 1) as f64,
            Blend::Exponential { tau_actions } => 1.0 - (-((k + 1) as f64) / tau_actions).exp(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SchedulerConfig {
    /// The tick grid (15 Hz: 66.67 ms).
    pub period_ns: u64,
    /// The next chunk is requested once the action with this 1-based index of the newest chunk
    /// has been played.
    pub request_after: usize,
    pub blend: Blend,
    /// A request no chunk of the live instance answered within this time is sent again (a lost
    /// request, a policy that started late or restarted).
    pub starvation_ns: u64,
    /// A teleop command older than this is not followed: the executor holds.
    pub teleop_timeout_ns: u64,
    /// The mode until an `ExecutorControl` says otherwise.
    pub mode: ExecutorMode,
    /// The live policy instance until an `ExecutorControl` says otherwise.
    pub live_instance: u64,
}

impl Default for SchedulerConfig {
    fn default() -> Self {
        Self {
            period_ns: period_ns_of(15.0),
            request_after: 10,
            blend: Blend::Linear,
            starvation_ns: 1_000_000_000,
            teleop_timeout_ns: 200_000_000,
            mode: ExecutorMode::Hold,
            live_instance: 1,
        }
    }
}

/// The period of a rate, rounded to the nanosecond.
pub fn period_ns_of(rate_hz: f64) -> u64 {
    (1e9 / rate_hz).round() as u64
}

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("the tick period must be positive")]
    Period,
    #[error("request-after {0} is outside 1..={CHUNK_ACTIONS}")]
    RequestAfter(usize),
    #[error("blend tau {0} must be a positive number of actions")]
    Tau(f64),
    #[error("live policy instance 0 is reserved for \"keep\"")]
    Instance,
}

impl SchedulerConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.period_ns == 0 {
            return Err(ConfigError::Period);
        }
        if !(1..=CHUNK_ACTIONS).contains(&self.request_after) {
            return Err(ConfigError::RequestAfter(self.request_after));
        }
        if let Blend::Exponential { tau_actions } = self.blend
            && (tau_actions.is_nan() || tau_actions <= 0.0)
        {
            return Err(ConfigError::Tau(tau_actions));
        }
        if self.live_instance == ExecutorControl::KEEP_INSTANCE {
            return Err(ConfigError::Instance);
        }
        Ok(())
    }
}

/// Why a chunk of the live instance was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChunkRejection {
    ZeroPeriod,
    BasePose,
    Row { index: usize, error: ReprError },
}

/// What [`Scheduler::on_chunk`] did with a chunk.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ChunkOutcome {
    /// Taken; `dropped` actions had passed already.
    Taken {
        dropped: usize,
    },
    /// Another instance's chunk (a shadow, or a stopped one): ignored and counted.
    OtherInstance,
    /// Not in policy mode.
    NotPolicyMode,
    /// Starts before the newest chunk taken (a late answer to an older request).
    Stale,
    /// Every action's time had passed (all counted as dropped).
    AllPassed,
    Rejected(ChunkRejection),
}

/// Everything a tick publishes.
#[derive(Debug, Clone, Copy)]
pub struct TickOutput {
    /// `None` only before any target and any observed state.
    pub arm: Option<ArmTarget>,
    pub hand: Option<HandTarget>,
    pub request: Option<PolicyRequest>,
    pub status: ExecutorStatus,
    pub source: Source,
    /// True on the tick starvation begins (the heartbeat reports it once, not every tick).
    pub starvation_began: bool,
}

/// Counters beyond the ones `ExecutorStatus` carries.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub ticks: u64,
    pub chunks_stale: u64,
    pub chunks_rejected: u64,
    /// Control messages with an unknown mode code.
    pub controls_rejected: u64,
    pub teleop_rejected: u64,
    /// Requests refused (unknown code, bad target).
    pub requests_refused: u64,
    /// Requests seen again (a client resending one not yet answered): ignored.
    pub requests_repeated: u64,
}

/// Request ids remembered so that a resent request is handled once.
const RECENT_REQUESTS: usize = 8;

/// A chunk made absolute: one target per action.
#[derive(Clone)]
struct Playing {
    seq: u64,
    instance: u64,
    first_ns: u64,
    period_ns: u64,
    arm: [Isometry3<f64>; CHUNK_ACTIONS],
    hand: [[f64; HAND_ACTUATED]; CHUNK_ACTIONS],
    /// The first index played (earlier ones had passed).
    start_index: usize,
    /// Ticks this chunk shares with the chunk before it.
    overlap: usize,
    requested: bool,
}

impl Playing {
    /// The action for the tick at `t_ns`: the one whose timestamp is nearest (the chunk's grid is
    /// the executor's; the rounding only absorbs a grid that is a little off).
    fn index_at(&self, t_ns: u64) -> Option<usize> {
        let half = self.period_ns / 2;
        if t_ns + half < self.first_ns {
            return None;
        }
        let i = ((t_ns + half - self.first_ns) / self.period_ns) as usize;
        (self.start_index..CHUNK_ACTIONS).contains(&i).then_some(i)
    }

    fn time_of(&self, index: usize) -> u64 {
        self.first_ns + index as u64 * self.period_ns
    }

    fn last_ns(&self) -> u64 {
        self.time_of(CHUNK_ACTIONS - 1)
    }

    fn finished_by(&self, t_ns: u64) -> bool {
        t_ns > self.last_ns() + self.period_ns / 2
    }
}

/// Pose blend: positions linearly, rotations by slerp (shortest path).
pub fn blend_pose(a: &Isometry3<f64>, b: &Isometry3<f64>, w: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, w);
    let r = a
        .rotation
        .try_slerp(&b.rotation, w, 1e-12)
        .unwrap_or(if w < 0.5 { a.rotation } else { b.rotation });
    Isometry3::from_parts(t.into(), r)
}

fn blend_hand(a: &[f64; HAND_ACTUATED], b: &[f64; HAND_ACTUATED], w: f64) -> [f64; HAND_ACTUATED] {
    std::array::from_fn(|i| a[i] + (b[i] - a[i]) * w)
}

/// The scheduler. Feed it what arrives (`on_*`), then call [`Scheduler::tick`] once per grid
/// point with that point's time; it allocates nothing after [`Scheduler::new`].
pub struct Scheduler {
    config: SchedulerConfig,
    mode: ExecutorMode,
    mode_stamp_ns: u64,
    live_instance: u64,
    instance_stamp_ns: u64,
    chunks: Vec<Playing>,
    last_arm: Option<Isometry3<f64>>,
    last_hand: Option<[f64; HAND_ACTUATED]>,
    observed_arm: Option<Isometry3<f64>>,
    observed_hand: Option<[f64; HAND_ACTUATED]>,
    teleop: Option<TeleopCommand>,
    /// Targets set by hand, held in hold mode until the mode changes.
    manual_arm: Option<Isometry3<f64>>,
    manual_hand: Option<[f64; HAND_ACTUATED]>,
    recent_requests: [u64; RECENT_REQUESTS],
    recent_next: usize,
    /// A chunk was taken in this stint of policy mode (before it, holding is not starving).
    chunk_in_stint: bool,
    /// Time of the last request sent in this stint of policy mode.
    last_request_ns: Option<u64>,
    chunk_since_request: bool,
    starved: bool,
    status: ExecutorStatus,
    arm_seq: u64,
    hand_seq: u64,
    counters: Counters,
}

impl Scheduler {
    pub fn new(config: SchedulerConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            mode: config.mode,
            mode_stamp_ns: 0,
            live_instance: config.live_instance,
            instance_stamp_ns: 0,
            chunks: Vec::with_capacity(MAX_CHUNKS),
            last_arm: None,
            last_hand: None,
            observed_arm: None,
            observed_hand: None,
            teleop: None,
            manual_arm: None,
            manual_hand: None,
            recent_requests: [0; RECENT_REQUESTS],
            recent_next: 0,
            chunk_in_stint: false,
            last_request_ns: None,
            chunk_since_request: false,
            starved: false,
            status: ExecutorStatus::default(),
            arm_seq: 0,
            hand_seq: 0,
            counters: Counters::default(),
        })
    }

    pub fn config(&self) -> &SchedulerConfig {
        &self.config
    }

    pub fn mode(&self) -> ExecutorMode {
        self.mode
    }

    pub fn live_instance(&self) -> u64 {
        self.live_instance
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The status of the last tick.
    pub fn status(&self) -> &ExecutorStatus {
        &self.status
    }

    /// Applies a control message. Mode and live instance are separate settings (each with a
    /// keep-marker for the other): each takes the value of the newest message by `stamp_ns` that
    /// sets it, whatever order they arrive in. A mode request ([`Self::on_request`]) counts as a
    /// message of its stamp.
    pub fn on_control(&mut self, control: &ExecutorControl) {
        if control.mode != ExecutorControl::KEEP_MODE && control.stamp_ns >= self.mode_stamp_ns {
            match ExecutorMode::from_code(control.mode) {
                Some(mode) => {
                    self.mode_stamp_ns = control.stamp_ns;
                    self.set_mode(mode);
                }
                None => self.counters.controls_rejected += 1,
            }
        }
        if control.live_policy_instance != ExecutorControl::KEEP_INSTANCE
            && control.stamp_ns >= self.instance_stamp_ns
        {
            self.instance_stamp_ns = control.stamp_ns;
            // The chunks playing go on: the switch happens when the new instance's first chunk
            // arrives (the next chunk boundary).
            self.live_instance = control.live_policy_instance;
        }
    }

    /// Handles a request by hand; `None` when its id was handled already (a client resending it
    /// until it sees the answer) or is 0. The answer goes out in the status of the next tick.
    pub fn on_request(&mut self, request: &ExecutorRequest) -> Option<RequestOutcome> {
        let id = request.request_id;
        if id == 0 || self.recent_requests.contains(&id) {
            self.counters.requests_repeated += 1;
            return None;
        }
        self.recent_requests[self.recent_next] = id;
        self.recent_next = (self.recent_next + 1) % RECENT_REQUESTS;
        let outcome = match RequestKind::from_code(request.kind) {
            Some(RequestKind::Mode) => match ExecutorMode::from_code(request.mode) {
                Some(mode) => {
                    self.mode_stamp_ns = self.mode_stamp_ns.max(request.stamp_ns);
                    self.set_mode(mode);
                    RequestOutcome::Taken
                }
                None => RequestOutcome::UnknownCode,
            },
            Some(RequestKind::ArmPose) => match isometry_from_pose(&request.ee_target_in_base) {
                Ok(pose) => {
                    self.hold_by_hand(request.stamp_ns);
                    self.manual_arm = Some(pose);
                    RequestOutcome::Taken
                }
                Err(_) => RequestOutcome::BadTarget,
            },
            Some(RequestKind::HandPose) if request.hand_rad.iter().all(|q| q.is_finite()) => {
                self.hold_by_hand(request.stamp_ns);
                self.manual_hand = Some(request.hand_rad);
                RequestOutcome::Taken
            }
            Some(RequestKind::HandPose) => RequestOutcome::BadTarget,
            None => RequestOutcome::UnknownCode,
        };
        if outcome != RequestOutcome::Taken {
            self.counters.requests_refused += 1;
        }
        self.status.request_id = id;
        self.status.request_outcome = outcome as u32;
        Some(outcome)
    }

    /// A target set by hand: hold mode, from the stamp of the request on.
    fn hold_by_hand(&mut self, stamp_ns: u64) {
        self.mode_stamp_ns = self.mode_stamp_ns.max(stamp_ns);
        self.set_mode(ExecutorMode::Hold);
    }

    fn set_mode(&mut self, mode: ExecutorMode) {
        if mode == self.mode {
            return;
        }
        if self.mode == ExecutorMode::Policy || mode == ExecutorMode::Policy {
            // Chunks are relative to states of the past; a new stint of policy mode starts with a
            // fresh request.
            self.chunks.clear();
            self.last_request_ns = None;
            self.chunk_since_request = false;
            self.chunk_in_stint = false;
        }
        // Targets by hand are held in hold mode only; another mode's source takes over.
        self.manual_arm = None;
        self.manual_hand = None;
        self.mode = mode;
    }

    pub fn on_arm_state(&mut self, state: &ArmState) {
        if let Ok(pose) = isometry_from_pose(&state.ee_in_base) {
            self.observed_arm = Some(pose);
        }
    }

    pub fn on_hand_state(&mut self, state: &HandState) {
        self.observed_hand = Some(state.actuated_rad);
    }

    /// Keeps the newest teleop command by stamp.
    pub fn on_teleop(&mut self, command: &TeleopCommand) {
        if self.teleop.is_none_or(|t| command.stamp_ns >= t.stamp_ns) {
            self.teleop = Some(*command);
        }
    }

    /// Takes in a chunk that arrived before the tick at `now_ns` (the time of the tick about to be
    /// played): actions before it are dropped.
    pub fn on_chunk(&mut self, chunk: &ActionChunk, now_ns: u64) -> ChunkOutcome {
        self.status.chunks_received += 1;
        if chunk.policy_instance != self.live_instance {
            self.status.chunks_ignored += 1;
            return ChunkOutcome::OtherInstance;
        }
        if self.mode != ExecutorMode::Policy {
            return ChunkOutcome::NotPolicyMode;
        }
        let period = chunk.action_period_ns;
        if period == 0 {
            return self.reject(ChunkRejection::ZeroPeriod);
        }
        if let Some(newest) = self.chunks.last()
            && (chunk.first_action_ns < newest.first_ns
                || (chunk.first_action_ns == newest.first_ns
                    && chunk.policy_instance == newest.instance))
        {
            self.counters.chunks_stale += 1;
            return ChunkOutcome::Stale;
        }
        let half = period / 2;
        let start_index = if now_ns + half < chunk.first_action_ns {
            0
        } else {
            ((now_ns + half - chunk.first_action_ns) / period) as usize
        };
        if start_index >= CHUNK_ACTIONS {
            self.status.actions_dropped += CHUNK_ACTIONS as u64;
            return ChunkOutcome::AllPassed;
        }
        let Ok(base) = isometry_from_pose(&chunk.base_ee_in_base) else {
            return self.reject(ChunkRejection::BasePose);
        };
        let mut playing = Playing {
            seq: chunk.seq,
            instance: chunk.policy_instance,
            first_ns: chunk.first_action_ns,
            period_ns: period,
            arm: [Isometry3::identity(); CHUNK_ACTIONS],
            hand: [[0.0; HAND_ACTUATED]; CHUNK_ACTIONS],
            start_index,
            overlap: 0,
            requested: false,
        };
        for i in start_index..CHUNK_ACTIONS {
            match decode_action_row(&base, &chunk.actions[i]) {
                Ok((arm, hand)) => {
                    playing.arm[i] = arm;
                    playing.hand[i] = hand;
                }
                Err(error) => return self.reject(ChunkRejection::Row { index: i, error }),
            }
        }
        let start_ns = playing.time_of(start_index);
        if let Some(prev) = self.chunks.last() {
            let prev_end = prev.last_ns();
            if prev_end + half >= start_ns {
                playing.overlap = ((prev_end + half - start_ns) / period) as usize + 1;
            }
        }
        if self.chunks.len() == MAX_CHUNKS {
            self.chunks.remove(0);
        }
        self.chunks.push(playing);
        self.chunk_since_request = true;
        self.chunk_in_stint = true;
        self.status.actions_dropped += start_index as u64;
        ChunkOutcome::Taken {
            dropped: start_index,
        }
    }

    fn reject(&mut self, why: ChunkRejection) -> ChunkOutcome {
        self.counters.chunks_rejected += 1;
        ChunkOutcome::Rejected(why)
    }

    /// One tick of the grid at `t_ns`: what to command, whether to request a chunk, the status.
    pub fn tick(&mut self, t_ns: u64) -> TickOutput {
        self.counters.ticks += 1;
        let mut request = None;
        let mut target = None;
        let mut starved = false;
        let mut source = Source::Hold;
        let mut playing = (0u64, 0u64, 0u32);
        match self.mode {
            ExecutorMode::Policy => {
                let retry = self.last_request_ns.is_none_or(|sent| {
                    !self.chunk_since_request
                        && t_ns.saturating_sub(sent) >= self.config.starvation_ns
                });
                self.prune(t_ns);
                if let Some((arm, hand, newest)) = self.fold(t_ns) {
                    target = Some((arm, hand));
                    source = Source::Chunk;
                    self.status.actions_played += 1;
                    let is_newest = newest + 1 == self.chunks.len();
                    let chunk = &mut self.chunks[newest];
                    // `fold` only names a chunk that has an action now.
                    let index = chunk.index_at(t_ns).unwrap_or(0);
                    playing = (chunk.instance, chunk.seq, index as u32);
                    if is_newest && !chunk.requested && index + 1 >= self.config.request_after {
                        chunk.requested = true;
                        request = Some(self.request(t_ns));
                    }
                } else {
                    // Before the first chunk of the stint the hold is expected, not starvation.
                    starved = self.chunk_in_stint;
                }
                if request.is_none() && retry {
                    request = Some(self.request(t_ns));
                }
            }
            ExecutorMode::Teleop => match self.teleop {
                Some(cmd) if cmd.stamp_ns + self.config.teleop_timeout_ns >= t_ns => {
                    if cmd.clutch != 0 {
                        match isometry_from_pose(&cmd.ee_target_in_base) {
                            Ok(pose) => {
                                target = Some((pose, cmd.hand_rad));
                                source = Source::Teleop;
                            }
                            Err(_) => self.counters.teleop_rejected += 1,
                        }
                    }
                }
                _ => starved = true,
            },
            ExecutorMode::Hold => {
                if self.manual_arm.is_some() || self.manual_hand.is_some() {
                    source = Source::Manual;
                }
            }
        }
        let (arm, hand) = match target {
            Some((arm, hand)) => (Some(arm), Some(hand)),
            // Hold: a target set by hand, else the last target, or what the robot is doing
            // before any.
            None => (
                self.manual_arm.or(self.last_arm).or(self.observed_arm),
                self.manual_hand.or(self.last_hand).or(self.observed_hand),
            ),
        };
        let starvation_began = starved && !self.starved;
        if starved {
            self.status.starved_ticks += 1;
        }
        self.output(
            arm,
            hand,
            t_ns,
            starved,
            playing,
            request,
            source,
            starvation_began,
        )
    }

    /// A chunk taken between ticks (with `on_chunk(chunk, slot_ns)`): the target of the slot in
    /// effect (`slot_ns`, the tick played last) again, with that chunk folded in, published at
    /// `now_ns` (stamped so, or just before the next tick if that has come). So a fresh chunk
    /// reaches the arm when it arrives, not up to a period later at the next tick. Counts no
    /// action played and sends no request. `None` outside policy mode or when no chunk has an
    /// action for the slot.
    pub fn retarget(&mut self, slot_ns: u64, now_ns: u64) -> Option<TickOutput> {
        if self.mode != ExecutorMode::Policy {
            return None;
        }
        let (arm, hand, newest) = self.fold(slot_ns)?;
        let chunk = &self.chunks[newest];
        let index = chunk.index_at(slot_ns).unwrap_or(0);
        let playing = (chunk.instance, chunk.seq, index as u32);
        // Stamped when published, but always before the next tick's time: a chunk that lands in
        // the microseconds around a deadline must not make the next tick's target older than
        // this one (the controllers refuse targets out of stamp order).
        let stamp_ns = now_ns.min(slot_ns + self.config.period_ns - 1);
        Some(self.output(
            Some(arm),
            Some(hand),
            stamp_ns,
            false,
            playing,
            None,
            Source::Chunk,
            false,
        ))
    }

    /// The targets and the status of one tick (or retarget) at `t_ns`.
    #[allow(clippy::too_many_arguments)]
    fn output(
        &mut self,
        arm: Option<Isometry3<f64>>,
        hand: Option<[f64; HAND_ACTUATED]>,
        t_ns: u64,
        starved: bool,
        playing: (u64, u64, u32),
        request: Option<PolicyRequest>,
        source: Source,
        starvation_began: bool,
    ) -> TickOutput {
        self.last_arm = arm;
        self.last_hand = hand;
        self.starved = starved;
        let arm = arm.map(|pose| {
            self.arm_seq += 1;
            ArmTarget {
                seq: self.arm_seq,
                stamp_ns: t_ns,
                ee_target_in_base: pose_from_isometry(&pose),
                // Zero: the controller's own gains.
                stiffness_translation_n_per_m: 0.0,
                stiffness_rotation_nm_per_rad: 0.0,
            }
        });
        let hand = hand.map(|q| {
            self.hand_seq += 1;
            HandTarget {
                seq: self.hand_seq,
                stamp_ns: t_ns,
                actuated_rad: q,
            }
        });
        let s = &mut self.status;
        s.seq += 1;
        s.stamp_ns = t_ns;
        s.mode = self.mode as u32;
        s.starved = starved as u32;
        s.live_policy_instance = self.live_instance;
        s.source = source as u32;
        s.waiting_first_chunk = (self.mode == ExecutorMode::Policy && !self.chunk_in_stint) as u32;
        (
            s.playing_policy_instance,
            s.playing_chunk_seq,
            s.playing_action,
        ) = playing;
        TickOutput {
            arm,
            hand,
            request,
            status: self.status,
            source,
            starvation_began,
        }
    }

    fn request(&mut self, t_ns: u64) -> PolicyRequest {
        self.status.requests_sent += 1;
        self.last_request_ns = Some(t_ns);
        self.chunk_since_request = false;
        PolicyRequest {
            seq: self.status.requests_sent,
            stamp_ns: t_ns,
            first_action_ns: t_ns + self.config.period_ns,
            action_period_ns: self.config.period_ns,
        }
    }

    /// Forgets chunks that can no longer contribute: finished ones, and everything older than a
    /// chunk that plays at full weight now.
    fn prune(&mut self, t_ns: u64) {
        self.chunks.retain(|c| !c.finished_by(t_ns));
        let full = self.chunks.iter().rposition(|c| {
            c.index_at(t_ns)
                .is_some_and(|i| self.config.blend.weight(i - c.start_index, c.overlap) >= 1.0)
        });
        if let Some(k) = full {
            self.chunks.drain(..k);
        }
    }

    /// The blend of every chunk with an action at `t_ns`, oldest first, and the index of the
    /// newest contributing chunk.
    fn fold(&self, t_ns: u64) -> Option<(Isometry3<f64>, [f64; HAND_ACTUATED], usize)> {
        let mut acc: Option<(Isometry3<f64>, [f64; HAND_ACTUATED], usize)> = None;
        for (k, c) in self.chunks.iter().enumerate() {
            let Some(i) = c.index_at(t_ns) else { continue };
            let (arm, hand) = (c.arm[i], c.hand[i]);
            acc = Some(match acc {
                None => (arm, hand, k),
                Some((a, h, _)) => {
                    let w = self.config.blend.weight(i - c.start_index, c.overlap);
                    (blend_pose(&a, &arm, w), blend_hand(&h, &hand, w), k)
                }
            });
        }
        acc
    }
}
