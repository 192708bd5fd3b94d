use std::io;
use std::net::SocketAddr;
use std::time::Duration;

use crate::net::CommandChannelError;
use crate::wire::{
    ConnectStatus, ErrorRecoveryStatus, MoveStatus, RobotMode, SetterStatus, StopMoveStatus,
    WireError,
};

/// What went wrong talking to the robot; each variant says which step failed.
#[derive(Debug, thiserror::Error)]
pub enum FciError {
    #[error(
        "connecting to FCI at {addr}: connection refused (is FCI enabled in Desk and the brakes open?)"
    )]
    ConnectRefused { addr: SocketAddr },
    #[error("connecting to FCI at {addr}: no answer within {timeout:?}")]
    ConnectTimeout { addr: SocketAddr, timeout: Duration },
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: io::Error,
    },
    #[error("FCI command channel: {0}")]
    Tcp(#[from] CommandChannelError),
    #[error("malformed message from the robot: {0}")]
    Wire(#[from] WireError),
    #[error(
        "FCI protocol version mismatch: this library speaks v{library}, the robot v{robot} \
         (v5 is libfranka 0.9.x; use a matching client or update the robot)"
    )]
    VersionMismatch { library: u16, robot: u16 },
    #[error("robot rejected Connect with status {status:?}")]
    ConnectRejected { status: ConnectStatus },
    #[error("no {command} response from the robot within {timeout:?}")]
    ResponseTimeout {
        command: &'static str,
        timeout: Duration,
    },
    #[error("no RobotState on UDP port {udp_port} within {timeout:?}")]
    StateTimeout { udp_port: u16, timeout: Duration },
    #[error("robot refused to start torque control: Move status {status:?}")]
    MoveRejected { status: MoveStatus },
    #[error("robot refused StopMove: status {status:?}")]
    StopMoveRejected { status: StopMoveStatus },
    #[error(
        "torque control ended by the robot (Move status {status:?}, robot mode {robot_mode:?}, \
         reflex reasons {reflex_reasons:?})"
    )]
    MotionAborted {
        /// `None` when the robot left Move mode without answering the Move command in time.
        status: Option<MoveStatus>,
        robot_mode: RobotMode,
        reflex_reasons: Vec<&'static str>,
    },
    #[error("torque control did not start within {timeout:?} (robot mode {robot_mode:?})")]
    StartTimeout {
        timeout: Duration,
        robot_mode: RobotMode,
    },
    #[error("torque control is not running; call start_torque_control first")]
    NotControlling,
    #[error("torque control is already running")]
    AlreadyControlling,
    #[error("torque for joint {joint} is {value}, not finite; nothing was sent")]
    NonFiniteTorque { joint: usize, value: f64 },
    #[error("robot refused {command}: status {status:?} (robot mode {robot_mode:?})")]
    SettingRejected {
        command: &'static str,
        status: SetterStatus,
        robot_mode: RobotMode,
    },
    #[error("robot refused AutomaticErrorRecovery: status {status:?} (robot mode {robot_mode:?}){}",
        recovery_hint(*status))]
    ErrorRecoveryRejected {
        status: ErrorRecoveryStatus,
        robot_mode: RobotMode,
    },
    #[error("{command} is already waiting for the robot's answer")]
    AlreadyPending { command: &'static str },
    #[error("UDP datagram from the robot is {actual} bytes, a RobotState is {expected}")]
    StateSize { expected: usize, actual: usize },
}

/// What an operator can do about a refused recovery.
fn recovery_hint(status: ErrorRecoveryStatus) -> &'static str {
    match status {
        ErrorRecoveryStatus::ManualErrorRecoveryRequiredRejected => {
            ": guide the arm out of the error by hand (Desk) first"
        }
        ErrorRecoveryStatus::EmergencyAborted => ": release the user stop first",
        _ => "",
    }
}
