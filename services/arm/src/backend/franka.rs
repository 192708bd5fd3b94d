//! The arm's backends (ros2_control style: the controller never talks to a device, only to a
//! backend). The hardware paces the loop: `next_state` returns the robot's 1 kHz state as an
//! [`ArmHardwareState`], the controller answers it with seven joint torques. The simulated arm is
//! the shared [`SimArm`] of `station-service`; the real one is a Franka Panda over FCI.

use franka_fci::{ClientConfig, FciClient};
use station_msgs::{ArmHardwareState, ControlMode, monotonic_ns};
use std::net::IpAddr;
use std::time::Duration;

pub use station_service::hardware::{Backend, BackendError, SimArm};

fn fci_error(e: franka_fci::FciError) -> BackendError {
    BackendError::Device {
        backend: "franka",
        source: Box::new(e),
    }
}

/// A Franka Panda over FCI (libfranka protocol v5), in torque control.
pub struct FrankaBackend {
    client: FciClient,
}

impl FrankaBackend {
    pub fn connect(robot: IpAddr) -> Result<Self, BackendError> {
        Self::connect_with(robot, ClientConfig::default())
    }

    /// With another command port or timeouts (the fake FCI server of the tests).
    pub fn connect_with(robot: IpAddr, config: ClientConfig) -> Result<Self, BackendError> {
        let mut client = FciClient::connect(robot, config).map_err(fci_error)?;
        client.start_torque_control().map_err(fci_error)?;
        Ok(Self { client })
    }
}

impl Backend for FrankaBackend {
    type State = ArmHardwareState;
    type Command = [f64; 7];

    fn name(&self) -> &'static str {
        "franka"
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<ArmHardwareState>, BackendError> {
        match self.client.receive_state(timeout) {
            Ok(s) => Ok(Some(ArmHardwareState {
                seq: s.message_id,
                // The robot's clock is its own; the controller runs on ours.
                stamp_ns: monotonic_ns(),
                q_rad: s.q,
                dq_rad_s: s.dq,
                tau_measured_nm: s.tau_J,
                applied_command_seq: 0,
                mode: ControlMode::Tracking as u32,
                _pad: 0,
            })),
            Err(franka_fci::FciError::StateTimeout { .. }) => Ok(None),
            Err(e) => Err(fci_error(e)),
        }
    }

    fn send(&mut self, state: &ArmHardwareState, tau_nm: &[f64; 7]) -> Result<(), BackendError> {
        self.client
            .send_torques(state.seq, tau_nm)
            .map_err(fci_error)
    }
}
