//! The role tables of the station file (`[service.sim]`, `[service.arm]`, `[service.hand]`,
//! `[service.executor]`; `[service.camera]` and `[service.policy]` live beside [`crate::Station`])
//! and the closed vocabularies their fields take.

use arm_control::{ImpedanceConfig, ImpedanceGains, Payload};
use serde::Deserialize;
use std::net::IpAddr;
use std::path::PathBuf;
use std::time::Duration;

/// A simulated world (`[station] scene`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scene {
    /// The arm alone on the table; no hand.
    Arm,
    Table,
    Bread,
    Bottles,
    Battery,
}

impl Scene {
    pub const ALL: [Scene; 5] = [
        Scene::Arm,
        Scene::Table,
        Scene::Bread,
        Scene::Bottles,
        Scene::Battery,
    ];

    pub const fn name(self) -> &'static str {
        match self {
            Scene::Arm => "arm",
            Scene::Table => "table",
            Scene::Bread => "bread",
            Scene::Bottles => "bottles",
            Scene::Battery => "battery",
        }
    }

    pub fn has_hand(self) -> bool {
        self != Scene::Arm
    }
}

/// `[service.sim]`: the simulated robot world.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimSpec {
    /// The episode's seed: start pose, object poses, task config, distractors.
    pub seed: u64,
    /// Step only when the controllers answered the last state (tests, evaluation): simulated
    /// time then does not depend on how fast this machine is.
    pub lockstep: bool,
    /// In lock-step, also wait for the hand's command.
    pub lockstep_hand: bool,
    /// How long a lock-step tick waits for its command before it counts a miss and steps.
    pub lockstep_timeout: Duration,
    /// Stop after this many steps (tests, benchmarks); `None` runs until shutdown.
    pub max_steps: Option<u64>,
    /// The failure a self-correction episode starts from, staged at reset on top of the seed's
    /// start (`sim_scene::stage`); `none` starts as the seed does.
    pub stage: station_msgs::StagedFailure,
}

impl Default for SimSpec {
    fn default() -> Self {
        Self {
            seed: 0,
            lockstep: false,
            lockstep_hand: false,
            lockstep_timeout: Duration::from_millis(100),
            max_steps: None,
            stage: station_msgs::StagedFailure::None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ArmBackendKind {
    /// The sim's arm (`sim/arm/*`).
    Sim,
    /// A Franka Panda over FCI (`robot_ip`).
    Franka,
}

/// When the arm clears a reflex's errors (FCI's AutomaticErrorRecovery), so the robot can move
/// again. Never by itself in a loop: a reflex stopped the robot for a reason a person should see.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorRecovery {
    /// Only when an operator asks (`station-cmd arm-recover`); a controller that starts on a
    /// robot in a reflex comes up braked and waits.
    Manual,
    /// Also once when the controller starts, so bringing the arm up again is the operator's
    /// consent to recover; a reflex during the run still waits for the operator.
    OnStart,
}

impl ErrorRecovery {
    pub const fn name(self) -> &'static str {
        match self {
            ErrorRecovery::Manual => "manual",
            ErrorRecovery::OnStart => "on_start",
        }
    }
}

/// The robot's own contact and collision detection (FCI `SetCollisionBehavior`), the same while
/// accelerating and at constant speed: above a contact threshold the robot reports contact,
/// above a collision threshold it stops with a reflex.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CollisionThresholds {
    /// Per joint, Nm.
    pub contact_torque_nm: [f64; 7],
    pub collision_torque_nm: [f64; 7],
    /// At the end effector: N, N, N, Nm, Nm, Nm.
    pub contact_force: [f64; 6],
    pub collision_force: [f64; 6],
}

impl CollisionThresholds {
    /// What franka_ros's `franka_control` and libfranka's examples set (the SERL setup).
    pub const FRANKA_ROS: CollisionThresholds = CollisionThresholds {
        contact_torque_nm: [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0],
        collision_torque_nm: [20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0],
        contact_force: [20.0, 20.0, 20.0, 25.0, 25.0, 25.0],
        collision_force: [20.0, 20.0, 20.0, 25.0, 25.0, 25.0],
    };
    /// The largest threshold a station file may set (Nm, N): above it the robot would not stop
    /// for a collision a person could survive.
    pub const MAX: f64 = 100.0;
}

