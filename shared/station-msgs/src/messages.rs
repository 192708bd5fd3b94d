//! The fixed-layout messages. Units live in field names where they are not SI; poses name their
//! frames (`ee_in_base`).

use crate::FixedStr;
use iceoryx2::prelude::ZeroCopySend;

/// Sequence number and sample time, present in every message so generic tools (the topic
/// monitor, the recorder) can rate, age and gap-check any stream without knowing its type.
pub trait Stamped {
    fn seq(&self) -> u64;
    /// CLOCK_MONOTONIC ns of when the data was true.
    fn stamp_ns(&self) -> u64;
}

macro_rules! stamped {
    ($($t:ty),* $(,)?) => {$(
        impl Stamped for $t {
            fn seq(&self) -> u64 { self.seq }
            fn stamp_ns(&self) -> u64 { self.stamp_ns }
        }
    )*};
}

/// Pixel layouts a camera frame can carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum PixelFormat {
    Rgb8 = 1,
    Bgr8 = 2,
    Gray8 = 3,
}

impl PixelFormat {
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Gray8 => 1,
        }
    }

    pub const fn code(self) -> u32 {
        self as u32
    }

    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(PixelFormat::Rgb8),
            2 => Some(PixelFormat::Bgr8),
            3 => Some(PixelFormat::Gray8),
            _ => None,
        }
    }
}

/// The fixed header in front of a camera frame's `[u8]` pixels (iceoryx2 user header).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("station.CameraFrameHeader.v1")]
pub struct CameraFrameHeader {
    pub seq: u64,
    /// Middle of the exposure: when the picture was true.
    pub exposure_ns: u64,
    /// Just before the frame was handed to shared memory.
    pub publish_ns: u64,
    /// Start of the publishing process: a restarted grabber restarts `seq`, this tells them apart.
    pub source_start_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes from the start of one row to the next.
    pub stride: u32,
    /// A [`PixelFormat`] code; kept as an integer because a bad enum value read from shared
    /// memory would be undefined behaviour.
    pub pixel_format: u32,
}

impl CameraFrameHeader {
    pub fn pixel_format(&self) -> Option<PixelFormat> {
        PixelFormat::from_code(self.pixel_format)
    }

    /// Bytes the pixels take: `stride * height`.
    pub fn frame_bytes(&self) -> usize {
        self.stride as usize * self.height as usize
    }
}

impl Stamped for CameraFrameHeader {
    fn seq(&self) -> u64 {
        self.seq
    }
    fn stamp_ns(&self) -> u64 {
        self.exposure_ns
    }
}

/// A rigid pose: position in metres and orientation as a unit quaternion (x, y, z, w).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct Pose {
    pub position_m: [f64; 3],
    pub orientation_xyzw: [f64; 4],
}

impl Default for Pose {
    fn default() -> Self {
        Self {
            position_m: [0.0; 3],
            orientation_xyzw: [0.0, 0.0, 0.0, 1.0],
        }
    }
}

/// Who is driving the robot, as the controllers and the executor report it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ControlMode {
    Idle = 0,
    Tracking = 1,
    /// Targets went stale or were refused: holding the last pose at zero velocity.
    Hold = 2,
    /// The hardware braked on its own (lost commands, a reflex).
    Braked = 3,
    Fault = 4,
}

impl ControlMode {
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(ControlMode::Idle),
            1 => Some(ControlMode::Tracking),
            2 => Some(ControlMode::Hold),
            3 => Some(ControlMode::Braked),
            4 => Some(ControlMode::Fault),
            _ => None,
        }
    }
}

pub const ARM_JOINTS: usize = 7;
pub const HAND_ACTUATED: usize = 16;
pub const HAND_JOINTS: usize = 20;

