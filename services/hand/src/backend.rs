//! The hand's backends: the hardware paces the loop, `next_state` returns its 1 kHz state (the
//! hardware message itself, [`HandHardwareState`]: all 20 joints, the 16 actuated ones with
//! velocities, fingertip forces, `Braked` mode), the controller answers it with 16 motor torques
//! in actuated order. The simulated hand is the shared [`SimHand`] of `station-service`.

use station_msgs::{HAND_ACTUATED, HandHardwareState};
use std::convert::Infallible;
use std::time::Duration;

pub use station_service::hardware::{Backend, BackendError, SimHand};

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
            reason: "the tendon-driven hand's driver is not part of this build",
        })
    }
}

impl Backend for TendonHandBackend {
    type State = HandHardwareState;
    type Command = [f64; HAND_ACTUATED];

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
    Sim(SimHand),
    Tendon(TendonHandBackend),
}

impl AnyHandBackend {
    pub fn open(ipc: &station_ipc::Ipc, name: &str) -> Result<Self, BackendError> {
        match name {
            "sim" => Ok(Self::Sim(SimHand::open_hand(ipc)?)),
            other => Ok(Self::Tendon(TendonHandBackend::open(other)?)),
        }
    }
}

impl Backend for AnyHandBackend {
    type State = HandHardwareState;
    type Command = [f64; HAND_ACTUATED];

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
            "backend `tendon` is not available on this machine: the tendon-driven hand's driver is not part of this build"
        );
    }
}
