//! `research_interface::robot::RobotState` (rbk_types.h, v5): the 1 kHz UDP datagram from the robot.

use super::WireError;
use super::codec::{ByteReader, ByteWriter, wire_enum};
use super::robot_errors::{ROBOT_ERROR_COUNT, RobotErrors};

/// `sizeof(research_interface::robot::RobotState)` in v5: u64 + 284 doubles + 2 mode bytes +
/// 2 x 41 error bools + robot_mode byte + success-rate double = 8 + 2272 + 2 + 82 + 1 + 8.
pub const ROBOT_STATE_SIZE: usize = 2373;

wire_enum! {
    /// `MotionGeneratorMode` of the state (uint8); Idle = 0, so numbers differ from Move's enum.
    MotionGeneratorMode: u8 {
        Idle = 0,
        JointPosition = 1,
        JointVelocity = 2,
        CartesianPosition = 3,
        CartesianVelocity = 4,
    }
}

wire_enum! {
    /// `ControllerMode` of the state (uint8).
    ControllerMode: u8 {
        JointImpedance = 0,
        CartesianImpedance = 1,
        ExternalController = 2,
        Other = 3,
    }
}

wire_enum! {
    /// `RobotMode` (uint8).
    RobotMode: u8 {
        Other = 0,
        Idle = 1,
        Move = 2,
        Guiding = 3,
        Reflex = 4,
        UserStopped = 5,
        AutomaticErrorRecovery = 6,
    }
}

/// The state datagram, field for field in wire order. Names are libfranka's (frames in capitals:
/// O base, EE end effector, F flange, NE nominal EE, K stiffness frame); matrices are 4x4
/// column-major. `message_id` counts milliseconds on the robot and must be echoed in commands.
#[allow(non_snake_case)] // libfranka's names, so the fields can be looked up in its docs
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    pub message_id: u64,
    pub O_T_EE: [f64; 16],
    pub O_T_EE_d: [f64; 16],
    pub F_T_EE: [f64; 16],
    pub EE_T_K: [f64; 16],
    pub F_T_NE: [f64; 16],
    pub NE_T_EE: [f64; 16],
    pub m_ee: f64,
    pub I_ee: [f64; 9],
    pub F_x_Cee: [f64; 3],
    pub m_load: f64,
    pub I_load: [f64; 9],
    pub F_x_Cload: [f64; 3],
    pub elbow: [f64; 2],
    pub elbow_d: [f64; 2],
    pub tau_J: [f64; 7],
    pub tau_J_d: [f64; 7],
    pub dtau_J: [f64; 7],
    pub q: [f64; 7],
    pub q_d: [f64; 7],
    pub dq: [f64; 7],
    pub dq_d: [f64; 7],
    pub ddq_d: [f64; 7],
    pub joint_contact: [f64; 7],
    pub cartesian_contact: [f64; 6],
    pub joint_collision: [f64; 7],
    pub cartesian_collision: [f64; 6],
    pub tau_ext_hat_filtered: [f64; 7],
    pub O_F_ext_hat_K: [f64; 6],
    pub K_F_ext_hat_K: [f64; 6],
    pub O_dP_EE_d: [f64; 6],
    pub O_ddP_O: [f64; 3],
    pub elbow_c: [f64; 2],
    pub delbow_c: [f64; 2],
    pub ddelbow_c: [f64; 2],
    pub O_T_EE_c: [f64; 16],
    pub O_dP_EE_c: [f64; 6],
    pub O_ddP_EE_c: [f64; 6],
    pub theta: [f64; 7],
    pub dtheta: [f64; 7],
    pub motion_generator_mode: MotionGeneratorMode,
    pub controller_mode: ControllerMode,
    pub errors: RobotErrors,
    pub reflex_reason: RobotErrors,
    pub robot_mode: RobotMode,
    pub control_command_success_rate: f64,
}