/// The 20 hand joints in `HandHardwareState::joints_rad` order.
pub const HAND_JOINT_NAMES: [&str; HAND_JOINTS] = [
    "thumb_cmc_rot",
    "thumb_cmc_flex",
    "thumb_mcp",
    "thumb_ip",
    "index_abd",
    "index_mcp",
    "index_pip",
    "index_dip",
    "middle_abd",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "ring_abd",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "little_abd",
    "little_mcp",
    "little_pip",
    "little_dip",
];

/// The 16 actuated hand joints in `actuated_rad` / `HandActuatorCommand::tau_nm` order (the DIPs
/// follow the PIPs and are not actuated).
pub const HAND_ACTUATED_NAMES: [&str; HAND_ACTUATED] = [
    "thumb_cmc_rot",
    "thumb_cmc_flex",
    "thumb_mcp",
    "thumb_ip",
    "index_abd",
    "index_mcp",
    "index_pip",
    "middle_abd",
    "middle_mcp",
    "middle_pip",
    "ring_abd",
    "ring_mcp",
    "ring_pip",
    "little_abd",
    "little_mcp",
    "little_pip",
];

/// The arm as its controller observes it, at 1 kHz.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ArmState.v1")]
pub struct ArmState {
    pub seq: u64,
    pub stamp_ns: u64,
    pub q_rad: [f64; ARM_JOINTS],
    pub dq_rad_s: [f64; ARM_JOINTS],
    pub tau_nm: [f64; ARM_JOINTS],
    pub ee_in_base: Pose,
    /// Estimated external force (N) and torque (Nm) at the end effector, in the base frame.
    pub wrench_ext_in_base: [f64; 6],
    /// A [`ControlMode`] code.
    pub mode: u32,
    pub _pad: u32,
}

/// A Cartesian target for the impedance controller, at the 15 Hz policy or teleop rate.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ArmTarget.v1")]
pub struct ArmTarget {
    pub seq: u64,
    pub stamp_ns: u64,
    pub ee_target_in_base: Pose,
    /// Translational stiffness (N/m) and rotational stiffness (Nm/rad); zero means "keep the
    /// controller's defaults".
    pub stiffness_translation_n_per_m: f64,
    pub stiffness_rotation_nm_per_rad: f64,
}

/// The hand as its controller observes it.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.HandState.v1")]
pub struct HandState {
    pub seq: u64,
    pub stamp_ns: u64,
    pub actuated_rad: [f64; HAND_ACTUATED],
    pub joints_rad: [f64; HAND_JOINTS],
    pub mode: u32,
    pub _pad: u32,
}

/// The 16 actuated joint targets of the hand.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.HandTarget.v1")]
pub struct HandTarget {
    pub seq: u64,
    pub stamp_ns: u64,
    pub actuated_rad: [f64; HAND_ACTUATED],
}

/// What the teleoperator asks for.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.TeleopCommand.v1")]
pub struct TeleopCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub ee_target_in_base: Pose,
    pub hand_rad: [f64; HAND_ACTUATED],
    /// Non-zero while the operator holds the clutch (the robot follows only then).
    pub clutch: u32,
    /// One bit per button.
    pub buttons: u32,
}

/// Horizon and size of one action chunk (docs/architecture.md section 7): 48 actions of 3 + 6 + 16
/// numbers.
pub const CHUNK_ACTIONS: usize = 48;
pub const ACTION_DIM: usize = 25;
pub const OBS_HORIZON: usize = 2;

/// The executor asks the policy for the next chunk. Every policy instance that is up answers it
/// (the live one and, during a swap, a shadow); the executor takes only the live instance's.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.PolicyRequest.v2")]
pub struct PolicyRequest {
    pub seq: u64,
    pub stamp_ns: u64,
    /// When the first action of the answer is to be played (on the executor's 15 Hz grid).
    pub first_action_ns: u64,
    /// Period of the action grid the answer is played on.
    pub action_period_ns: u64,
}