/// The station's hand as the arm's payload (`[service.arm.load]`), from the sim model
/// `shared/sim-scene/models/hand.xml` with the fingers straight: palm 0.45 kg, four fingers of
/// 0.05 kg, a thumb of 0.055 kg, 0.705 kg in all; centre of mass 7.7 cm out of the flange;
/// inertia about it (ixx, iyy, izz, ixy, ixz, iyz). A test checks it against MuJoCo's own
/// composite of that model.
pub const HAND_PAYLOAD: Payload = Payload {
    mass_kg: 0.705,
    com_in_flange_m: [0.005628, 0.000936, 0.076809],
    inertia_kg_m2: [
        2.0739e-3, 2.3721e-3, 7.2233e-4, -4.390e-5, 6.011e-5, 1.760e-5,
    ],
};

/// The heaviest payload a station file may set: the Panda's rated 3 kg.
pub const MAX_PAYLOAD_KG: f64 = 3.0;

/// The robot's FCI session (`backend = "franka"`): where, and what it is told before it moves.
#[derive(Debug, Clone, PartialEq)]
pub struct FrankaSpec {
    /// The command port (1337 on a robot; a fake robot's in tests).
    pub fci_port: u16,
    pub error_recovery: ErrorRecovery,
    pub collision: CollisionThresholds,
}

impl Default for FrankaSpec {
    fn default() -> Self {
        Self {
            fci_port: 1337,
            error_recovery: ErrorRecovery::Manual,
            collision: CollisionThresholds::FRANKA_ROS,
        }
    }
}

/// `[service.arm]`: the 1 kHz Cartesian impedance controller.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmSpec {
    pub backend: ArmBackendKind,
    /// The robot's FCI address; set exactly when `backend = "franka"`.
    pub robot_ip: Option<IpAddr>,
    /// The FCI session's settings (used by the `franka` backend).
    pub franka: FrankaSpec,
    /// What hangs on the flange: the robot's gravity compensation (SetLoad) and the controller's
    /// Coriolis model use it.
    pub load: Payload,
    /// A missing state for this long is reported (the hardware's own reflex acts after 20 ms).
    pub state_timeout: Duration,
    /// How long a (re)started controller waits for the robot's first state.
    pub first_state_timeout: Duration,
    /// The gains of every target that asks for none (`stiffness_translation_n_per_m`,
    /// `damping_translation_n_s_per_m`, `stiffness_rotation_nm_per_rad`,
    /// `damping_rotation_nm_s_per_rad`, `stiffness_nullspace_nm_per_rad`), within the
    /// controller's ranges ([`ImpedanceGains::MAX`]).
    pub gains: ImpedanceGains,
    /// The controller's safety limits, which the file may only tighten.
    pub limits: ArmLimits,
}

impl Default for ArmSpec {
    fn default() -> Self {
        Self {
            backend: ArmBackendKind::Sim,
            robot_ip: None,
            franka: FrankaSpec::default(),
            load: HAND_PAYLOAD,
            state_timeout: Duration::from_millis(5),
            first_state_timeout: Duration::from_secs(5),
            gains: ImpedanceGains::DEFAULT,
            limits: ArmLimits::default(),
        }
    }
}

/// The arm controller's limits that `[service.arm]` may set, each at most the controller's own
/// (a station file can make the arm gentler, never harsher).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmLimits {
    /// Largest change of commanded torque per tick and joint, Nm.
    pub max_torque_step_nm: f64,
    /// Per-axis clip of the position error, m.
    pub position_error_clip_m: f64,
    /// Per-axis clip of the orientation error vector.
    pub orientation_error_clip: f64,
}

impl ArmLimits {
    /// The controller's own limits: the most a station file may set.
    pub fn controller() -> Self {
        let c = ImpedanceConfig::default();
        Self {
            max_torque_step_nm: c.max_torque_step_nm,
            position_error_clip_m: c.position_error_clip_m,
            orientation_error_clip: c.orientation_error_clip,
        }
    }

    /// `config` with these limits in place.
    pub fn apply(&self, config: ImpedanceConfig) -> ImpedanceConfig {
        ImpedanceConfig {
            max_torque_step_nm: self.max_torque_step_nm,
            position_error_clip_m: self.position_error_clip_m,
            orientation_error_clip: self.orientation_error_clip,
            ..config
        }
    }
}

