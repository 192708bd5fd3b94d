//! The robot settings a session sends before it moves (`GetterSetterCommandBase` commands of
//! service_types.h): `SetCollisionBehavior` and `SetLoad`. Both answer one status byte.

use super::WireError;
use super::codec::{ByteReader, ByteWriter, wire_enum};
use super::tcp_messages::{Command, TcpPayload};

wire_enum! {
    /// `GetterSetterCommandBase::Status` (uint8), the answer of every setter.
    SetterStatus: u8 {
        Success = 0,
        /// Not in this robot mode (libfranka: "command not possible in the current mode").
        CommandNotPossibleRejected = 1,
        InvalidArgumentRejected = 2,
    }
}

/// `SetCollisionBehavior::Request`: when the robot reports contact (lower thresholds) and when it
/// stops with a reflex (upper thresholds), per joint (Nm) and at the end effector
/// (N, N, N, Nm, Nm, Nm); "acceleration" applies while the robot accelerates, "nominal" otherwise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetCollisionBehaviorRequest {
    pub lower_torque_thresholds_acceleration: [f64; 7],
    pub upper_torque_thresholds_acceleration: [f64; 7],
    pub lower_torque_thresholds_nominal: [f64; 7],
    pub upper_torque_thresholds_nominal: [f64; 7],
    pub lower_force_thresholds_acceleration: [f64; 6],
    pub upper_force_thresholds_acceleration: [f64; 6],
    pub lower_force_thresholds_nominal: [f64; 6],
    pub upper_force_thresholds_nominal: [f64; 6],
}

impl SetCollisionBehaviorRequest {
    /// The same thresholds while accelerating and at constant speed, as libfranka's
    /// four-argument `Robot::setCollisionBehavior` sends them.
    pub fn uniform(
        lower_torque: [f64; 7],
        upper_torque: [f64; 7],
        lower_force: [f64; 6],
        upper_force: [f64; 6],
    ) -> Self {
        Self {
            lower_torque_thresholds_acceleration: lower_torque,
            upper_torque_thresholds_acceleration: upper_torque,
            lower_torque_thresholds_nominal: lower_torque,
            upper_torque_thresholds_nominal: upper_torque,
            lower_force_thresholds_acceleration: lower_force,
            upper_force_thresholds_acceleration: upper_force,
            lower_force_thresholds_nominal: lower_force,
            upper_force_thresholds_nominal: upper_force,
        }
    }

    /// Every threshold with its field name, for checks that name what they refuse.
    pub fn fields(&self) -> [(&'static str, &[f64]); 8] {
        [
            (
                "lower_torque_thresholds_acceleration",
                &self.lower_torque_thresholds_acceleration,
            ),
            (
                "upper_torque_thresholds_acceleration",
                &self.upper_torque_thresholds_acceleration,
            ),
            (
                "lower_torque_thresholds_nominal",
                &self.lower_torque_thresholds_nominal,
            ),
            (
                "upper_torque_thresholds_nominal",
                &self.upper_torque_thresholds_nominal,
            ),
            (
                "lower_force_thresholds_acceleration",
                &self.lower_force_thresholds_acceleration,
            ),
            (
                "upper_force_thresholds_acceleration",
                &self.upper_force_thresholds_acceleration,
            ),
            (
                "lower_force_thresholds_nominal",
                &self.lower_force_thresholds_nominal,
            ),
            (
                "upper_force_thresholds_nominal",
                &self.upper_force_thresholds_nominal,
            ),
        ]
    }
}

impl TcpPayload for SetCollisionBehaviorRequest {
    const COMMAND: Command = Command::SetCollisionBehavior;
    const NAME: &'static str = "SetCollisionBehavior::Request";
    const PAYLOAD_SIZE: usize = (4 * 7 + 4 * 6) * 8;

    fn encode_payload(&self, out: &mut [u8]) {
        let mut w = ByteWriter::new(out);
        for (_, values) in self.fields() {
            w.f64_array(values);
        }
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            lower_torque_thresholds_acceleration: r
                .f64_array("lower_torque_thresholds_acceleration")?,
            upper_torque_thresholds_acceleration: r
                .f64_array("upper_torque_thresholds_acceleration")?,
            lower_torque_thresholds_nominal: r.f64_array("lower_torque_thresholds_nominal")?,
            upper_torque_thresholds_nominal: r.f64_array("upper_torque_thresholds_nominal")?,
            lower_force_thresholds_acceleration: r
                .f64_array("lower_force_thresholds_acceleration")?,
            upper_force_thresholds_acceleration: r
                .f64_array("upper_force_thresholds_acceleration")?,
            lower_force_thresholds_nominal: r.f64_array("lower_force_thresholds_nominal")?,
            upper_force_thresholds_nominal: r.f64_array("upper_force_thresholds_nominal")?,
        })
    }
}

/// `SetLoad::Request`: what hangs on the flange beyond the robot's own end effector: mass (kg),
/// centre of mass in the flange frame (m) and inertia about it (kg m^2, 3x3 column-major). The
/// robot adds it to its gravity compensation and its dynamics model.
#[allow(non_snake_case)] // libfranka's names
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetLoadRequest {
    pub m_load: f64,
    pub F_x_Cload: [f64; 3],
    pub I_load: [f64; 9],
}

impl TcpPayload for SetLoadRequest {
    const COMMAND: Command = Command::SetLoad;
    const NAME: &'static str = "SetLoad::Request";
    const PAYLOAD_SIZE: usize = (1 + 3 + 9) * 8;

    fn encode_payload(&self, out: &mut [u8]) {
        let mut w = ByteWriter::new(out);
        w.f64(self.m_load);
        w.f64_array(&self.F_x_Cload);
        w.f64_array(&self.I_load);
    }

    fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
        let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
        Ok(Self {
            m_load: r.f64("m_load")?,
            F_x_Cload: r.f64_array("F_x_Cload")?,
            I_load: r.f64_array("I_load")?,
        })
    }
}

/// Defines the one-status-byte response of a setter command.
macro_rules! setter_response {
    ($name:ident, $command:ident, $text:literal) => {
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        pub struct $name {
            pub status: SetterStatus,
        }

        impl TcpPayload for $name {
            const COMMAND: Command = Command::$command;
            const NAME: &'static str = $text;
            const PAYLOAD_SIZE: usize = 1;

            fn encode_payload(&self, out: &mut [u8]) {
                ByteWriter::new(out).u8(self.status.to_wire());
            }

            fn decode_payload(payload: &[u8]) -> Result<Self, WireError> {
                let mut r = ByteReader::exact(Self::NAME, payload, Self::PAYLOAD_SIZE)?;
                Ok(Self {
                    status: r.enum_u8("status", SetterStatus::from_wire)?,
                })
            }
        }
    };
}

setter_response!(
    SetCollisionBehaviorResponse,
    SetCollisionBehavior,
    "SetCollisionBehavior::Response"
);
setter_response!(SetLoadResponse, SetLoad, "SetLoad::Response");