/// An answer of the policy: 48 relative actions and everything needed to make them absolute.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("station.ActionChunk.v2")]
pub struct ActionChunk {
    pub seq: u64,
    pub stamp_ns: u64,
    pub request_seq: u64,
    /// Which policy process computed it (`--instance`); the executor plays only the live one's.
    pub policy_instance: u64,
    /// The last observed EE pose the relative actions are expressed in.
    pub base_ee_in_base: Pose,
    /// Sample times of the observations used, oldest first (newest camera exposure / state).
    pub observation_stamps_ns: [u64; OBS_HORIZON],
    pub first_action_ns: u64,
    pub action_period_ns: u64,
    /// Rows of (translation 3, rotation 6D 6, hand 16), de-normalised, relative to the base pose.
    pub actions: [[f32; ACTION_DIM]; CHUNK_ACTIONS],
    pub model_id: FixedStr<64>,
    pub encode_ns: u64,
    pub denoise_ns: u64,
    pub total_ns: u64,
}

impl Default for ActionChunk {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            request_seq: 0,
            policy_instance: 0,
            base_ee_in_base: Pose::default(),
            observation_stamps_ns: [0; OBS_HORIZON],
            first_action_ns: 0,
            action_period_ns: 0,
            actions: [[0.0; ACTION_DIM]; CHUNK_ACTIONS],
            model_id: FixedStr::empty(),
            encode_ns: 0,
            denoise_ns: 0,
            total_ns: 0,
        }
    }
}

/// What the executor plays: teleop commands, policy chunks, or a hold of the last target.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ExecutorMode {
    Hold = 0,
    Teleop = 1,
    Policy = 2,
}

impl ExecutorMode {
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => ExecutorMode::Hold,
            1 => ExecutorMode::Teleop,
            2 => ExecutorMode::Policy,
            _ => return None,
        })
    }

    pub const fn label(self) -> &'static str {
        match self {
            ExecutorMode::Hold => "hold",
            ExecutorMode::Teleop => "teleop",
            ExecutorMode::Policy => "policy",
        }
    }
}

/// Tells the executor which policy instance is live (and, optionally, a mode). Published with
/// history 1 by the orchestrator, its one writer, so an executor that (re)starts gets the latest;
/// it applies them in `stamp_ns` order. Modes by hand are [`ExecutorRequest`]s.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ExecutorControl.v1")]
pub struct ExecutorControl {
    pub seq: u64,
    pub stamp_ns: u64,
    /// An [`ExecutorMode`] code, or [`ExecutorControl::KEEP_MODE`].
    pub mode: u32,
    pub _pad: u32,
    /// Chunks of this instance are played, from the next chunk boundary on when it changes;
    /// [`ExecutorControl::KEEP_INSTANCE`] leaves it.
    pub live_policy_instance: u64,
}

impl ExecutorControl {
    pub const KEEP_MODE: u32 = u32::MAX;
    pub const KEEP_INSTANCE: u64 = 0;
}

/// What the executor is doing, published on every 15 Hz tick.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ExecutorStatus.v2")]
pub struct ExecutorStatus {
    pub seq: u64,
    pub stamp_ns: u64,
    /// The requested [`ExecutorMode`] code.
    pub mode: u32,
    /// 1 while the executor holds because no fresh chunk (or teleop command) is there.
    pub starved: u32,
    /// The instance the executor takes chunks from.
    pub live_policy_instance: u64,
    /// The instance whose chunk is playing now (0: none).
    pub playing_policy_instance: u64,
    /// `seq` of the chunk playing now, and its index of the action just played.
    pub playing_chunk_seq: u64,
    pub playing_action: u32,
    /// The [`ExecutorSource`] code of the tick's targets.
    pub source: u32,
    pub chunks_received: u64,
    /// Chunks of other instances (shadows, a stopped one) that were ignored.
    pub chunks_ignored: u64,
    pub requests_sent: u64,
    pub actions_played: u64,
    /// Actions whose time had passed when their chunk arrived.
    pub actions_dropped: u64,
    /// Ticks spent holding for lack of a fresh chunk.
    pub starved_ticks: u64,
    /// `request_id` of the newest [`ExecutorRequest`] handled (0: none yet).
    pub request_id: u64,
    /// Its [`RequestOutcome`] code.
    pub request_outcome: u32,
    /// 1 in policy mode before the first chunk of this stint has arrived: holding, not starved.
    pub waiting_first_chunk: u32,
}

