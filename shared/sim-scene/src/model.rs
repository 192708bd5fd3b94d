//! The MJCF files of the sim (embedded at build time, so the binary needs no model folder), the
//! scenes they compose into, and the joint and actuator names the world is indexed by.
//!
//! [`build`] is the one path that compiles a scene for an episode seed (its [`TaskConfig`]
//! included): the sim's world and every camera renderer's copy come from it, so a seed gives
//! them bit-identical models.

use crate::SceneError;
use crate::task::{TaskConfig, Workspace};
use mujoco_rs::prelude::*;
use mujoco_rs::wrappers::MjVfs;
use station_msgs::ARM_JOINTS;
use std::sync::Once;
use std::sync::atomic::{AtomicU64, Ordering};

const COMMON: &str = include_str!("../models/common.xml");
const TABLE: &str = include_str!("../models/table.xml");
const PANDA: &str = include_str!("../models/panda.xml");
const HAND: &str = include_str!("../models/hand.xml");
const HAND_IO: &str = include_str!("../models/hand_io.xml");
const NO_HAND: &str = include_str!("../models/no_hand.xml");
const NO_HAND_IO: &str = include_str!("../models/no_hand_io.xml");
const WRIST_CAMERAS: &str = include_str!("../models/wrist_cameras.xml");

/// The scene the station file names (`[station] scene`): one enum for the file and the model.
pub use station_config::Scene;

/// What the sim model knows of each scene: its MJCF file, its movable objects and fixtures.
pub trait SceneModel {
    /// The scene's own MJCF file (composed with the arm, hand and cameras by [`build`]).
    fn xml(self) -> &'static str;
    /// The free joints of the scene's movable objects (randomised at reset).
    fn objects(self) -> &'static [&'static str];
    /// Half-widths of the uniform noise the reset adds to each movable object: x, y (m), yaw
    /// (rad).
    fn object_noise(self) -> (f64, f64, f64);
    /// The mocap bodies of the scene's fixtures (randomised at reset).
    fn fixtures(self) -> &'static [&'static str];
    /// Mocap bodies that stand in the slots of the scene's one fixture, one a slot: at reset
    /// each either moves with the fixture or is parked out of sight ([`PARKED_Z_M`]), so the
    /// seed draws which slots are taken.
    fn slot_occupants(self) -> &'static [&'static str];
}

/// Where a slot's occupant goes when its slot is free: under the table top, out of every
/// camera's sight and of the robot's reach.
pub const PARKED_Z_M: f64 = -0.4;

impl SceneModel for Scene {
    fn xml(self) -> &'static str {
        match self {
            Scene::Arm => include_str!("../models/scene_arm.xml"),
            Scene::Table => include_str!("../models/scene_table.xml"),
            Scene::Bread => include_str!("../models/scene_bread.xml"),
            Scene::Bottles => include_str!("../models/scene_bottles.xml"),
            Scene::Battery => include_str!("../models/scene_battery.xml"),
        }
    }

    fn objects(self) -> &'static [&'static str] {
        match self {
            Scene::Arm | Scene::Table => &[],
            Scene::Bread => &["bread_free"],
            Scene::Bottles => &["bottle_free"],
            Scene::Battery => &["battery_free"],
        }
    }

    // The loaf stays where a hand can reach it lengthwise, the lying bottle too.
    fn object_noise(self) -> (f64, f64, f64) {
        match self {
            Scene::Bread => (0.06, 0.08, 0.6),
            Scene::Bottles => (0.05, 0.06, 0.5),
            _ => (0.04, 0.04, std::f64::consts::PI),
        }
    }

    fn fixtures(self) -> &'static [&'static str] {
        match self {
            Scene::Arm | Scene::Table => &[],
            Scene::Bread => &["basket"],
            Scene::Bottles => &["rack"],
            Scene::Battery => &["holder"],
        }
    }

    fn slot_occupants(self) -> &'static [&'static str] {
        match self {
            Scene::Bottles => &["occupant_0", "occupant_1", "occupant_2", "occupant_3"],
            _ => &[],
        }
    }
}

/// Half-widths of the uniform noise the reset adds to each fixture's (mocap) x, y (m).
pub const FIXTURE_NOISE_M: [f64; 2] = [0.04, 0.03];

/// The arm's start pose before randomisation (the Franka "ready" pose).
pub const ARM_READY_Q: [f64; ARM_JOINTS] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];
/// Half-width of the uniform noise added to each arm joint at reset.
pub const ARM_START_NOISE_RAD: f64 = 0.1;

/// Panda limits (docs/architecture.md section 6).
pub const ARM_Q_MIN: [f64; ARM_JOINTS] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
pub const ARM_Q_MAX: [f64; ARM_JOINTS] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
pub const ARM_TAU_MAX: [f64; ARM_JOINTS] = [87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0];

/// The MuJoCo cameras of every scene, named like the station's cameras (`[service.camera] name`).
pub const CAMERA_NAMES: [&str; 3] = ["wrist_top", "wrist_bottom", "overhead"];

