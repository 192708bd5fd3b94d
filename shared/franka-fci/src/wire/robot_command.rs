//! `research_interface::robot::RobotCommand` (rbk_types.h, v5): our 1 kHz UDP reply.

use super::WireError;
use super::codec::{ByteReader, ByteWriter};

/// `sizeof(RobotCommand)` in v5: message_id u64 + MotionGeneratorCommand (38 doubles + 2 bools
/// = 306) + ControllerCommand (7 doubles = 56) = 370.
pub const ROBOT_COMMAND_SIZE: usize = 370;

/// `MotionGeneratorCommand`. For torque control (joint-velocity generator) `dq_c` stays zero.
#[allow(non_snake_case)] // libfranka's names
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotionGeneratorCommand {
    pub q_c: [f64; 7],
    pub dq_c: [f64; 7],
    pub O_T_EE_c: [f64; 16],
    pub O_dP_EE_c: [f64; 6],
    pub elbow_c: [f64; 2],
    pub valid_elbow: bool,
    /// Set to end the motion cleanly (libfranka's `finishMotion`).
    pub motion_generation_finished: bool,
}

/// `ControllerCommand`: desired joint torques without gravity (the robot adds gravity itself).
#[allow(non_snake_case)] // libfranka's names
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControllerCommand {
    pub tau_J_d: [f64; 7],
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RobotCommand {
    /// Echo of the `RobotState::message_id` this command answers.
    pub message_id: u64,
    pub motion: MotionGeneratorCommand,
    pub control: ControllerCommand,
}

const NAME: &str = "RobotCommand";

impl RobotCommand {
    pub fn encode(&self, out: &mut [u8; ROBOT_COMMAND_SIZE]) {
        let mut w = ByteWriter::new(out);
        w.u64(self.message_id);
        w.f64_array(&self.motion.q_c);
        w.f64_array(&self.motion.dq_c);
        w.f64_array(&self.motion.O_T_EE_c);
        w.f64_array(&self.motion.O_dP_EE_c);
        w.f64_array(&self.motion.elbow_c);
        w.bool(self.motion.valid_elbow);
        w.bool(self.motion.motion_generation_finished);
        w.f64_array(&self.control.tau_J_d);
        debug_assert_eq!(
            w.position(),
            ROBOT_COMMAND_SIZE,
            "RobotCommand field list vs size"
        );
    }

    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(NAME, bytes, ROBOT_COMMAND_SIZE)?;
        let command = Self {
            message_id: r.u64("message_id")?,
            motion: MotionGeneratorCommand {
                q_c: r.f64_array("motion.q_c")?,
                dq_c: r.f64_array("motion.dq_c")?,
                O_T_EE_c: r.f64_array("motion.O_T_EE_c")?,
                O_dP_EE_c: r.f64_array("motion.O_dP_EE_c")?,
                elbow_c: r.f64_array("motion.elbow_c")?,
                valid_elbow: r.bool("motion.valid_elbow")?,
                motion_generation_finished: r.bool("motion.motion_generation_finished")?,
            },
            control: ControllerCommand {
                tau_J_d: r.f64_array("control.tau_J_d")?,
            },
        };
        debug_assert_eq!(
            r.position(),
            ROBOT_COMMAND_SIZE,
            "RobotCommand field list vs size"
        );
        Ok(command)
    }
}