/// Recording events: start, stop, label, discard.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend)]
#[type_name("station.EpisodeEvent.v1")]
pub struct EpisodeEvent {
    pub seq: u64,
    pub stamp_ns: u64,
    pub kind: u32,
    pub _pad: u32,
    pub text: FixedStr<128>,
}

/// Lifecycle state a service reports in its heartbeat (ros2_control's managed-node states, plus
/// `Stopping` and `Degraded`). The codes of the states that existed before the lifecycle keep
/// their values (`Unconfigured` was "starting", `Active` was "ready").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ServiceState {
    /// Started; reading its station file and opening its ports.
    Unconfigured = 0,
    /// Processing: the orchestrator counts the service as ready.
    Active = 1,
    /// Shutdown was asked for; deactivating.
    Stopping = 2,
    /// Running but degraded, or stopped by an error: see `last_error`.
    Degraded = 3,
    /// Configured (ports open), not yet active: taking over, loading, warming up.
    Inactive = 4,
    /// Shut down cleanly; the process exits.
    Finalized = 5,
}

impl ServiceState {
    pub const fn from_code(code: u32) -> Option<Self> {
        match code {
            0 => Some(ServiceState::Unconfigured),
            1 => Some(ServiceState::Active),
            2 => Some(ServiceState::Stopping),
            3 => Some(ServiceState::Degraded),
            4 => Some(ServiceState::Inactive),
            5 => Some(ServiceState::Finalized),
            _ => None,
        }
    }

    pub const fn label(self) -> &'static str {
        match self {
            ServiceState::Unconfigured => "unconfigured",
            ServiceState::Active => "active",
            ServiceState::Stopping => "stopping",
            ServiceState::Degraded => "degraded",
            ServiceState::Inactive => "inactive",
            ServiceState::Finalized => "finalized",
        }
    }

    /// Whether a heartbeat's state code says the service is ready (active).
    pub const fn is_ready_code(code: u32) -> bool {
        code == ServiceState::Active as u32
    }
}

/// What every service tells the orchestrator, at 10 Hz: its loop rate, the loop's latency and
/// period error over the last window, and its counters.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.Heartbeat.v1")]
pub struct Heartbeat {
    pub seq: u64,
    pub stamp_ns: u64,
    pub pid: u32,
    /// A [`ServiceState`] code.
    pub state: u32,
    pub service: FixedStr<48>,
    /// Loop iterations per second over the last window.
    pub loop_rate_hz: f64,
    /// The rate the loop is configured for (0 for event-driven loops).
    pub target_rate_hz: f64,
    /// Work time per iteration over the last window.
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    pub latency_max_ns: u64,
    /// Lateness of wake-ups against their absolute deadlines over the last window.
    pub period_error_p99_ns: u64,
    pub period_error_max_ns: u64,
    pub iterations: u64,
    /// Since the process started: wake-ups later than one period (timer loops), or hardware
    /// states that arrived more than one period late (loops the hardware paces).
    pub deadline_misses: u64,
    /// Messages this service could not publish (loan failed, no room).
    pub publish_failures: u64,
    pub errors: u64,
    pub last_error: FixedStr<128>,
}

