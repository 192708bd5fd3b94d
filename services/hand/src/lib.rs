//! The hand controller: every hardware state (paced by the hand: 1 kHz in the sim, the bus
//! rate on the real hand) is answered with joint-space PD torques and their setpoint toward the
//! newest `hand/target` (clamped to the joint limits, rate
//! limited, held on a stale target), and published as `hand/state`. It runs as a
//! [`HardwareLoop`] of `station-service`, which paces it by the hardware's states and keeps its
//! heartbeat; the loop allocates nothing and never waits on anything but the hardware.
//!
//! - [`law`]: the pure control law ([`HandLaw`]); [`backend`]: the hardware interface (the sim
//!   over `sim/hand/*`, torque-driven; the real tendon hand on its servo bus, which takes the
//!   setpoint as goal positions).

// Joint arrays of the messages and the gains run in parallel: index loops read best.
#![allow(clippy::needless_range_loop)]

pub mod backend;
pub mod law;

pub use backend::{
    AnyHandBackend, Backend, BackendError, HandCommand, SimHand, TendonHandBackend, loop_settings,
};
pub use law::{
    COUPLING_TOLERANCE_RAD, HandGains, HandLaw, HandLawConfig, HandLawCounters, HandTick, Q_MAX,
    Q_MIN, TargetRejected, coupling_errors,
};
pub use station_service::hardware::StepOutcome;

use station_ipc::{Ipc, IpcError, Subscriber};
use station_msgs::{
    ControlMode, HAND_ACTUATED, HandHardwareState, HandState, HandTarget, monotonic_ns,
};
use station_service::Health;
use station_service::hardware::{
    BoxError, Controller, HardwareConfig, HardwareError, HardwareLoop,
};

/// The hand's 1 kHz hardware: a state every millisecond, a missing one reported after 5 ms, 5 s
/// for the first.
pub const HARDWARE: HardwareConfig = HardwareConfig::khz("hand");

/// The hand controller over backend `B`: `HandLoop::configure(ipc, backend,
/// HandController::configure(ipc, config)?, HARDWARE)` opens the ports; activating it waits for
/// the first hardware state and takes over from the pose found there (hold it until the first
/// target), so there is no jump.
pub type HandLoop<B> = HardwareLoop<B, HandController>;

/// Watches the DIP-PIP coupling of the hardware state: a finger whose DIP strays more than
/// [`COUPLING_TOLERANCE_RAD`] from its PIP is counted once per excursion.
#[derive(Debug, Clone, Copy, Default)]
pub struct CouplingMonitor {
    violating: [bool; 4],
    violations: u64,
    worst_rad: f64,
}

impl CouplingMonitor {
    /// Returns the finger (index into `law::DIP_PIP`) and error of a violation that starts now.
    pub fn observe(&mut self, state: &HandHardwareState) -> Option<(usize, f64)> {
        let errors = coupling_errors(&state.joints_rad);
        let mut started = None;
        for k in 0..4 {
            self.worst_rad = self.worst_rad.max(errors[k]);
            let now = errors[k] > COUPLING_TOLERANCE_RAD;
            if now && !self.violating[k] {
                self.violations += 1;
                started = Some((k, errors[k]));
            }
            self.violating[k] = now;
        }
        started
    }

    pub fn violations(&self) -> u64 {
        self.violations
    }

    /// The largest `|dip - pip|` seen so far.
    pub fn worst_rad(&self) -> f64 {
        self.worst_rad
    }
}

/// The hand's control law on the wire: targets in from `hand/target`, `hand/state` out.
pub struct HandController {
    config: HandLawConfig,
    law: HandLaw,
    coupling: CouplingMonitor,
    targets: Subscriber<HandTarget>,
    last_mode: ControlMode,
    rejected_seen: u64,
}

impl HandController {
    /// Opens `hand/target`; the law holds the zero pose until activation.
    pub fn configure(ipc: &Ipc, config: HandLawConfig) -> Result<Self, HardwareError> {
        let ipc_err = |source| HardwareError::Ipc {
            device: "hand",
            source,
        };
        Ok(Self {
            config,
            law: HandLaw::new(config, &[0.0; HAND_ACTUATED]),
            coupling: CouplingMonitor::default(),
            targets: ipc
                .subscriber(&station_msgs::hand_target())
                .map_err(ipc_err)?,
            last_mode: ControlMode::Hold,
            rejected_seen: 0,
        })
    }

    pub fn law(&self) -> &HandLaw {
        &self.law
    }

    pub fn coupling(&self) -> &CouplingMonitor {
        &self.coupling
    }

    /// Targets refused since start (NaN/inf, out of order, stamped too far ahead).
    pub fn rejected_targets(&self) -> u64 {
        self.rejected_seen
    }
}

impl Controller for HandController {
    type State = HandHardwareState;
    type Command = HandCommand;
    type Report = HandState;

    fn report_topic() -> station_msgs::Topic<HandState> {
        station_msgs::hand_state()
    }

    fn activate(&mut self, first: &HandHardwareState) -> Result<(), BoxError> {
        self.law = HandLaw::new(self.config, &first.actuated_rad);
        Ok(())
    }

    fn control(
        &mut self,
        state: &HandHardwareState,
        health: &mut Health,
    ) -> Result<HandCommand, IpcError> {
        // The intake's clock: the later of the state's stamp and our CLOCK_MONOTONIC (the one
        // clock publishers stamp with), so that a state which waited to be answered does not
        // make a target sent meanwhile look as if it came from the future.
        let now_ns = monotonic_ns().max(state.stamp_ns);
        while let Some(target) = self.targets.receive()? {
            if let Err(e) = self.law.push_target(target.payload(), now_ns) {
                self.rejected_seen += 1;
                health.error_fmt(format_args!("{e}"));
            }
        }
        let out = self.law.tick(state);
        self.last_mode = out.mode;
        if let Some((finger, error)) = self.coupling.observe(state) {
            health.error_fmt(format_args!(
                "{} DIP off its PIP by {:.3} rad (coupling violation {})",
                law::DIP_PIP[finger].2,
                error,
                self.coupling.violations()
            ));
        }
        Ok(HandCommand {
            tau_nm: out.tau_nm,
            setpoint_rad: out.setpoint_rad,
        })
    }

    fn report(&mut self, seq: u64, state: &HandHardwareState, _command: &HandCommand) -> HandState {
        HandState {
            seq,
            stamp_ns: state.stamp_ns,
            actuated_rad: state.actuated_rad,
            joints_rad: state.joints_rad,
            mode: self.last_mode as u32,
            _pad: 0,
        }
    }

    fn mode(&self) -> ControlMode {
        self.last_mode
    }
}