/// Arm joint names, J1..J7.
pub const ARM_JOINT_NAMES: [&str; 7] = [
    "joint1", "joint2", "joint3", "joint4", "joint5", "joint6", "joint7",
];
pub const ARM_ACTUATOR_NAMES: [&str; 7] = [
    "motor1", "motor2", "motor3", "motor4", "motor5", "motor6", "motor7",
];

/// The hand joint orders are part of the message contract (`station-msgs`).
pub use station_msgs::{HAND_ACTUATED_NAMES, HAND_JOINT_NAMES};

/// Touch sensors in `fingertip_force_n` order.
pub const FINGERTIP_SENSOR_NAMES: [&str; 5] = [
    "thumb_touch",
    "index_touch",
    "middle_touch",
    "ring_touch",
    "little_touch",
];

/// (DIP, PIP) pairs coupled by an equality constraint.
pub const DIP_PIP: [(&str, &str); 4] = [
    ("index_dip", "index_pip"),
    ("middle_dip", "middle_pip"),
    ("ring_dip", "ring_pip"),
    ("little_dip", "little_pip"),
];

static MUJOCO_WARNINGS: AtomicU64 = AtomicU64::new(0);
static LOG_HANDLER: Once = Once::new();

/// MuJoCo messages go to stderr with a `sim: mujoco` prefix. Model-compile errors come back from
/// the loader as [`SceneError::Model`]; a warning is counted ([`mujoco_warnings`]) and the sim's
/// world also turns the step warnings it cares about into errors (its `World::step`). MuJoCo's fatal
/// `mju_error` (a broken invariant, never a model error) cannot unwind into Rust: the handler
/// prints it and mujoco-rs ends the process with status 1, which the orchestrator sees.
fn mujoco_log(message: &MjLogMessage) {
    match message.level() {
        MjtLogLevel::mjLOG_ERROR => {
            eprintln!("sim: mujoco error: {}", message.subject());
        }
        MjtLogLevel::mjLOG_WARNING => {
            MUJOCO_WARNINGS.fetch_add(1, Ordering::Relaxed);
            eprintln!("sim: mujoco warning: {}", message.subject());
        }
        _ => {}
    }
}

/// Installs the MuJoCo log handler once per process (before the first model is loaded).
pub fn install_mujoco_log_handler() {
    LOG_HANDLER.call_once(|| {
        // SAFETY: the `Once` makes this the first MuJoCo call of the process that goes through
        // here, and every load goes through `load`, which calls this first; the handler only
        // touches an atomic and stderr, so it is thread-safe.
        unsafe { set_log_handler(mujoco_log) };
    });
}

/// Warnings MuJoCo reported through the handler since the process started.
pub fn mujoco_warnings() -> u64 {
    MUJOCO_WARNINGS.load(Ordering::Relaxed)
}

/// Compiles `scene` for episode `seed`: draws its task config (table, background, lighting,
/// distractors placed clear of the task) and compiles the model that shows it. Deterministic: a
/// seed gives the same config and a bit-identical model on every call and machine.
pub fn build(scene: Scene, seed: u64) -> Result<(MjModel, TaskConfig), SceneError> {
    // The distractors' room is measured on the scene without them.
    let plain = compile(scene, &TaskConfig::plain())?;
    let task = TaskConfig::draw(seed, &Workspace::of(scene, &plain)?);
    let model = compile(scene, &task)?;
    Ok((model, task))
}

/// Compiles a scene in its plain look ([`TaskConfig::plain`]: no randomisation, no distractors).
pub fn load(scene: Scene) -> Result<MjModel, SceneError> {
    compile(scene, &TaskConfig::plain())
}

/// Compiles a scene from the embedded MJCF files and the task config's `task.xml`.
fn compile(scene: Scene, task: &TaskConfig) -> Result<MjModel, SceneError> {
    install_mujoco_log_handler();
    let err = |message: String| SceneError::Model {
        scene: scene.name(),
        message,
    };
    let mut vfs = MjVfs::new();
    let (hand, hand_io) = if scene.has_hand() {
        (HAND, HAND_IO)
    } else {
        (NO_HAND, NO_HAND_IO)
    };
    let scene_file = format!("scene_{}.xml", scene.name());
    let task_xml = task.mjcf();
    for (name, text) in [
        ("common.xml", COMMON),
        ("table.xml", TABLE),
        ("panda.xml", PANDA),
        ("hand.xml", hand),
        ("hand_io.xml", hand_io),
        ("wrist_cameras.xml", WRIST_CAMERAS),
        ("task.xml", task_xml.as_str()),
        (scene_file.as_str(), scene.xml()),
    ] {
        vfs.add_from_buffer(name, text.as_bytes())
            .map_err(|e| err(format!("{name}: {e}")))?;
    }
    MjModel::from_xml_vfs(&scene_file, &vfs).map_err(|e| err(e.to_string()))
}

/// Compiles MJCF text (used by tests to check that a broken model is an error, not an abort).
pub fn load_xml(xml: &str) -> Result<MjModel, SceneError> {
    install_mujoco_log_handler();
    MjModel::from_xml_string(xml).map_err(|e| SceneError::Model {
        scene: "(xml)",
        message: e.to_string(),
    })
}