/// What the arm hardware (the Franka through FCI, or the simulated robot) reports every
/// millisecond: the controller's only view of the robot, as libfranka's `RobotState` is.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ArmHardwareState.v1")]
pub struct ArmHardwareState {
    pub seq: u64,
    pub stamp_ns: u64,
    pub q_rad: [f64; ARM_JOINTS],
    pub dq_rad_s: [f64; ARM_JOINTS],
    /// Measured joint torques (without the gravity the robot compensates itself).
    pub tau_measured_nm: [f64; ARM_JOINTS],
    /// The `seq` of the last torque command the hardware applied.
    pub applied_command_seq: u64,
    /// A [`ControlMode`] code: `Tracking` while commands arrive, `Braked` after the reflex.
    pub mode: u32,
    pub _pad: u32,
}

/// Joint torques for the arm hardware, on top of its own gravity compensation.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ArmTorqueCommand.v1")]
pub struct ArmTorqueCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    /// The hardware state this command was computed from.
    pub state_seq: u64,
    pub tau_nm: [f64; ARM_JOINTS],
}

/// What the hand hardware reports: all 20 joints, the 16 actuated ones, and fingertip touch.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.HandHardwareState.v1")]
pub struct HandHardwareState {
    pub seq: u64,
    pub stamp_ns: u64,
    pub joints_rad: [f64; HAND_JOINTS],
    pub actuated_rad: [f64; HAND_ACTUATED],
    pub actuated_vel_rad_s: [f64; HAND_ACTUATED],
    /// Normal force on each fingertip pad (thumb, index, middle, ring, little), newtons.
    pub fingertip_force_n: [f64; 5],
    pub mode: u32,
    pub _pad: u32,
}

/// Actuator commands for the hand: one value per actuated joint.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.HandActuatorCommand.v1")]
pub struct HandActuatorCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub state_seq: u64,
    pub tau_nm: [f64; HAND_ACTUATED],
}

/// Most `qpos` entries a sim scene may have for [`SimWorldState`]: the largest scene (bottles:
/// arm 7 + hand 20 + three free joints of 7 = 48, plus up to three distractors of 7) has 69; the
/// sim refuses a model with more.
pub const MAX_QPOS: usize = 72;

/// The simulated world's kinematic state, for renderers (`sim/world/state/v2`): enough for a
/// process that loaded the same scene with the same seed (which places the fixtures) to pose its
/// own copy of the model. Published by the sim every few steps; `stamp_ns` is when the pose was
/// true, so it is the exposure time of a frame rendered from it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("station.SimWorldState.v2")]
pub struct SimWorldState {
    /// Steps since reset (the `seq` of the arm state of the same step).
    pub seq: u64,
    pub stamp_ns: u64,
    /// The scene's name (`sim --scene`).
    pub scene: FixedStr<32>,
    /// The seed the world was reset with (object start poses, fixture poses).
    pub seed: u64,
    /// Valid entries of `qpos` (MuJoCo's `nq`).
    pub nq: u32,
    pub _pad: u32,
    /// MuJoCo's `qpos`, the first `nq` entries.
    pub qpos: [f64; MAX_QPOS],
}

impl Default for SimWorldState {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            scene: FixedStr::empty(),
            seed: 0,
            nq: 0,
            _pad: 0,
            qpos: [0.0; MAX_QPOS],
        }
    }
}

impl SimWorldState {
    /// The valid part of `qpos` (empty when `nq` is out of range).
    pub fn qpos(&self) -> &[f64] {
        self.qpos.get(..self.nq as usize).unwrap_or(&[])
    }
}

stamped!(
    ArmHardwareState,
    ArmTorqueCommand,
    HandHardwareState,
    HandActuatorCommand,
    SimWorldState
);

stamped!(
    ArmState,
    ArmTarget,
    HandState,
    HandTarget,
    TeleopCommand,
    PolicyRequest,
    ActionChunk,
    EpisodeEvent,
    ExecutorControl,
    ExecutorStatus,
    Heartbeat
);

/// Most services one station may hold (sizes [`OrchestratorStatus`]).
pub const MAX_SERVICES: usize = 32;