impl Default for ArmLimits {
    fn default() -> Self {
        Self::controller()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandBackendKind {
    /// The sim's hand (`sim/hand/*`).
    Sim,
    /// The real tendon-driven hand.
    Tendon,
}

/// `[service.hand]`: the hand's joint-space controller.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HandSpec {
    pub backend: HandBackendKind,
    pub state_timeout: Duration,
    pub first_state_timeout: Duration,
    /// The servo bus, with `backend = "tendon"` (and only then).
    pub tendon: Option<TendonBusSpec>,
}

impl Default for HandSpec {
    fn default() -> Self {
        Self {
            backend: HandBackendKind::Sim,
            state_timeout: Duration::from_millis(5),
            first_state_timeout: Duration::from_secs(5),
            tendon: None,
        }
    }
}

/// The real hand's servo bus: `port`, `baud_rate`, `rate_hz`, `hand_file` of `[service.hand]`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TendonBusSpec {
    /// The serial device of the USB-RS485 adapter.
    pub port: PathBuf,
    /// One of the servos' baud rates ([`TendonBusSpec::BAUD_RATES`]).
    pub baud_rate: u32,
    /// Bus cycles (feedback read, goal write) per second: the hand controller's rate.
    pub rate_hz: u32,
    /// The hand file (muscle groups, calibration, limits), relative paths from the station
    /// file's directory.
    pub hand_file: PathBuf,
}

impl TendonBusSpec {
    /// The rates an XM430/XH430 can be set to.
    pub const BAUD_RATES: [u32; 9] = [
        9_600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000, 10_500_000,
    ];
    pub const DEFAULT_BAUD_RATE: u32 = 1_000_000;
    pub const DEFAULT_RATE_HZ: u32 = 200;
    /// The controller's law is written for at most 1 kHz.
    pub const MAX_RATE_HZ: u32 = 1000;
}

/// What the executor plays when it starts (and after a restart with no remembered mode).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExecutorStartMode {
    Policy,
    Teleop,
    Hold,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BlendKind {
    None,
    Linear,
    Exponential,
}

/// `[service.executor]`: the action scheduler.
#[derive(Debug, Clone, PartialEq)]
pub struct ExecutorSpec {
    pub start_mode: ExecutorStartMode,
    /// The next chunk is requested once this action (1-based) of the newest chunk was played.
    pub request_after: usize,
    pub blend: BlendKind,
    /// Time constant of the exponential blend, in actions.
    pub blend_tau_actions: f64,
    /// The action grid.
    pub rate_hz: f64,
    /// A request no chunk answered within this time is sent again.
    pub starvation: Duration,
    /// A teleop command older than this is not followed: the executor holds.
    pub teleop_timeout: Duration,
}

impl Default for ExecutorSpec {
    fn default() -> Self {
        Self {
            start_mode: ExecutorStartMode::Hold,
            request_after: 10,
            blend: BlendKind::Linear,
            blend_tau_actions: 5.0,
            rate_hz: 15.0,
            starvation: Duration::from_secs(1),
            teleop_timeout: Duration::from_millis(200),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyDevice {
    Cpu,
    Cuda,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PolicyDtype {
    F32,
    Bf16,
    F16,
}

/// How the recorder compresses its MCAP chunks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecorderCompression {
    Zstd,
    Lz4,
    None,
}

/// `[service.recorder]`: one MCAP file per episode.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecorderSpec {
    /// Where episodes go (`dir` in the file, relative to the station file's folder).
    pub dir: PathBuf,
    pub compression: RecorderCompression,
    /// The open chunk is written out at least this often: a crash loses at most this much.
    pub flush: Duration,
    /// An episode ends cleanly when the disk has less free space than this.
    pub min_free_bytes: u64,
    /// The task and operator of an episode whose start event names none.
    pub task: String,
    pub operator: String,
    /// Cameras (their `[service.camera] name`) recorded as JPEG (`foxglove.CompressedImage`);
    /// the others raw (`foxglove.RawImage`).
    pub jpeg_cameras: Vec<String>,
    /// JPEG quality, 1..=100.
    pub jpeg_quality: u8,
}

impl Default for RecorderSpec {
    fn default() -> Self {
        Self {
            dir: PathBuf::from("recordings"),
            compression: RecorderCompression::Zstd,
            flush: Duration::from_millis(500),
            min_free_bytes: 1024 * 1024 * 1024,
            task: String::new(),
            operator: String::new(),
            jpeg_cameras: Vec::new(),
            jpeg_quality: 90,
        }
    }
}

/// `[service.viewer]`: the Foxglove WebSocket server of the live station.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewerSpec {
    /// The address to listen on (`127.0.0.1`: this machine only; `0.0.0.0`: the network).
    pub host: IpAddr,
    /// 0: any free port (printed at start).
    pub port: u16,
    /// Frames per second sent of each camera (at most the camera's own rate).
    pub camera_rate_hz: f64,
    /// Arm and hand states (and the EE pose) per second.
    pub state_rate_hz: f64,
}

impl Default for ViewerSpec {
    fn default() -> Self {
        Self {
            host: IpAddr::from([127, 0, 0, 1]),
            port: 8765,
            camera_rate_hz: 10.0,
            state_rate_hz: 30.0,
        }
    }
}

/// Where `[service.teleop]` takes the wrist target from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WristInput {
    /// No wrist device: the arm holds where it is.
    None,
    /// A SpaceMouse through spacenavd (a rate device: deflection is velocity).
    Spacemouse,
    /// The Vision Pro's tracked wrist (a pose device: motion while clutched is followed).
    VisionPro,
    /// The scripted operator stream of `[service.teleop.scripted]`.
    Scripted,
}

