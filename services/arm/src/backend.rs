//! The hardware interface the controller talks to (ros2_control style: the controller never
//! talks to a device, only to a backend). The hardware paces the loop: `next_state` returns the
//! robot's 1 kHz state, the controller answers it with torques.

use arm_control::Vector7;
use franka_fci::{ClientConfig, FciClient};
use station_ipc::{Ipc, IpcError, Publisher, Subscriber};
use station_msgs::{ArmHardwareState, ArmTorqueCommand, ControlMode, monotonic_ns};
use std::net::IpAddr;
use std::time::Duration;

/// One state of the arm hardware.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardwareState {
    pub seq: u64,
    /// When the state was true, in the hardware's clock (CLOCK_MONOTONIC, or sim time in lock-step).
    pub stamp_ns: u64,
    pub q: Vector7,
    pub dq: Vector7,
    pub tau_measured: Vector7,
    /// The hardware braked on its own (lost commands, a reflex).
    pub braked: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("sim backend: {0}")]
    Ipc(#[from] IpcError),
    #[error("sim backend: command not sent: {0}")]
    Publish(#[from] station_ipc::PublishError),
    #[error("franka backend: {0}")]
    Franka(#[from] franka_fci::FciError),
    #[error("{backend} backend: non-finite torque refused")]
    NonFinite { backend: &'static str },
}

pub trait ArmBackend {
    fn name(&self) -> &'static str;
    /// Waits up to `timeout` for the next state; `None` on timeout.
    fn next_state(&mut self, timeout: Duration) -> Result<Option<HardwareState>, BackendError>;
    /// Answers `state` with joint torques (gravity excluded: the robot compensates it).
    fn send_torque(&mut self, state: &HardwareState, tau_nm: &[f64; 7])
    -> Result<(), BackendError>;
}

/// The simulated robot of `services/sim`, over its shared-memory hardware topics.
pub struct SimBackend {
    state: Subscriber<ArmHardwareState>,
    command: Publisher<ArmTorqueCommand>,
    command_seq: u64,
}

impl SimBackend {
    pub fn open(ipc: &Ipc) -> Result<Self, BackendError> {
        Ok(Self {
            state: ipc.waiting_subscriber(&station_msgs::sim_arm_state())?,
            command: ipc.publisher(&station_msgs::sim_arm_command())?,
            command_seq: 0,
        })
    }
}

fn from_sim(s: &ArmHardwareState) -> HardwareState {
    HardwareState {
        seq: s.seq,
        stamp_ns: s.stamp_ns,
        q: Vector7::from_column_slice(&s.q_rad),
        dq: Vector7::from_column_slice(&s.dq_rad_s),
        tau_measured: Vector7::from_column_slice(&s.tau_measured_nm),
        braked: s.mode == ControlMode::Braked as u32,
    }
}

impl ArmBackend for SimBackend {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<HardwareState>, BackendError> {
        // The newest state only: answering an old one would command from a stale pose. `None`
        // means the sim was silent for the whole timeout, never a stale wake-up.
        Ok(self.state.wait_latest(timeout)?.map(|s| from_sim(&s)))
    }

    fn send_torque(
        &mut self,
        state: &HardwareState,
        tau_nm: &[f64; 7],
    ) -> Result<(), BackendError> {
        if tau_nm.iter().any(|t| !t.is_finite()) {
            return Err(BackendError::NonFinite { backend: "sim" });
        }
        self.command_seq += 1;
        let command = ArmTorqueCommand {
            seq: self.command_seq,
            stamp_ns: monotonic_ns(),
            state_seq: state.seq,
            tau_nm: *tau_nm,
        };
        self.command.send(&command)?;
        Ok(())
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
        let mut client = FciClient::connect(robot, config)?;
        client.start_torque_control()?;
        Ok(Self { client })
    }
}

impl ArmBackend for FrankaBackend {
    fn name(&self) -> &'static str {
        "franka"
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<HardwareState>, BackendError> {
        match self.client.receive_state(timeout) {
            Ok(s) => {
                Ok(Some(HardwareState {
                    seq: s.message_id,
                    // The robot's clock is its own; the controller runs on ours.
                    stamp_ns: monotonic_ns(),
                    q: Vector7::from_column_slice(&s.q),
                    dq: Vector7::from_column_slice(&s.dq),
                    tau_measured: Vector7::from_column_slice(&s.tau_J),
                    braked: false,
                }))
            }
            Err(franka_fci::FciError::StateTimeout { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }

    fn send_torque(
        &mut self,
        state: &HardwareState,
        tau_nm: &[f64; 7],
    ) -> Result<(), BackendError> {
        if tau_nm.iter().any(|t| !t.is_finite()) {
            return Err(BackendError::NonFinite { backend: "franka" });
        }
        self.client.send_torques(state.seq, tau_nm)?;
        Ok(())
    }
}