impl Default for RobotState {
    fn default() -> Self {
        Self {
            message_id: 0,
            O_T_EE: [0.0; 16],
            O_T_EE_d: [0.0; 16],
            F_T_EE: [0.0; 16],
            EE_T_K: [0.0; 16],
            F_T_NE: [0.0; 16],
            NE_T_EE: [0.0; 16],
            m_ee: 0.0,
            I_ee: [0.0; 9],
            F_x_Cee: [0.0; 3],
            m_load: 0.0,
            I_load: [0.0; 9],
            F_x_Cload: [0.0; 3],
            elbow: [0.0; 2],
            elbow_d: [0.0; 2],
            tau_J: [0.0; 7],
            tau_J_d: [0.0; 7],
            dtau_J: [0.0; 7],
            q: [0.0; 7],
            q_d: [0.0; 7],
            dq: [0.0; 7],
            dq_d: [0.0; 7],
            ddq_d: [0.0; 7],
            joint_contact: [0.0; 7],
            cartesian_contact: [0.0; 6],
            joint_collision: [0.0; 7],
            cartesian_collision: [0.0; 6],
            tau_ext_hat_filtered: [0.0; 7],
            O_F_ext_hat_K: [0.0; 6],
            K_F_ext_hat_K: [0.0; 6],
            O_dP_EE_d: [0.0; 6],
            O_ddP_O: [0.0; 3],
            elbow_c: [0.0; 2],
            delbow_c: [0.0; 2],
            ddelbow_c: [0.0; 2],
            O_T_EE_c: [0.0; 16],
            O_dP_EE_c: [0.0; 6],
            O_ddP_EE_c: [0.0; 6],
            theta: [0.0; 7],
            dtheta: [0.0; 7],
            motion_generator_mode: MotionGeneratorMode::Idle,
            controller_mode: ControllerMode::Other,
            errors: RobotErrors::default(),
            reflex_reason: RobotErrors::default(),
            robot_mode: RobotMode::Other,
            control_command_success_rate: 0.0,
        }
    }
}

const NAME: &str = "RobotState";

impl RobotState {
    pub fn encode(&self, out: &mut [u8; ROBOT_STATE_SIZE]) {
        let mut w = ByteWriter::new(out);
        w.u64(self.message_id);
        w.f64_array(&self.O_T_EE);
        w.f64_array(&self.O_T_EE_d);
        w.f64_array(&self.F_T_EE);
        w.f64_array(&self.EE_T_K);
        w.f64_array(&self.F_T_NE);
        w.f64_array(&self.NE_T_EE);
        w.f64(self.m_ee);
        w.f64_array(&self.I_ee);
        w.f64_array(&self.F_x_Cee);
        w.f64(self.m_load);
        w.f64_array(&self.I_load);
        w.f64_array(&self.F_x_Cload);
        w.f64_array(&self.elbow);
        w.f64_array(&self.elbow_d);
        w.f64_array(&self.tau_J);
        w.f64_array(&self.tau_J_d);
        w.f64_array(&self.dtau_J);
        w.f64_array(&self.q);
        w.f64_array(&self.q_d);
        w.f64_array(&self.dq);
        w.f64_array(&self.dq_d);
        w.f64_array(&self.ddq_d);
        w.f64_array(&self.joint_contact);
        w.f64_array(&self.cartesian_contact);
        w.f64_array(&self.joint_collision);
        w.f64_array(&self.cartesian_collision);
        w.f64_array(&self.tau_ext_hat_filtered);
        w.f64_array(&self.O_F_ext_hat_K);
        w.f64_array(&self.K_F_ext_hat_K);
        w.f64_array(&self.O_dP_EE_d);
        w.f64_array(&self.O_ddP_O);
        w.f64_array(&self.elbow_c);
        w.f64_array(&self.delbow_c);
        w.f64_array(&self.ddelbow_c);
        w.f64_array(&self.O_T_EE_c);
        w.f64_array(&self.O_dP_EE_c);
        w.f64_array(&self.O_ddP_EE_c);
        w.f64_array(&self.theta);
        w.f64_array(&self.dtheta);
        w.u8(self.motion_generator_mode.to_wire());
        w.u8(self.controller_mode.to_wire());
        w.bool_array(&self.errors.0);
        w.bool_array(&self.reflex_reason.0);
        w.u8(self.robot_mode.to_wire());
        w.f64(self.control_command_success_rate);
        debug_assert_eq!(
            w.position(),
            ROBOT_STATE_SIZE,
            "RobotState field list vs size"
        );
    }