/// Where `[service.teleop]` takes the fingers from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FingerInput {
    /// No finger device: the hand holds where it is.
    None,
    /// 21 keypoints a frame from a glove bridge (`[service.teleop.glove]`), retargeted.
    Glove,
    /// The Vision Pro's tracked hand, retargeted.
    VisionPro,
    /// The scripted operator stream.
    Scripted,
}

/// How the clutch button works.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ClutchMode {
    /// A press engages, the next releases.
    Toggle,
    /// Engaged while held.
    Hold,
    /// Always engaged (a tracker with no buttons, a scripted operator): the robot follows
    /// whenever the input is fresh, re-anchored after every dropout.
    Always,
}

/// `[service.teleop.spacemouse]`.
#[derive(Debug, Clone, PartialEq)]
pub struct SpaceMouseSpec {
    /// spacenavd's socket.
    pub socket: PathBuf,
    /// Raw units below which an axis reads zero.
    pub deadband: i32,
    /// Raw units at full deflection.
    pub full_scale: f64,
    /// Target speed at full deflection (at most the teleop's `max_linear_m_s`).
    pub linear_m_s: f64,
    pub angular_rad_s: f64,
    /// For each base axis x, y, z: the device axis that drives it and its sign (`"-y"`: minus
    /// the device's y). Applies to translation and rotation alike.
    pub axes: [(usize, f64); 3],
}

impl Default for SpaceMouseSpec {
    fn default() -> Self {
        Self {
            socket: PathBuf::from("/var/run/spnav.sock"),
            deadband: 10,
            full_scale: 350.0,
            linear_m_s: 0.1,
            angular_rad_s: 0.5,
            axes: [(0, 1.0), (1, 1.0), (2, 1.0)],
        }
    }
}

/// Where a glove bridge sends its frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum GloveListen {
    Udp(std::net::SocketAddr),
    /// A Unix datagram socket the teleop creates (and removes when it stops).
    Unix(PathBuf),
}

/// `[service.teleop.glove]`.
#[derive(Debug, Clone, PartialEq)]
pub struct GloveSpec {
    pub listen: GloveListen,
    /// Instead of listening: replay the frames of this file, on their own time stamps.
    pub replay: Option<PathBuf>,
    pub replay_loop: bool,
}

impl Default for GloveSpec {
    fn default() -> Self {
        Self {
            listen: GloveListen::Udp(std::net::SocketAddr::from(([127, 0, 0, 1], 7301))),
            replay: None,
            replay_loop: false,
        }
    }
}

/// Which of the operator's hands a tracker follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HandSide {
    Right,
    Left,
}

/// `[service.teleop.vision_pro]`.
#[derive(Debug, Clone, PartialEq)]
pub struct VisionProSpec {
    /// The headset's address (its Tracking Streamer app shows it).
    pub host: String,
    pub port: u16,
    pub side: HandSide,
    /// Robot metres per operator metre.
    pub translation_scale: f64,
    /// The operator's tracking frame (Z-up) in the robot's base frame, as a rotation about the
    /// vertical: where the operator faces.
    pub yaw_deg: f64,
}

