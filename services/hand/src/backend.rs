//! The hardware interface the hand controller talks to: the hardware paces the loop,
//! `next_state` returns its 1 kHz state, the controller answers it with 16 motor torques.

use station_ipc::{Ipc, IpcError, Publisher, Subscriber};
use station_msgs::{HAND_ACTUATED, HandActuatorCommand, HandHardwareState, monotonic_ns};
use std::convert::Infallible;
use std::time::Duration;

#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("sim hand backend: {0}")]
    Ipc(#[from] IpcError),
    #[error("sim hand backend: command not sent: {0}")]
    Publish(#[from] station_ipc::PublishError),
    #[error("{backend} hand backend: non-finite torque refused")]
    NonFinite { backend: &'static str },
    #[error(
        "hand backend `{name}` is not available on this machine: the tendon-driven hand's driver is not part of this build"
    )]
    Unavailable { name: String },
}

/// One hand device. The state type is the hardware message itself (`HandHardwareState`: all 20
/// joints, the 16 actuated ones with velocities, fingertip forces, `Braked` mode).
pub trait HandBackend {
    fn name(&self) -> &'static str;
    /// Waits up to `timeout` for the next state (the newest one); `None` on timeout.
    fn next_state(&mut self, timeout: Duration) -> Result<Option<HandHardwareState>, BackendError>;
    /// Answers `state` with motor torques, in actuated order.
    fn send(
        &mut self,
        state: &HandHardwareState,
        tau_nm: &[f64; HAND_ACTUATED],
    ) -> Result<(), BackendError>;
}

/// The simulated hand of `services/sim`, over `sim/hand/state/v1` and `sim/hand/command/v1`.
pub struct SimHandBackend {
    state: Subscriber<HandHardwareState>,
    command: Publisher<HandActuatorCommand>,
    command_seq: u64,
}

impl SimHandBackend {
    pub fn open(ipc: &Ipc) -> Result<Self, BackendError> {
        Ok(Self {
            state: ipc.waiting_subscriber(&station_msgs::sim_hand_state())?,
            command: ipc.publisher(&station_msgs::sim_hand_command())?,
            command_seq: 0,
        })
    }
}

impl HandBackend for SimHandBackend {
    fn name(&self) -> &'static str {
        "sim"
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<HandHardwareState>, BackendError> {
        // The newest state only: answering an old one would command from a stale pose. `None`
        // means the sim was silent for the whole timeout, never a stale wake-up.
        Ok(self.state.wait_latest(timeout)?.map(|s| *s.payload()))
    }

    fn send(
        &mut self,
        state: &HandHardwareState,
        tau_nm: &[f64; HAND_ACTUATED],
    ) -> Result<(), BackendError> {
        if tau_nm.iter().any(|t| !t.is_finite()) {
            return Err(BackendError::NonFinite { backend: "sim" });
        }
        self.command_seq += 1;
        let command = HandActuatorCommand {
            seq: self.command_seq,
            stamp_ns: monotonic_ns(),
            state_seq: state.seq,
            tau_nm: *tau_nm,
        };
        self.command.send(&command)?;
        Ok(())
    }
}

/// The real tendon-driven hand. Its driver is not part of this build: [`TendonHandBackend::open`]
/// always fails with [`BackendError::Unavailable`], so a station file that asks for it stops at
/// start with a clear error instead of running a pretend driver. The type cannot be built.
pub struct TendonHandBackend {
    never: Infallible,
}

impl TendonHandBackend {
    pub fn open(name: &str) -> Result<Self, BackendError> {
        Err(BackendError::Unavailable {
            name: name.to_string(),
        })
    }
}

impl HandBackend for TendonHandBackend {
    fn name(&self) -> &'static str {
        match self.never {}
    }

    fn next_state(
        &mut self,
        _timeout: Duration,
    ) -> Result<Option<HandHardwareState>, BackendError> {
        match self.never {}
    }

    fn send(
        &mut self,
        _state: &HandHardwareState,
        _tau_nm: &[f64; HAND_ACTUATED],
    ) -> Result<(), BackendError> {
        match self.never {}
    }
}

/// Opens the backend a station file names: `sim`, or anything else (which is unavailable).
// The `Tendon` variant is uninhabited (it never exists), so the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum AnyHandBackend {
    Sim(SimHandBackend),
    Tendon(TendonHandBackend),
}

impl AnyHandBackend {
    pub fn open(ipc: &Ipc, name: &str) -> Result<Self, BackendError> {
        match name {
            "sim" => Ok(Self::Sim(SimHandBackend::open(ipc)?)),
            other => Ok(Self::Tendon(TendonHandBackend::open(other)?)),
        }
    }
}

impl HandBackend for AnyHandBackend {
    fn name(&self) -> &'static str {
        match self {
            Self::Sim(b) => b.name(),
            Self::Tendon(b) => b.name(),
        }
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<HandHardwareState>, BackendError> {
        match self {
            Self::Sim(b) => b.next_state(timeout),
            Self::Tendon(b) => b.next_state(timeout),
        }
    }

    fn send(
        &mut self,
        state: &HandHardwareState,
        tau_nm: &[f64; HAND_ACTUATED],
    ) -> Result<(), BackendError> {
        match self {
            Self::Sim(b) => b.send(state, tau_nm),
            Self::Tendon(b) => b.send(state, tau_nm),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_real_backend_fails_at_start_with_a_clear_error() {
        // `Ok` holds an uninhabited type: the open can only fail.
        let Err(e) = TendonHandBackend::open("tendon");
        assert_eq!(
            e.to_string(),
            "hand backend `tendon` is not available on this machine: the tendon-driven hand's driver is not part of this build"
        );
    }
}
