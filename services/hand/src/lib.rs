//! The hand controller: every hardware state (1 kHz, paced by the hand) is answered with
//! joint-space PD torques toward the newest `hand/target` (clamped to the joint limits, rate
//! limited, held on a stale target), and published as `hand/state`. The loop allocates nothing
//! and never waits on anything but the hardware.
//!
//! - [`law`]: the pure control law ([`HandLaw`]); [`backend`]: the hardware interface
//!   ([`HandBackend`], the sim over `sim/hand/*`, the unavailable real driver).

// Joint arrays of the messages and the gains run in parallel: index loops read best.
#![allow(clippy::needless_range_loop)]

pub mod backend;
pub mod law;

pub use backend::{AnyHandBackend, BackendError, HandBackend, SimHandBackend, TendonHandBackend};
pub use law::{
    COUPLING_TOLERANCE_RAD, HandGains, HandLaw, HandLawConfig, HandLawCounters, HandTick, Q_MAX,
    Q_MIN, TargetRejected, coupling_errors,
};

use station_ipc::{Ipc, IpcError, Publisher, Subscriber};
use station_msgs::{ControlMode, HandHardwareState, HandState, HandTarget, monotonic_ns};
use station_service::Health;
use std::time::Duration;

/// The hand sends a state every millisecond (1 kHz).
const PERIOD_NS: u64 = 1_000_000;

#[derive(Debug, thiserror::Error)]
pub enum ControllerError {
    #[error(transparent)]
    Backend(#[from] BackendError),
    #[error("hand: {0}")]
    Ipc(#[from] IpcError),
    #[error(
        "hand: no state from the {backend} backend within {waited_ms} ms (is the hand or the sim running?)"
    )]
    NoHardware {
        backend: &'static str,
        waited_ms: u128,
    },
}

/// What one call of [`HandController::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepOutcome {
    Commanded {
        mode: ControlMode,
    },
    /// No state arrived in time; nothing was commanded.
    NoState,
}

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

/// The hand controller over a backend: targets in from `hand/target`, `hand/state` out.
pub struct HandController<B: HandBackend> {
    backend: B,
    law: HandLaw,
    coupling: CouplingMonitor,
    targets: Subscriber<HandTarget>,
    state_pub: Publisher<HandState>,
    published: u64,
    last_arrival_ns: u64,
    last_tau: [f64; 16],
    rejected_seen: u64,
}

impl<B: HandBackend> HandController<B> {
    /// Waits for the first hardware state and takes over from the pose found there (hold it
    /// until the first target), so there is no jump.
    pub fn start(
        ipc: &Ipc,
        mut backend: B,
        config: HandLawConfig,
        first_state: Duration,
    ) -> Result<Self, ControllerError> {
        let targets = ipc.subscriber(&station_msgs::hand_target())?;
        let state_pub = ipc.publisher(&station_msgs::hand_state())?;
        let state = backend
            .next_state(first_state)?
            .ok_or(ControllerError::NoHardware {
                backend: backend.name(),
                waited_ms: first_state.as_millis(),
            })?;
        Ok(Self {
            backend,
            law: HandLaw::new(config, &state.actuated_rad),
            coupling: CouplingMonitor::default(),
            targets,
            state_pub,
            published: 0,
            last_arrival_ns: 0,
            last_tau: [0.0; 16],
            rejected_seen: 0,
        })
    }

    /// One tick: wait for the hardware's state, take in new targets, command torques, publish
    /// the hand state. `timeout` bounds the wait (a few periods).
    pub fn step(
        &mut self,
        health: &mut Health,
        timeout: Duration,
    ) -> Result<StepOutcome, ControllerError> {
        let Some(state) = self.backend.next_state(timeout)? else {
            health.error_fmt(format_args!(
                "no state from the {} hand backend for {} ms",
                self.backend.name(),
                timeout.as_millis()
            ));
            return Ok(StepOutcome::NoState);
        };
        let arrival_ns = monotonic_ns();
        while let Some(target) = self.targets.receive()? {
            if let Err(e) = self.law.push_target(target.payload()) {
                self.rejected_seen += 1;
                health.error_fmt(format_args!("{e}"));
            }
        }
        let out = self.law.tick(&state);
        self.backend.send(&state, &out.tau_nm)?;
        self.last_tau = out.tau_nm;
        if let Some((finger, error)) = self.coupling.observe(&state) {
            health.error_fmt(format_args!(
                "{} DIP off its PIP by {:.3} rad (coupling violation {})",
                law::DIP_PIP[finger].2,
                error,
                self.coupling.violations()
            ));
        }
        self.published += 1;
        let msg = HandState {
            seq: self.published,
            stamp_ns: state.stamp_ns,
            actuated_rad: state.actuated_rad,
            joints_rad: state.joints_rad,
            mode: out.mode as u32,
            _pad: 0,
        };
        // A failed publish is counted by the publisher; control goes on.
        let _ = self.state_pub.send(&msg);
        health.set_publish_failures(self.state_pub.failures());
        let done_ns = monotonic_ns();
        let gap_ns = (self.last_arrival_ns > 0).then(|| arrival_ns - self.last_arrival_ns);
        self.last_arrival_ns = arrival_ns;
        health.record_paced_iteration(done_ns - arrival_ns, gap_ns, PERIOD_NS);
        health.tick(done_ns);
        Ok(StepOutcome::Commanded { mode: out.mode })
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    pub fn law(&self) -> &HandLaw {
        &self.law
    }

    pub fn coupling(&self) -> &CouplingMonitor {
        &self.coupling
    }

    pub fn last_torque(&self) -> [f64; 16] {
        self.last_tau
    }

    /// Targets refused since start (NaN/inf, out of order).
    pub fn rejected_targets(&self) -> u64 {
        self.rejected_seen
    }
}
