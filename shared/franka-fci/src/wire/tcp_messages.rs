//! TCP (port 1337) command messages: a 12-byte header then the request/response struct.
//!
//! libfranka sends `CommandMessage<T> { CommandHeader header; uint8_t payload[sizeof(T)]; }` with
//! `header.size` = the whole message including the header. Requests without fields (StopMove)
//! are the header alone.

use super::WireError;
use super::codec::{ByteReader, ByteWriter, wire_enum};

/// `sizeof(CommandHeader)`: command u32, command_id u32, size u32.
pub const COMMAND_HEADER_SIZE: usize = 12;

wire_enum! {
    /// `research_interface::robot::Command` (uint32).
    Command: u32 {
        Connect = 0,
        Move = 1,
        StopMove = 2,
        GetCartesianLimit = 3,
        SetCollisionBehavior = 4,
        SetJointImpedance = 5,
        SetCartesianImpedance = 6,
        SetGuidingMode = 7,
        SetEEToK = 8,
        SetNEToEE = 9,
        SetLoad = 10,
        SetFilters = 11,
        AutomaticErrorRecovery = 12,
        LoadModelLibrary = 13,
    }
}

/// `CommandHeader`: which command, the id the response will echo, total message size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandHeader {
    pub command: Command,
    pub command_id: u32,
    pub size: u32,
}

impl CommandHeader {
    pub fn encode(&self, out: &mut [u8; COMMAND_HEADER_SIZE]) {
        let mut w = ByteWriter::new(out);
        w.u32(self.command.to_wire());
        w.u32(self.command_id);
        w.u32(self.size);
    }

    /// Decodes the first 12 bytes of `bytes` (the rest may be payload).
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        let head = bytes
            .get(..COMMAND_HEADER_SIZE)
            .ok_or(WireError::WrongLength {
                message: "CommandHeader",
                expected: COMMAND_HEADER_SIZE,
                actual: bytes.len(),
            })?;
        let mut r = ByteReader::exact("CommandHeader", head, COMMAND_HEADER_SIZE)?;
        Ok(Self {
            command: r.enum_u32("command", Command::from_wire)?,
            command_id: r.u32("command_id")?,
            size: r.u32("size")?,
        })
    }
}

/// The fixed-size body of one request or response, after the header.
pub trait TcpPayload: Sized {
    const COMMAND: Command;
    /// For errors, e.g. "Connect::Request".
    const NAME: &'static str;
    /// `sizeof` the C++ struct (0 for field-less requests).
    const PAYLOAD_SIZE: usize;
    const MESSAGE_SIZE: usize = COMMAND_HEADER_SIZE + Self::PAYLOAD_SIZE;

    fn encode_payload(&self, out: &mut [u8]);
    fn decode_payload(payload: &[u8]) -> Result<Self, WireError>;
}

/// Header + payload, ready for the socket. TCP messages are rare (setup/teardown), so a `Vec`.
pub fn encode_message<P: TcpPayload>(command_id: u32, payload: &P) -> Vec<u8> {
    let mut bytes = vec![0u8; P::MESSAGE_SIZE];
    let header = CommandHeader {
        command: P::COMMAND,
        command_id,
        // Message sizes are tens of bytes; the cast cannot truncate.
        size: P::MESSAGE_SIZE as u32,
    };
    let (head, body) = bytes.split_at_mut(COMMAND_HEADER_SIZE);
    let mut head_array = [0u8; COMMAND_HEADER_SIZE];
    header.encode(&mut head_array);
    head.copy_from_slice(&head_array);
    payload.encode_payload(body);
    bytes
}

