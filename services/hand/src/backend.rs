//! The hand's backends: the hardware paces the loop, `next_state` returns its state (the
//! hardware message itself, [`HandHardwareState`]: all 20 joints, the 16 actuated ones with
//! velocities, fingertip forces, the mode), the controller answers it with a [`HandCommand`]:
//! the PD's 16 torques and the setpoint they track, in actuated order.
//!
//! - `sim`: the shared [`SimHand`] of `station-service`, torque-driven: the sim applies the
//!   torques, at the sim's 1 kHz.
//! - `tendon`: the real hand, [`TendonHandBackend`], on its Dynamixel bus (`tendon-hand`).
//!
//! How the law maps onto the tendon servos. The servos run in current-based position mode, as
//! the Faive hand's do: each holds a goal position with its own fast position loop, its current
//! capped by Goal Current. A torque command per tendon is not what they take, and the bus could
//! not carry one at 1 kHz anyway (a sync read and a sync write of 16 servos is about 1.5 ms at
//! 3 Mbaud). So:
//! - the backend paces the loop at the bus rate (`rate_hz` of `[service.hand]`): `next_state`
//!   waits for the next cycle, then reads every servo's position, velocity and current in one
//!   sync read and reports the joint angles and velocities they give (servo angles to tendon
//!   lengths to joints, least squares); a DIP reads as its PIP (they are coupled in the hand);
//!   there are no fingertip sensors (forces read 0);
//! - `send` takes the law's setpoint (rate-limited, clamped to the joint limits, held on a stale
//!   target: every safety of the law still applies) and writes it as goal positions in one sync
//!   write (joints to tendons to servo counts, with the slack offset); the law's torques are not
//!   sent;
//! - the law's torque limits (`HandGains::tau_max`) become each servo's Goal Current at start,
//!   mapped through the tendons so no joint can be pushed past its limit, and never above the
//!   servo's own limit from the hand file: the servo squeezes an object with at most that;
//! - the law's rate limit assumes one tick per bus cycle ([`loop_settings`] sets its tick
//!   period and the loop's period from `rate_hz`).
//!
//! A bus error (a servo that stops answering, a bad CRC, an error bit, a hardware error) is an
//! error of `next_state`/`send` that names the servo, its joints and tendons; the driver turns
//! the torque off at once, the loop stops with that error in the heartbeat (as any backend
//! error), and dropping the backend turns the torque off again.

use station_config::{HandBackendKind, HandSpec, TendonBusSpec};
use station_msgs::{
    ControlMode, HAND_ACTUATED, HAND_ACTUATED_NAMES, HAND_JOINT_NAMES, HAND_JOINTS,
    HandHardwareState, monotonic_ns,
};
use station_service::hardware::HardwareConfig;
use std::time::Duration;
use tendon_hand::{BusConfig, DriverError, HandModel, TendonHand};

pub use station_service::hardware::{Backend, BackendError, HandCommand, SimHand};

fn device_error(e: DriverError) -> BackendError {
    BackendError::Device {
        backend: "tendon",
        source: Box::new(e),
    }
}

/// For each of the 20 joints, the actuated joint it reads: itself, or for a DIP its PIP.
fn joint_sources() -> [usize; HAND_JOINTS] {
    std::array::from_fn(|j| {
        let name = HAND_JOINT_NAMES[j].replace("_dip", "_pip");
        HAND_ACTUATED_NAMES
            .iter()
            .position(|a| *a == name)
            // Every joint is actuated or a DIP of an actuated PIP (the names are constants).
            .unwrap()
    })
}

/// The real tendon-driven hand on its servo bus.
pub struct TendonHandBackend {
    hand: TendonHand,
    joint_sources: [usize; HAND_JOINTS],
    seq: u64,
}

impl TendonHandBackend {
    /// Loads the hand file of `bus`, opens the bus and takes the hand over where it stands,
    /// with each servo's goal current from `tau_max_nm`, the law's joint torque limits.
    pub fn open(
        bus: &TendonBusSpec,
        tau_max_nm: &[f64; HAND_ACTUATED],
    ) -> Result<Self, BackendError> {
        let model = HandModel::load(&bus.hand_file).map_err(|e| device_error(e.into()))?;
        let config = BusConfig {
            port: bus.port.clone(),
            baud_rate: bus.baud_rate,
            rate_hz: f64::from(bus.rate_hz),
        };
        let hand = TendonHand::open(model, &config, tau_max_nm).map_err(device_error)?;
        Ok(Self {
            hand,
            joint_sources: joint_sources(),
            seq: 0,
        })
    }

    pub fn driver(&self) -> &TendonHand {
        &self.hand
    }

    pub fn driver_mut(&mut self) -> &mut TendonHand {
        &mut self.hand
    }
}

