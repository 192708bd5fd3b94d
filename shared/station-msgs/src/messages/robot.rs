//! The robot plane: the arm and hand as their controllers report them, the targets they take,
//! and what a teleoperator asks for.

use super::*;

/// A rigid pose: position in metres and orientation as a unit quaternion (x, y, z, w).
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize)]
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

wire_enum! {
    /// Who is driving the robot, as the controllers and the executor report it.
    pub enum ControlMode {
        Idle = 0 => "idle",
        Tracking = 1 => "tracking",
        /// Targets went stale or were refused: holding the last pose at zero velocity.
        Hold = 2 => "hold",
        /// The hardware braked on its own (lost commands, a reflex).
        Braked = 3 => "braked",
        Fault = 4 => "fault",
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("station.HandTarget.v1")]
pub struct HandTarget {
    pub seq: u64,
    pub stamp_ns: u64,
    pub actuated_rad: [f64; HAND_ACTUATED],
}

wire_enum! {
    /// Which input device produced a [`TeleopCommand`]'s wrist target.
    pub enum TeleopSource {
        None = 0 => "none",
        SpaceMouse = 1 => "spacemouse",
        VisionPro = 2 => "vision_pro",
        Glove = 3 => "glove",
        Scripted = 4 => "scripted",
    }
}

/// What the teleoperator asks for, at the teleop service's rate (30 Hz or more).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("station.TeleopCommand.v2")]
pub struct TeleopCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub ee_target_in_base: Pose,
    pub hand_rad: [f64; HAND_ACTUATED],
    /// Non-zero while the clutch is engaged (the robot follows only then).
    pub clutch: u32,
    /// One bit per button, as the operator holds them now.
    pub buttons: u32,
    /// When the newest wrist input behind this command was received (monotonic; 0: none yet):
    /// input-to-target latency is measured from here.
    pub wrist_input_ns: u64,
    /// When the newest finger input behind `hand_rad` was received (0: none yet, the hand holds).
    pub finger_input_ns: u64,
    /// A [`TeleopSource`] code: the wrist's device.
    pub wrist_source: u32,
    /// A [`TeleopSource`] code: the fingers' device.
    pub finger_source: u32,
}

wire_enum! {
    /// What an [`ArmRequest`] asks the arm controller for.
    pub enum ArmRequestKind {
        /// Clear the robot's reflex (FCI AutomaticErrorRecovery) and take the arm back under
        /// torque control, holding where it stands.
        RecoverFromReflex = 1 => "recover_from_reflex",
    }
}

/// A command by hand (`station-cmd arm-recover`) to the arm controller: the operator's decision
/// that a braked robot may move again. Any number of clients may send, and resend until they
/// see the answer (`arm/state` leaving `braked`, or the reason in the arm's heartbeat); the arm
/// handles each `request_id` once.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("station.ArmRequest.v1")]
pub struct ArmRequest {
    pub seq: u64,
    pub stamp_ns: u64,
    /// Chosen by the client (its pid in the high half), never 0.
    pub request_id: u64,
    /// An [`ArmRequestKind`] code.
    pub kind: u32,
    pub _pad: u32,
}

stamped!(
    ArmState,
    ArmTarget,
    ArmRequest,
    HandState,
    HandTarget,
    TeleopCommand,
);
