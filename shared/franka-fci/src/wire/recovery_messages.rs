//! `AutomaticErrorRecovery`: clears the errors of a reflex so the robot can move again (what the
//! Desk's "recover" does). The request is the header alone.

use super::WireError;
use super::codec::{ByteReader, ByteWriter, wire_enum};
use super::tcp_messages::{Command, TcpPayload};

wire_enum! {
    /// `AutomaticErrorRecovery::Status` (uint8).
    ErrorRecoveryStatus: u8 {
        Success = 0,
        CommandNotPossibleRejected = 1,
        /// An error the robot will not clear by itself (e.g. a joint beyond its limit): guide the
        /// arm back by hand first.
        ManualErrorRecoveryRequiredRejected = 2,
        ReflexAborted = 3,
        /// The user stop is pressed.
        EmergencyAborted = 4,
        Aborted = 5,
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AutomaticErrorRecoveryRequest;

impl TcpPayload for AutomaticErrorRecoveryRequest {
    const COMMAND: Command = Command::AutomaticErrorRecovery;
    const NAME: &'static str = "AutomaticErrorRecovery::Request";
    const PAYLOAD_SIZE: usize = 0;

    fn encode_payload(&self, _out: &mut [u8]) {}

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self)
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct AutomaticErrorRecoveryResponse {
    pub status: ErrorRecoveryStatus,
}

impl TcpPayload for AutomaticErrorRecoveryResponse {
    const COMMAND: Command = Command::AutomaticErrorRecovery;
    const NAME: &'static str = "AutomaticErrorRecovery::Response";
    const PAYLOAD_SIZE: usize = 1;

    fn encode_payload(&self, out: &mut [u8]) {
        ByteWriter::new(out).u8(self.status.to_wire());
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            status: r.enum_u8("status", ErrorRecoveryStatus::from_wire)?,
        })
    }
}