    /// Decodes one datagram; fails on any size but [`ROBOT_STATE_SIZE`] or an invalid enum/bool.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(NAME, bytes, ROBOT_STATE_SIZE)?;
        let state = Self {
            message_id: r.u64("message_id")?,
            O_T_EE: r.f64_array("O_T_EE")?,
            O_T_EE_d: r.f64_array("O_T_EE_d")?,
            F_T_EE: r.f64_array("F_T_EE")?,
            EE_T_K: r.f64_array("EE_T_K")?,
            F_T_NE: r.f64_array("F_T_NE")?,
            NE_T_EE: r.f64_array("NE_T_EE")?,
            m_ee: r.f64("m_ee")?,
            I_ee: r.f64_array("I_ee")?,
            F_x_Cee: r.f64_array("F_x_Cee")?,
            m_load: r.f64("m_load")?,
            I_load: r.f64_array("I_load")?,
            F_x_Cload: r.f64_array("F_x_Cload")?,
            elbow: r.f64_array("elbow")?,
            elbow_d: r.f64_array("elbow_d")?,
            tau_J: r.f64_array("tau_J")?,
            tau_J_d: r.f64_array("tau_J_d")?,
            dtau_J: r.f64_array("dtau_J")?,
            q: r.f64_array("q")?,
            q_d: r.f64_array("q_d")?,
            dq: r.f64_array("dq")?,
            dq_d: r.f64_array("dq_d")?,
            ddq_d: r.f64_array("ddq_d")?,
            joint_contact: r.f64_array("joint_contact")?,
            cartesian_contact: r.f64_array("cartesian_contact")?,
            joint_collision: r.f64_array("joint_collision")?,
            cartesian_collision: r.f64_array("cartesian_collision")?,
            tau_ext_hat_filtered: r.f64_array("tau_ext_hat_filtered")?,
            O_F_ext_hat_K: r.f64_array("O_F_ext_hat_K")?,
            K_F_ext_hat_K: r.f64_array("K_F_ext_hat_K")?,
            O_dP_EE_d: r.f64_array("O_dP_EE_d")?,
            O_ddP_O: r.f64_array("O_ddP_O")?,
            elbow_c: r.f64_array("elbow_c")?,
            delbow_c: r.f64_array("delbow_c")?,
            ddelbow_c: r.f64_array("ddelbow_c")?,
            O_T_EE_c: r.f64_array("O_T_EE_c")?,
            O_dP_EE_c: r.f64_array("O_dP_EE_c")?,
            O_ddP_EE_c: r.f64_array("O_ddP_EE_c")?,
            theta: r.f64_array("theta")?,
            dtheta: r.f64_array("dtheta")?,
            motion_generator_mode: r
                .enum_u8("motion_generator_mode", MotionGeneratorMode::from_wire)?,
            controller_mode: r.enum_u8("controller_mode", ControllerMode::from_wire)?,
            errors: RobotErrors(r.bool_array::<ROBOT_ERROR_COUNT>("errors")?),
            reflex_reason: RobotErrors(r.bool_array::<ROBOT_ERROR_COUNT>("reflex_reason")?),
            robot_mode: r.enum_u8("robot_mode", RobotMode::from_wire)?,
            control_command_success_rate: r.f64("control_command_success_rate")?,
        };
        debug_assert_eq!(
            r.position(),
            ROBOT_STATE_SIZE,
            "RobotState field list vs size"
        );
        Ok(state)
    }

    /// Reads only `message_id` (the first 8 bytes), to pick the newest of several datagrams
    /// without decoding each one.
    pub fn peek_message_id(bytes: &[u8]) -> Option<u64> {
        let head: [u8; 8] = bytes.get(..8)?.try_into().ok()?;
        Some(u64::from_le_bytes(head))
    }
}