impl Backend for TendonHandBackend {
    type State = HandHardwareState;
    type Command = HandCommand;

    fn name(&self) -> &'static str {
        "tendon"
    }

    /// Waits for the next bus cycle, then reads every servo (all replies due within `timeout`).
    fn next_state(&mut self, timeout: Duration) -> Result<Option<HandHardwareState>, BackendError> {
        self.hand.wait_for_cycle();
        let feedback = self.hand.read(timeout).map_err(device_error)?;
        self.seq += 1;
        Ok(Some(HandHardwareState {
            seq: self.seq,
            stamp_ns: monotonic_ns(),
            joints_rad: self.joint_sources.map(|k| feedback.q_rad[k]),
            actuated_rad: feedback.q_rad,
            actuated_vel_rad_s: feedback.dq_rad_s,
            fingertip_force_n: [0.0; 5],
            mode: ControlMode::Tracking as u32,
            _pad: 0,
        }))
    }

    /// Sends the law's setpoint as goal positions (the torques are the sim's).
    fn send(
        &mut self,
        _state: &HandHardwareState,
        command: &HandCommand,
    ) -> Result<(), BackendError> {
        self.hand
            .command(&command.setpoint_rad)
            .map_err(device_error)
    }
}

/// Opens the backend a station file's `[service.hand]` names.
// One hand per process: the driver's size beside the sim's ports costs nothing.
#[allow(clippy::large_enum_variant)]
pub enum AnyHandBackend {
    Sim(SimHand),
    Tendon(TendonHandBackend),
}

impl AnyHandBackend {
    pub fn open(
        ipc: &station_ipc::Ipc,
        spec: &HandSpec,
        tau_max_nm: &[f64; HAND_ACTUATED],
    ) -> Result<Self, BackendError> {
        match (spec.backend, &spec.tendon) {
            (HandBackendKind::Sim, _) => Ok(Self::Sim(SimHand::open_hand(ipc)?)),
            (HandBackendKind::Tendon, Some(bus)) => {
                Ok(Self::Tendon(TendonHandBackend::open(bus, tau_max_nm)?))
            }
            (HandBackendKind::Tendon, None) => Err(BackendError::Unavailable {
                name: "tendon".into(),
                reason: "[service.hand] names no servo bus (port, hand_file)",
            }),
        }
    }
}

impl Backend for AnyHandBackend {
    type State = HandHardwareState;
    type Command = HandCommand;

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
        command: &HandCommand,
    ) -> Result<(), BackendError> {
        match self {
            Self::Sim(b) => b.send(state, command),
            Self::Tendon(b) => b.send(state, command),
        }
    }
}

/// The hardware loop's and the law's timing for `spec`: the sim's 1 kHz, or one tick per bus
/// cycle of a tendon hand (the law's rate limit is per tick).
pub fn loop_settings(
    spec: &HandSpec,
    hardware: HardwareConfig,
    law: crate::HandLawConfig,
) -> (HardwareConfig, crate::HandLawConfig) {
    let hardware = HardwareConfig {
        state_timeout: spec.state_timeout,
        first_state_timeout: spec.first_state_timeout,
        ..hardware
    };
    match (&spec.tendon, spec.backend) {
        (Some(bus), HandBackendKind::Tendon) => {
            let period = Duration::from_secs_f64(1.0 / f64::from(bus.rate_hz));
            (
                HardwareConfig { period, ..hardware },
                crate::HandLawConfig {
                    tick_period_s: period.as_secs_f64(),
                    ..law
                },
            )
        }
        _ => (hardware, law),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dip_reads_its_pip() {
        let s = joint_sources();
        assert_eq!(s[7], 6, "index_dip reads index_pip");
        assert_eq!(s[19], 15, "little_dip reads little_pip");
        assert_eq!(s[3], 3, "thumb_ip is actuated");
    }

    #[test]
    fn a_tendon_hand_ticks_at_its_bus_rate() {
        let spec = HandSpec {
            backend: HandBackendKind::Tendon,
            tendon: Some(TendonBusSpec {
                port: "/dev/ttyUSB0".into(),
                baud_rate: 3_000_000,
                rate_hz: 400,
                hand_file: "h.toml".into(),
            }),
            ..HandSpec::default()
        };
        let (hw, law) = loop_settings(&spec, crate::HARDWARE, crate::HandLawConfig::default());
        assert_eq!(hw.period, Duration::from_micros(2500));
        assert_eq!(law.tick_period_s, 0.0025);
        let (hw, law) = loop_settings(
            &HandSpec::default(),
            crate::HARDWARE,
            crate::HandLawConfig::default(),
        );
        assert_eq!(hw.period, Duration::from_millis(1));
        assert_eq!(law, crate::HandLawConfig::default());
    }
}