/// Supervision state of one service, as the orchestrator sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SupervisedState {
    Pending = 0,
    Starting = 1,
    Ready = 2,
    /// Running, but its heartbeat is late.
    Unresponsive = 3,
    /// Exited; a restart is scheduled.
    Backoff = 4,
    /// Exited and will not be restarted (policy, or restart cap reached).
    Failed = 5,
    Stopping = 6,
    Stopped = 7,
}

impl SupervisedState {
    pub const fn from_code(code: u32) -> Option<Self> {
        use SupervisedState::*;
        Some(match code {
            0 => Pending,
            1 => Starting,
            2 => Ready,
            3 => Unresponsive,
            4 => Backoff,
            5 => Failed,
            6 => Stopping,
            7 => Stopped,
            _ => return None,
        })
    }

    pub const fn label(self) -> &'static str {
        use SupervisedState::*;
        match self {
            Pending => "pending",
            Starting => "starting",
            Ready => "ready",
            Unresponsive => "unresponsive",
            Backoff => "backoff",
            Failed => "failed",
            Stopping => "stopping",
            Stopped => "stopped",
        }
    }
}

#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
pub struct ServiceStatus {
    pub name: FixedStr<48>,
    pub pid: u32,
    /// A [`SupervisedState`] code.
    pub state: u32,
    pub started_ns: u64,
    pub restarts: u32,
    pub critical: u32,
    /// The [`ServiceState`] the process reported in its last heartbeat (its lifecycle state).
    pub lifecycle: u32,
    pub _pad: u32,
    pub loop_rate_hz: f64,
    pub latency_p50_ns: u64,
    pub latency_p99_ns: u64,
    /// Deadline misses the process counted since it started (its heartbeat's).
    pub deadline_misses: u64,
    /// Errors the process counted since it started (its heartbeat's).
    pub errors: u64,
    /// How long ago `last_error` happened, as the orchestrator saw it (0: no error).
    pub last_error_age_ns: u64,
    pub heartbeat_age_ns: u64,
    /// Bytes of iceoryx2 shared memory the process has mapped.
    pub shm_mapped_bytes: u64,
    pub last_error: FixedStr<128>,
}

/// Where a hot swap (`orchestrator swap`) stands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SwapPhase {
    /// No swap runs.
    Idle = 0,
    /// The new instance loads its checkpoint and warms up.
    Starting = 1,
    /// The new instance answers the live one's requests; its chunks are compared, not played.
    Shadow = 2,
    /// The new instance is live; waiting for the executor to play its first chunk.
    Switching = 3,
    /// The old instance is told to stop and drains.
    StoppingOld = 4,
}

impl SwapPhase {
    pub const fn from_code(code: u32) -> Option<Self> {
        use SwapPhase::*;
        Some(match code {
            0 => Idle,
            1 => Starting,
            2 => Shadow,
            3 => Switching,
            4 => StoppingOld,
            _ => return None,
        })
    }

    pub const fn label(self) -> &'static str {
        use SwapPhase::*;
        match self {
            Idle => "idle",
            Starting => "starting",
            Shadow => "shadow",
            Switching => "switching",
            StoppingOld => "stopping old",
        }
    }
}

/// Longest checkpoint path a swap request or the status can carry.
pub const MAX_PATH: usize = 256;

/// The station's policy service as the orchestrator runs it: which instance is live, on which
/// checkpoint, and the swap in progress. `service` is empty when the station has none.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
pub struct PolicyStatus {
    pub service: FixedStr<48>,
    /// The instance the executor is told to play (`ExecutorControl::live_policy_instance`).
    pub live_instance: u64,
    pub live_pid: u32,
    /// A [`SwapPhase`] code.
    pub swap_phase: u32,
    pub checkpoint: FixedStr<MAX_PATH>,
    /// The instance and checkpoint being swapped in (0 / empty when idle).
    pub swap_instance: u64,
    pub swap_pid: u32,
    pub _pad: u32,
    pub swap_checkpoint: FixedStr<MAX_PATH>,
}

