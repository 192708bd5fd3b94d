//! FCI wire types, protocol version 5 (libfranka 0.9.0-0.9.2, libfranka-common e6aa0fc).
//!
//! Layouts follow `include/research_interface/robot/service_types.h` (TCP commands) and
//! `rbk_types.h` (UDP state/command) of libfranka-common; all structs there are
//! `#pragma pack(1)` and sent raw from x86/ARM little-endian hosts, so every field is encoded
//! little-endian with no padding, one after the other.

mod codec;
mod recovery_messages;
mod robot_command;
mod robot_errors;
mod robot_state;
mod setter_messages;
mod tcp_messages;

pub use recovery_messages::{
    AutomaticErrorRecoveryRequest, AutomaticErrorRecoveryResponse, ErrorRecoveryStatus,
};
pub use robot_command::{
    ControllerCommand, MotionGeneratorCommand, ROBOT_COMMAND_SIZE, RobotCommand,
};
pub use robot_errors::{ROBOT_ERROR_COUNT, ROBOT_ERROR_NAMES, RobotErrors};
pub use robot_state::{
    ControllerMode, MotionGeneratorMode, ROBOT_STATE_SIZE, RobotMode, RobotState,
};
pub use setter_messages::{
    SetCollisionBehaviorRequest, SetCollisionBehaviorResponse, SetLoadRequest, SetLoadResponse,
    SetterStatus,
};
pub use tcp_messages::{
    COMMAND_HEADER_SIZE, Command, CommandHeader, ConnectRequest, ConnectResponse, ConnectStatus,
    Deviation, MoveControllerMode, MoveMotionGeneratorMode, MoveRequest, MoveResponse, MoveStatus,
    StopMoveRequest, StopMoveResponse, StopMoveStatus, TcpPayload, decode_message, encode_message,
};

/// `research_interface::robot::kVersion` of libfranka 0.9.x.
pub const PROTOCOL_VERSION: u16 = 5;
/// `research_interface::robot::kCommandPort`.
pub const COMMAND_PORT: u16 = 1337;

/// A message that could not be decoded; each variant names the message and, where known, the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("{message}: expected {expected} bytes, got {actual}")]
    WrongLength {
        message: &'static str,
        expected: usize,
        actual: usize,
    },
    #[error("{message}.{field}: ran out of bytes at offset {offset}")]
    Truncated {
        message: &'static str,
        field: &'static str,
        offset: usize,
    },
    #[error("{message}.{field}: {value} is not a valid value")]
    InvalidEnum {
        message: &'static str,
        field: &'static str,
        value: u32,
    },
    #[error("{message}.{field}: byte {value} is not a bool (0 or 1)")]
    InvalidBool {
        message: &'static str,
        field: &'static str,
        value: u8,
    },
    #[error("{message}: header.size says {declared} bytes, the message is {expected}")]
    HeaderSizeMismatch {
        message: &'static str,
        declared: u32,
        expected: usize,
    },
    #[error("{message}: header.command is {actual:?}, expected {expected:?}")]
    UnexpectedCommand {
        message: &'static str,
        expected: Command,
        actual: Command,
    },
}