/// Decodes one complete message, checking the exact length, the command and `header.size`.
pub fn decode_message<P: TcpPayload>(bytes: &[u8]) -> Result<(CommandHeader, P), WireError> {
    if bytes.len() != P::MESSAGE_SIZE {
        return Err(WireError::WrongLength {
            message: P::NAME,
            expected: P::MESSAGE_SIZE,
            actual: bytes.len(),
        });
    }
    let header = CommandHeader::decode(bytes)?;
    if header.command != P::COMMAND {
        return Err(WireError::UnexpectedCommand {
            message: P::NAME,
            expected: P::COMMAND,
            actual: header.command,
        });
    }
    if header.size as usize != P::MESSAGE_SIZE {
        return Err(WireError::HeaderSizeMismatch {
            message: P::NAME,
            declared: header.size,
            expected: P::MESSAGE_SIZE,
        });
    }
    let payload = P::decode_payload(&bytes[COMMAND_HEADER_SIZE..])?;
    Ok((header, payload))
}

// ---- Connect ----

wire_enum! {
    /// `Connect::Status` (uint8).
    ConnectStatus: u8 { Success = 0, IncompatibleLibraryVersion = 1 }
}

/// `Connect::Request`: our protocol version and the UDP port the robot should stream state to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectRequest {
    pub version: u16,
    pub udp_port: u16,
}

impl TcpPayload for ConnectRequest {
    const COMMAND: Command = Command::Connect;
    const NAME: &'static str = "Connect::Request";
    const PAYLOAD_SIZE: usize = 4;

    fn encode_payload(&self, out: &mut [u8]) {
        let mut w = ByteWriter::new(out);
        w.u16(self.version);
        w.u16(self.udp_port);
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            version: r.u16("version")?,
            udp_port: r.u16("udp_port")?,
        })
    }
}

/// `Connect::Response`: status, then the robot's own protocol version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConnectResponse {
    pub status: ConnectStatus,
    pub version: u16,
}

impl TcpPayload for ConnectResponse {
    const COMMAND: Command = Command::Connect;
    const NAME: &'static str = "Connect::Response";
    const PAYLOAD_SIZE: usize = 3;

    fn encode_payload(&self, out: &mut [u8]) {
        let mut w = ByteWriter::new(out);
        w.u8(self.status.to_wire());
        w.u16(self.version);
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            status: r.enum_u8("status", ConnectStatus::from_wire)?,
            version: r.u16("version")?,
        })
    }
}

// ---- Move ----

wire_enum! {
    /// `Move::ControllerMode` (uint32). Not the same numbering as the state's `ControllerMode`.
    MoveControllerMode: u32 { JointImpedance = 0, CartesianImpedance = 1, ExternalController = 2 }
}

wire_enum! {
    /// `Move::MotionGeneratorMode` (uint32). Has no Idle, unlike the state's enum, so
    /// JointVelocity is 1 here and 2 in `RobotState::motion_generator_mode`.
    MoveMotionGeneratorMode: u32 {
        JointPosition = 0,
        JointVelocity = 1,
        CartesianPosition = 2,
        CartesianVelocity = 3,
    }
}

wire_enum! {
    /// `Move::Status` (uint8).
    MoveStatus: u8 {
        Success = 0,
        MotionStarted = 1,
        Preempted = 2,
        CommandNotPossibleRejected = 3,
        StartAtSingularPoseRejected = 4,
        InvalidArgumentRejected = 5,
        ReflexAborted = 6,
        EmergencyAborted = 7,
        InputErrorAborted = 8,
        Aborted = 9,
    }
}

/// `Move::Deviation`: allowed path / goal deviation (m, rad, rad).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deviation {
    pub translation: f64,
    pub rotation: f64,
    pub elbow: f64,
}

impl Deviation {
    /// `ControlLoop::kDefaultDeviation` of libfranka 0.9: {10.0, 3.12, 2*pi}.
    pub const LIBFRANKA_DEFAULT: Self = Self {
        translation: 10.0,
        rotation: 3.12,
        elbow: 2.0 * std::f64::consts::PI,
    };
}

/// `Move::Request`: which controller and motion generator to start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MoveRequest {
    pub controller_mode: MoveControllerMode,
    pub motion_generator_mode: MoveMotionGeneratorMode,
    pub maximum_path_deviation: Deviation,
    pub maximum_goal_pose_deviation: Deviation,
}

