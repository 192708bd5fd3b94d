//! The hardware plane: what devices (real or simulated) report and take: camera frames, the
//! arm's and hand's hardware state and commands at 1 kHz, and the sim's world for renderers.

use super::*;

wire_enum! {
    /// Pixel layouts a camera frame can carry.
    pub enum PixelFormat {
        Rgb8 = 1 => "rgb8",
        Bgr8 = 2 => "bgr8",
        Gray8 = 3 => "gray8",
    }
}

impl PixelFormat {
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Rgb8 | PixelFormat::Bgr8 => 3,
            PixelFormat::Gray8 => 1,
        }
    }
}

/// The fixed header in front of a camera frame's `[u8]` pixels (iceoryx2 user header).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, ZeroCopySend, serde::Serialize)]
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

/// What the arm hardware (the Franka through FCI, or the simulated robot) reports every
/// millisecond: the controller's only view of the robot, as libfranka's `RobotState` is.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("station.HandActuatorCommand.v1")]
pub struct HandActuatorCommand {
    pub seq: u64,
    pub stamp_ns: u64,
    pub state_seq: u64,
    pub tau_nm: [f64; HAND_ACTUATED],
}

/// Most `qpos` entries a sim scene may have for [`SimWorldState`]: the largest scene (battery:
/// arm 7 + hand 20 + the cell's free joint 7 + two latches = 36, plus up to three distractors of
/// 7) has 57, and a scene with three free objects would have 69; the sim refuses a model with
/// more.
pub const MAX_QPOS: usize = 72;

/// The simulated world's kinematic state, for renderers (`sim/world/state/v2`): enough for a
/// process that loaded the same scene with the same seed (which places the fixtures) to pose its
/// own copy of the model. Published by the sim every [`SimWorldState::EVERY_STEPS`] steps, with
/// the step as its `seq`; `stamp_ns` is when the pose was
/// true, so it is the exposure time of a frame rendered from it.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend, serde::Serialize)]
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
    #[serde(with = "serde_big_array::BigArray")]
    pub qpos: [f64; MAX_QPOS],
}

impl SimWorldState {
    /// The sim publishes it every this many steps (100 Hz), so `seq` grows by this much.
    pub const EVERY_STEPS: u64 = 10;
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
    SimWorldState,
);
