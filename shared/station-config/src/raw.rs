//! The station file exactly as written. Every value that a semantic check may reject keeps its
//! span so the error can name the line; integers are read as `i64` so that negative or oversized
//! values get our own message (naming the field) instead of a bare serde type error.

use std::collections::BTreeMap;

use serde::Deserialize;
use toml::Spanned;

use crate::{
    ArmBackendKind, BlendKind, CameraSource, ClutchMode, ErrorRecovery, ExecutorStartMode,
    FingerInput, HandBackendKind, HandSide, PixelFormat, PolicyDevice, PolicyDtype,
    RecorderCompression, RestartPolicy, Scene, ScriptClock, WristInput,
};

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawFile {
    pub station: Spanned<RawStation>,
    #[serde(default)]
    pub service: Vec<Spanned<RawService>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawStation {
    pub name: Spanned<String>,
    pub iceoryx2_config: Spanned<String>,
    pub ipc_prefix: Option<Spanned<String>>,
    pub ipc_root: Option<Spanned<String>>,
    pub heartbeat_timeout_ms: Option<Spanned<i64>>,
    pub ready_timeout_ms: Option<Spanned<i64>>,
    pub stop_timeout_ms: Option<Spanned<i64>>,
    /// A refused SCHED_FIFO or mlockall fails the service's start instead of a warning.
    pub rt_required: Option<Spanned<bool>>,
    /// The simulated world every sim-side service of the station shows.
    pub scene: Option<Spanned<Scene>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawService {
    pub name: Spanned<String>,
    pub binary: Spanned<String>,
    /// Which role table applies and which ports the service has; inferred when absent.
    pub role: Option<Spanned<String>>,
    /// Only for `role = "external"`: a known role takes its settings from its table.
    pub args: Option<Spanned<Vec<String>>>,
    pub env: Option<Spanned<BTreeMap<String, String>>>,
    pub depends_on: Option<Spanned<Vec<Spanned<String>>>>,
    #[serde(default)]
    pub critical: bool,
    #[serde(default)]
    pub cpu_affinity: Vec<Spanned<i64>>,
    pub rt_priority: Option<Spanned<i64>>,
    pub restart: Option<Spanned<RawRestart>>,
    pub camera: Option<Spanned<RawCamera>>,
    pub policy: Option<Spanned<RawPolicy>>,
    pub sim: Option<Spanned<RawSim>>,
    pub arm: Option<Spanned<RawArm>>,
    pub hand: Option<Spanned<RawHand>>,
    pub executor: Option<Spanned<RawExecutor>>,
    pub recorder: Option<Spanned<RawRecorder>>,
    pub teleop: Option<Spanned<RawTeleop>>,
    pub viewer: Option<Spanned<RawViewer>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawSim {
    pub seed: Option<Spanned<i64>>,
    #[serde(default)]
    pub lockstep: bool,
    pub lockstep_hand: Option<Spanned<bool>>,
    pub lockstep_timeout_ms: Option<Spanned<i64>>,
    pub max_steps: Option<Spanned<i64>>,
    pub stage: Option<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawArm {
    pub backend: Option<ArmBackendKind>,
    pub robot_ip: Option<Spanned<String>>,
    pub state_timeout_ms: Option<Spanned<i64>>,
    pub first_state_timeout_ms: Option<Spanned<i64>>,
    pub stiffness_translation_n_per_m: Option<Spanned<f64>>,
    pub damping_translation_n_s_per_m: Option<Spanned<f64>>,
    pub stiffness_rotation_nm_per_rad: Option<Spanned<f64>>,
    pub damping_rotation_nm_s_per_rad: Option<Spanned<f64>>,
    pub stiffness_nullspace_nm_per_rad: Option<Spanned<f64>>,
    pub max_torque_step_nm: Option<Spanned<f64>>,
    pub position_error_clip_m: Option<Spanned<f64>>,
    pub orientation_error_clip: Option<Spanned<f64>>,
    pub fci_port: Option<Spanned<i64>>,
    pub error_recovery: Option<ErrorRecovery>,
    pub collision: Option<Spanned<RawCollision>>,
    pub load: Option<Spanned<RawLoad>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawCollision {
    pub contact_torque_nm: Option<Spanned<Vec<f64>>>,
    pub collision_torque_nm: Option<Spanned<Vec<f64>>>,
    pub contact_force: Option<Spanned<Vec<f64>>>,
    pub collision_force: Option<Spanned<Vec<f64>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLoad {
    pub mass_kg: Option<Spanned<f64>>,
    pub com_in_flange_m: Option<Spanned<Vec<f64>>>,
    pub inertia_kg_m2: Option<Spanned<Vec<f64>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawHand {
    pub backend: Option<HandBackendKind>,
    pub state_timeout_ms: Option<Spanned<i64>>,
    pub first_state_timeout_ms: Option<Spanned<i64>>,
    /// The `tendon` backend's servo bus and hand file.
    pub port: Option<Spanned<String>>,
    pub baud_rate: Option<Spanned<i64>>,
    pub rate_hz: Option<Spanned<i64>>,
    pub hand_file: Option<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawExecutor {
    pub start_mode: Option<ExecutorStartMode>,
    pub request_after: Option<Spanned<i64>>,
    pub blend: Option<BlendKind>,
    pub blend_tau_actions: Option<Spanned<f64>>,
    pub rate_hz: Option<Spanned<f64>>,
    pub starvation_ms: Option<Spanned<i64>>,
    pub teleop_timeout_ms: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawPolicy {
    pub checkpoint: Spanned<String>,
    pub chunk_budget_ms: Option<Spanned<i64>>,
    pub device: Option<PolicyDevice>,
    pub dtype: Option<PolicyDtype>,
    pub pre_encode: Option<bool>,
    pub warmup: Option<Spanned<i64>>,
    pub noise_seed: Option<Spanned<i64>>,
    pub max_frame_age_ms: Option<Spanned<i64>>,
    pub fresh_frame_ms: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRestart {
    pub policy: Option<RestartPolicy>,
    pub backoff_initial_ms: Option<Spanned<i64>>,
    pub backoff_max_ms: Option<Spanned<i64>>,
    pub max_restarts: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawCamera {
    pub name: Spanned<String>,
    pub source: CameraSource,
    pub width: Spanned<i64>,
    pub height: Spanned<i64>,
    /// serde's f64 also accepts a TOML integer, so `rate_hz = 30` works.
    pub rate_hz: Spanned<f64>,
    pub pixel_format: PixelFormat,
    pub max_readers: Option<Spanned<i64>>,
    /// The V4L2 device node, for `source = "v4l2"` only.
    pub device: Option<Spanned<String>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawRecorder {
    pub dir: Option<Spanned<String>>,
    pub compression: Option<RecorderCompression>,
    pub flush_ms: Option<Spanned<i64>>,
    pub min_free_mb: Option<Spanned<i64>>,
    pub task: Option<Spanned<String>>,
    pub operator: Option<Spanned<String>>,
    pub jpeg_cameras: Option<Vec<Spanned<String>>>,
    pub jpeg_quality: Option<Spanned<i64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawViewer {
    pub host: Option<Spanned<String>>,
    pub port: Option<Spanned<i64>>,
    pub camera_rate_hz: Option<Spanned<f64>>,
    pub state_rate_hz: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawTeleop {
    pub rate_hz: Option<Spanned<f64>>,
    pub wrist: Option<WristInput>,
    pub fingers: Option<FingerInput>,
    pub clutch: Option<ClutchMode>,
    pub clutch_button: Option<Spanned<i64>>,
    pub episode_button: Option<Spanned<i64>>,
    pub success_button: Option<Spanned<i64>>,
    pub failure_button: Option<Spanned<i64>>,
    pub discard_button: Option<Spanned<i64>>,
    pub task: Option<Spanned<String>>,
    pub operator: Option<Spanned<String>>,
    pub staged_failure: Option<Spanned<String>>,
    pub max_linear_m_s: Option<Spanned<f64>>,
    pub max_angular_rad_s: Option<Spanned<f64>>,
    pub input_timeout_ms: Option<Spanned<i64>>,
    pub retarget: Option<Spanned<String>>,
    pub hand_axes: Option<Spanned<Vec<String>>>,
    pub spacemouse: Option<Spanned<RawSpaceMouse>>,
    pub glove: Option<Spanned<RawGlove>>,
    pub vision_pro: Option<Spanned<RawVisionPro>>,
    pub scripted: Option<Spanned<RawScripted>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawSpaceMouse {
    pub socket: Option<Spanned<String>>,
    pub deadband: Option<Spanned<i64>>,
    pub full_scale: Option<Spanned<f64>>,
    pub linear_m_s: Option<Spanned<f64>>,
    pub angular_rad_s: Option<Spanned<f64>>,
    pub axes: Option<Spanned<Vec<String>>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawGlove {
    pub listen: Option<Spanned<String>>,
    pub replay: Option<Spanned<String>>,
    pub replay_loop: Option<bool>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawVisionPro {
    pub host: Option<Spanned<String>>,
    pub port: Option<Spanned<i64>>,
    pub side: Option<HandSide>,
    pub translation_scale: Option<Spanned<f64>>,
    pub yaw_deg: Option<Spanned<f64>>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawScripted {
    pub file: Option<Spanned<String>>,
    #[serde(rename = "loop")]
    pub looped: Option<bool>,
    pub clock: Option<ScriptClock>,
}