impl MoveRequest {
    /// What libfranka's `Robot::control(torque callback)` sends: our own torques
    /// (external controller) on top of a joint-velocity generator that always commands zero.
    pub const TORQUE_CONTROL: Self = Self {
        controller_mode: MoveControllerMode::ExternalController,
        motion_generator_mode: MoveMotionGeneratorMode::JointVelocity,
        maximum_path_deviation: Deviation::LIBFRANKA_DEFAULT,
        maximum_goal_pose_deviation: Deviation::LIBFRANKA_DEFAULT,
    };
}

impl TcpPayload for MoveRequest {
    const COMMAND: Command = Command::Move;
    const NAME: &'static str = "Move::Request";
    const PAYLOAD_SIZE: usize = 4 + 4 + 2 * 3 * 8;

    fn encode_payload(&self, out: &mut [u8]) {
        let mut w = ByteWriter::new(out);
        w.u32(self.controller_mode.to_wire());
        w.u32(self.motion_generator_mode.to_wire());
        for deviation in [
            self.maximum_path_deviation,
            self.maximum_goal_pose_deviation,
        ] {
            w.f64(deviation.translation);
            w.f64(deviation.rotation);
            w.f64(deviation.elbow);
        }
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        let controller_mode = r.enum_u32("controller_mode", MoveControllerMode::from_wire)?;
        let motion_generator_mode =
            r.enum_u32("motion_generator_mode", MoveMotionGeneratorMode::from_wire)?;
        let maximum_path_deviation = Deviation {
            translation: r.f64("maximum_path_deviation.translation")?,
            rotation: r.f64("maximum_path_deviation.rotation")?,
            elbow: r.f64("maximum_path_deviation.elbow")?,
        };
        let maximum_goal_pose_deviation = Deviation {
            translation: r.f64("maximum_goal_pose_deviation.translation")?,
            rotation: r.f64("maximum_goal_pose_deviation.rotation")?,
            elbow: r.f64("maximum_goal_pose_deviation.elbow")?,
        };
        Ok(Self {
            controller_mode,
            motion_generator_mode,
            maximum_path_deviation,
            maximum_goal_pose_deviation,
        })
    }
}

/// `Move::Response`: the robot sends MotionStarted when the motion begins, then a final status.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MoveResponse {
    pub status: MoveStatus,
}

impl TcpPayload for MoveResponse {
    const COMMAND: Command = Command::Move;
    const NAME: &'static str = "Move::Response";
    const PAYLOAD_SIZE: usize = 1;

    fn encode_payload(&self, out: &mut [u8]) {
        ByteWriter::new(out).u8(self.status.to_wire());
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            status: r.enum_u8("status", MoveStatus::from_wire)?,
        })
    }
}

// ---- StopMove ----

wire_enum! {
    /// `StopMove::Status` (uint8).
    StopMoveStatus: u8 {
        Success = 0,
        CommandNotPossibleRejected = 1,
        EmergencyAborted = 2,
        ReflexAborted = 3,
        Aborted = 4,
    }
}

/// `StopMove::Request` has no fields: the message is the header alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StopMoveRequest;

impl TcpPayload for StopMoveRequest {
    const COMMAND: Command = Command::StopMove;
    const NAME: &'static str = "StopMove::Request";
    const PAYLOAD_SIZE: usize = 0;

    fn encode_payload(&self, _out: &mut [u8]) {}

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StopMoveResponse {
    pub status: StopMoveStatus,
}

impl TcpPayload for StopMoveResponse {
    const COMMAND: Command = Command::StopMove;
    const NAME: &'static str = "StopMove::Response";
    const PAYLOAD_SIZE: usize = 1;

    fn encode_payload(&self, out: &mut [u8]) {
        ByteWriter::new(out).u8(self.status.to_wire());
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            status: r.enum_u8("status", StopMoveStatus::from_wire)?,
        })
    }
}