impl Default for PolicyStatus {
    fn default() -> Self {
        Self {
            service: FixedStr::empty(),
            live_instance: 0,
            live_pid: 0,
            swap_phase: SwapPhase::Idle as u32,
            checkpoint: FixedStr::empty(),
            swap_instance: 0,
            swap_pid: 0,
            _pad: 0,
            swap_checkpoint: FixedStr::empty(),
        }
    }
}

/// The orchestrator's view of the station, published at a few Hz with history 1 so that
/// `orchestrator status` gets the latest table the moment it subscribes.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("station.OrchestratorStatus.v4")]
pub struct OrchestratorStatus {
    pub seq: u64,
    pub stamp_ns: u64,
    pub orchestrator_pid: u32,
    pub service_count: u32,
    pub started_ns: u64,
    pub station: FixedStr<64>,
    /// Sum of the sizes of every shared-memory file of this station.
    pub shm_total_bytes: u64,
    pub services: [ServiceStatus; MAX_SERVICES],
    pub policy: PolicyStatus,
}

/// `orchestrator swap <service> <checkpoint>`: asks the running orchestrator to hot-swap a policy
/// service to another checkpoint. Answered on the progress topic under the same `request_id`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.SwapRequest.v1")]
pub struct SwapRequest {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Chosen by the client (its pid in the high half): tells its answers from another client's.
    pub request_id: u64,
    /// Pairs of chunks (same `request_seq`) to compare in shadow before switching; 0: no shadow.
    pub shadow_pairs: u32,
    pub _pad: u32,
    /// Limit of each wait (ready, shadow, executor switch); 0: the station's ready timeout.
    pub timeout_ms: u64,
    pub service: FixedStr<48>,
    /// Absolute path of the checkpoint directory.
    pub checkpoint: FixedStr<MAX_PATH>,
}

/// What a [`SwapProgress`] line is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum SwapOutcome {
    /// A step of the swap, more follow.
    Progress = 0,
    /// The last line: the new instance is live and the old one is gone.
    Succeeded = 1,
    /// The last line: refused or failed, the old instance stays live; `text` says why.
    Failed = 2,
}

impl SwapOutcome {
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => SwapOutcome::Progress,
            1 => SwapOutcome::Succeeded,
            2 => SwapOutcome::Failed,
            _ => return None,
        })
    }
}

/// One line of a swap's progress, for the client that asked (`request_id`).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("station.SwapProgress.v2")]
pub struct SwapProgress {
    pub seq: u64,
    pub stamp_ns: u64,
    pub request_id: u64,
    /// A [`SwapOutcome`] code.
    pub outcome: u32,
    pub _pad: u32,
    /// Long enough for a failed process's last error line, which names files and tensors.
    pub text: FixedStr<1024>,
}

impl Default for SwapProgress {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            request_id: 0,
            outcome: SwapOutcome::Progress as u32,
            _pad: 0,
            text: FixedStr::empty(),
        }
    }
}

stamped!(SwapRequest, SwapProgress);

impl Default for OrchestratorStatus {
    fn default() -> Self {
        Self {
            seq: 0,
            stamp_ns: 0,
            orchestrator_pid: 0,
            service_count: 0,
            started_ns: 0,
            station: FixedStr::empty(),
            shm_total_bytes: 0,
            services: [ServiceStatus::default(); MAX_SERVICES],
            policy: PolicyStatus::default(),
        }
    }
}

impl OrchestratorStatus {
    pub fn services(&self) -> &[ServiceStatus] {
        &self.services[..(self.service_count as usize).min(MAX_SERVICES)]
    }
}

stamped!(OrchestratorStatus);

/// Where the executor's targets of a tick came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum ExecutorSource {
    /// The last target (or the observed pose before any), at zero velocity.
    Hold = 0,
    Chunk = 1,
    Teleop = 2,
    /// A target set by hand ([`ExecutorRequest`]), held until the mode changes.
    Manual = 3,
}