impl Default for VisionProSpec {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            port: 12345,
            side: HandSide::Right,
            translation_scale: 1.0,
            yaw_deg: 0.0,
        }
    }
}

/// `[service.teleop.scripted]`.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ScriptedSpec {
    /// The operator stream (JSON lines, see the teleop crate); absolute once loaded.
    pub file: Option<PathBuf>,
    /// Start over at the end instead of holding the last frame.
    pub looped: bool,
    /// The clock the script plays on.
    pub clock: ScriptClock,
}

/// What a script's `t_s` counts: the station's wall clock, or the simulated world's time (its
/// steps, from `sim/world/state/v2`), so that a scripted operator acts in the sim's time when
/// the sim runs faster or slower than the wall (lock-step, a loaded machine).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ScriptClock {
    #[default]
    Wall,
    Sim,
}

/// `[service.teleop]`: the operator's devices to `teleop/command` and episode events.
#[derive(Debug, Clone, PartialEq)]
pub struct TeleopSpec {
    /// `teleop/command` per second.
    pub rate_hz: f64,
    pub wrist: WristInput,
    pub fingers: FingerInput,
    pub clutch: ClutchMode,
    /// Device buttons (SpaceMouse or glove) for the clutch and episode events; `None`: unused.
    pub clutch_button: Option<u32>,
    /// Starts an episode; pressed while one records, stops it (kept).
    pub episode_button: Option<u32>,
    pub success_button: Option<u32>,
    pub failure_button: Option<u32>,
    pub discard_button: Option<u32>,
    /// The task and operator an episode started by a button records.
    pub task: String,
    pub operator: String,
    /// The failure the episodes started by the button recover from: a self-correction session
    /// (the operator stages the failure, then records the recovery). `none`: demonstrations.
    pub staged_failure: station_msgs::StagedFailure,
    /// Target speed limits (the arm controller clips again).
    pub max_linear_m_s: f64,
    pub max_angular_rad_s: f64,
    /// Input older than this is not followed: the target holds.
    pub input_timeout: Duration,
    /// The retargeting config (dex-retargeting YAML) for finger keypoints; absolute once loaded.
    pub retarget: Option<PathBuf>,
    /// The hand keypoints (MANO frame: x out of the palm, y toward the thumb, z along the
    /// fingers) in the retargeted hand's root frame: for each of its x, y, z the MANO axis along
    /// it and its sign. Identity for hands whose root is MANO-aligned (dex-retargeting's);
    /// `["y", "x", "z"]` for the sim hand, laid out as a left hand (a mirror).
    pub hand_axes: [(usize, f64); 3],
    pub spacemouse: SpaceMouseSpec,
    pub glove: GloveSpec,
    pub vision_pro: VisionProSpec,
    pub scripted: ScriptedSpec,
}

impl Default for TeleopSpec {
    fn default() -> Self {
        Self {
            rate_hz: 60.0,
            wrist: WristInput::Spacemouse,
            fingers: FingerInput::None,
            clutch: ClutchMode::Toggle,
            clutch_button: Some(0),
            episode_button: Some(1),
            success_button: None,
            failure_button: None,
            discard_button: None,
            task: String::new(),
            operator: String::new(),
            staged_failure: station_msgs::StagedFailure::None,
            max_linear_m_s: 0.25,
            max_angular_rad_s: 1.0,
            input_timeout: Duration::from_millis(200),
            retarget: None,
            hand_axes: [(0, 1.0), (1, 1.0), (2, 1.0)],
            spacemouse: SpaceMouseSpec::default(),
            glove: GloveSpec::default(),
            vision_pro: VisionProSpec::default(),
            scripted: ScriptedSpec::default(),
        }
    }
}

impl WristInput {
    pub const fn name(self) -> &'static str {
        match self {
            WristInput::None => "none",
            WristInput::Spacemouse => "spacemouse",
            WristInput::VisionPro => "vision_pro",
            WristInput::Scripted => "scripted",
        }
    }
}

impl FingerInput {
    pub const fn name(self) -> &'static str {
        match self {
            FingerInput::None => "none",
            FingerInput::Glove => "glove",
            FingerInput::VisionPro => "vision_pro",
            FingerInput::Scripted => "scripted",
        }
    }
}