impl ExecutorSource {
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            0 => ExecutorSource::Hold,
            1 => ExecutorSource::Chunk,
            2 => ExecutorSource::Teleop,
            3 => ExecutorSource::Manual,
            _ => return None,
        })
    }

    pub const fn label(self) -> &'static str {
        match self {
            ExecutorSource::Hold => "hold",
            ExecutorSource::Chunk => "chunk",
            ExecutorSource::Teleop => "teleop",
            ExecutorSource::Manual => "manual",
        }
    }
}

/// What an [`ExecutorRequest`] asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RequestKind {
    /// Play `mode` (an [`ExecutorMode`] code).
    Mode = 1,
    /// Hold the arm at `ee_target_in_base` (the executor goes to hold mode).
    ArmPose = 2,
    /// Hold the hand at `hand_rad` (the executor goes to hold mode).
    HandPose = 3,
}

impl RequestKind {
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            1 => RequestKind::Mode,
            2 => RequestKind::ArmPose,
            3 => RequestKind::HandPose,
            _ => return None,
        })
    }
}

/// A command by hand (`station-cmd`) to the executor, the one writer of the robot's targets. Any
/// number of clients may send; the executor answers in [`ExecutorStatus::request_id`] and
/// [`ExecutorStatus::request_outcome`]. A client may send the same request again until it is
/// answered: the executor handles each `request_id` once.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("station.ExecutorRequest.v1")]
pub struct ExecutorRequest {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Chosen by the client (its pid in the high half), never 0.
    pub request_id: u64,
    /// A [`RequestKind`] code.
    pub kind: u32,
    /// For [`RequestKind::Mode`]: an [`ExecutorMode`] code.
    pub mode: u32,
    pub ee_target_in_base: Pose,
    pub hand_rad: [f64; HAND_ACTUATED],
}

/// What the executor did with an [`ExecutorRequest`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u32)]
pub enum RequestOutcome {
    Taken = 1,
    /// An unknown kind or mode code.
    UnknownCode = 2,
    /// A pose or joint angle that is not finite, or an orientation that is no rotation.
    BadTarget = 3,
}

impl RequestOutcome {
    pub const fn from_code(code: u32) -> Option<Self> {
        Some(match code {
            1 => RequestOutcome::Taken,
            2 => RequestOutcome::UnknownCode,
            3 => RequestOutcome::BadTarget,
            _ => return None,
        })
    }

    pub const fn label(self) -> &'static str {
        match self {
            RequestOutcome::Taken => "taken",
            RequestOutcome::UnknownCode => "refused: unknown request or mode code",
            RequestOutcome::BadTarget => "refused: the target is not finite or not a rotation",
        }
    }
}

stamped!(ExecutorRequest);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for f in [PixelFormat::Rgb8, PixelFormat::Bgr8, PixelFormat::Gray8] {
            assert_eq!(PixelFormat::from_code(f.code()), Some(f));
        }
        assert_eq!(PixelFormat::from_code(0), None);
        for c in 0..8 {
            assert_eq!(SupervisedState::from_code(c).map(|s| s as u32), Some(c));
        }
        for c in 0..6 {
            assert_eq!(ServiceState::from_code(c).map(|s| s as u32), Some(c));
        }
        assert_eq!(ServiceState::from_code(9), None);
        for c in 0..5 {
            assert_eq!(SwapPhase::from_code(c).map(|s| s as u32), Some(c));
        }
        for c in 0..3 {
            assert_eq!(SwapOutcome::from_code(c).map(|s| s as u32), Some(c));
        }
    }

    #[test]
    fn frame_bytes_uses_stride() {
        let h = CameraFrameHeader {
            width: 640,
            height: 480,
            stride: 1920,
            ..Default::default()
        };
        assert_eq!(h.frame_bytes(), 640 * 480 * 3);
    }
}
