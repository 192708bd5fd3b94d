//! One loop for every controller its hardware paces (the arm, the hand; ros2_control's split):
//! the controller never talks to a device, only to a [`Backend`], and it never owns the loop.
//! [`HardwareLoop`] waits for the hardware's next state (with the state timeout), hands it to the
//! [`Controller`], refuses a non-finite answer, sends it, and keeps the books: period error and
//! deadline misses ([`Health::record_paced_iteration`]), publish failures and the heartbeat. It
//! allocates nothing per tick and waits on nothing but the hardware.
//!
//! Lifecycle ([`crate::lifecycle`]): configuring is building the loop (the backend's and the
//! controller's ports are open), activating waits for the first state and lets the controller
//! take over from the pose found there, processing is one [`HardwareLoop::step`].

use crate::Health;
use crate::lifecycle::Lifecycle;
use station_ipc::iceoryx2::prelude::ZeroCopySend;
use station_ipc::{Ipc, IpcError, PublishError, Publisher, Subscriber};
use station_msgs::{
    ARM_JOINTS, ArmHardwareState, ArmTorqueCommand, ControlMode, HAND_ACTUATED,
    HandActuatorCommand, HandHardwareState, Topic, monotonic_ns,
};
use std::time::Duration;

/// What a boxed error from a device driver or a controller's take-over is.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

/// Why a backend could not read a state or send a command.
#[derive(Debug, thiserror::Error)]
pub enum BackendError {
    #[error("{backend} backend: {source}")]
    Ipc {
        backend: &'static str,
        source: IpcError,
    },
    #[error("{backend} backend: command not sent: {source}")]
    Publish {
        backend: &'static str,
        source: PublishError,
    },
    /// A device driver's own error (the FCI connection, ...).
    #[error("{backend} backend: {source}")]
    Device {
        backend: &'static str,
        source: BoxError,
    },
    #[error("backend `{name}` is not available on this machine: {reason}")]
    Unavailable { name: String, reason: &'static str },
}

/// What a controller answers a state with; the loop sends it only if every value is finite.
pub trait ControlCommand {
    fn is_finite(&self) -> bool;
}

/// Joint torques.
impl<const N: usize> ControlCommand for [f64; N] {
    fn is_finite(&self) -> bool {
        self.iter().all(|v| v.is_finite())
    }
}

/// The hand controller's answer: the joint torques its PD computed, which a torque-driven hand
/// (the sim's) applies, and the rate-limited, clamped setpoint they track, which a
/// position-driven hand (the tendon servos in current-based position mode) takes as its goal.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct HandCommand {
    pub tau_nm: [f64; HAND_ACTUATED],
    pub setpoint_rad: [f64; HAND_ACTUATED],
}

impl ControlCommand for HandCommand {
    fn is_finite(&self) -> bool {
        self.tau_nm.is_finite() && self.setpoint_rad.is_finite()
    }
}

/// One device, as the controller sees it: the hardware sends a state each period and expects an
/// answer to it.
pub trait Backend {
    /// One state of the hardware.
    type State;
    /// What answers a state: joint torques (`[f64; N]`), or a [`HandCommand`].
    type Command: ControlCommand;
    fn name(&self) -> &'static str;
    /// Waits up to `timeout` for the next state (the newest one); `None` on timeout.
    fn next_state(&mut self, timeout: Duration) -> Result<Option<Self::State>, BackendError>;
    /// Answers `state` with `command` (finite: the loop refuses anything else before).
    fn send(&mut self, state: &Self::State, command: &Self::Command) -> Result<(), BackendError>;
    /// Tells the operator, in `health`, what the device said since the last call (a reflex and
    /// its reasons, a refused recovery); once per tick, so it must not allocate. Nothing by
    /// default: a simulated device has nothing to say beyond its states.
    fn report_events(&mut self, _health: &mut Health) {}
}

/// The control law's side of the loop: it reads its targets, computes the answer to a state and
/// says what to report. Nothing here waits; the loop publishes the report.
pub trait Controller {
    type State;
    type Command: ControlCommand;
    /// What the controller publishes after each answer (`arm/state`, `hand/state`).
    type Report: core::fmt::Debug + Copy + ZeroCopySend + 'static;
    /// Where the report goes.
    fn report_topic() -> Topic<Self::Report>;
    /// Takes over from the first state (hold the pose found there, so there is no jump).
    fn activate(&mut self, first: &Self::State) -> Result<(), BoxError>;
    /// Takes in the targets that arrived and computes the answer to `state`.
    fn control(
        &mut self,
        state: &Self::State,
        health: &mut Health,
    ) -> Result<Self::Command, IpcError>;
    /// After the answer went out: the `seq`-th report.
    fn report(&mut self, seq: u64, state: &Self::State, command: &Self::Command) -> Self::Report;
    /// The mode of the last answer (the report carries it too).
    fn mode(&self) -> ControlMode;
}

/// The device a loop drives and how its hardware paces it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HardwareConfig {
    /// Names the errors: `arm`, `hand`.
    pub device: &'static str,
    /// The hardware's period: a state every millisecond (the FCI's and the sim's 1 kHz).
    pub period: Duration,
    /// A missing state for this long is reported; the hardware's own reflex acts after 20 ms.
    pub state_timeout: Duration,
    /// How long a (re)started controller waits for the hardware's first state.
    pub first_state_timeout: Duration,
}

impl HardwareConfig {
    /// A 1 kHz device (the Panda over FCI, the hand, and both in the sim).
    pub const fn khz(device: &'static str) -> Self {
        Self {
            device,
            period: Duration::from_millis(1),
            state_timeout: Duration::from_millis(5),
            first_state_timeout: Duration::from_secs(5),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum HardwareError {
    #[error("{device}: {source}")]
    Backend {
        device: &'static str,
        source: BackendError,
    },
    #[error("{device}: {source}")]
    Ipc {
        device: &'static str,
        source: IpcError,
    },
    #[error(
        "{device}: no state from the {backend} backend within {waited_ms} ms (is the hardware or the sim running?)"
    )]
    NoHardware {
        device: &'static str,
        backend: &'static str,
        waited_ms: u128,
    },
    #[error("{device}: cannot take over from the first state: {source}")]
    TakeOver {
        device: &'static str,
        source: BoxError,
    },
    #[error("{device}: non-finite command refused (not sent to the {backend} backend)")]
    NonFinite {
        device: &'static str,
        backend: &'static str,
    },
    #[error("{device}: not activated: no state taken over yet")]
    NotActive { device: &'static str },
}

/// What one [`HardwareLoop::step`] did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum StepOutcome {
    Commanded {
        mode: ControlMode,
    },
    /// No state arrived within the state timeout; nothing was commanded.
    NoState,
}

/// A controller over a backend, paced by the backend's states.
pub struct HardwareLoop<B, C: Controller> {
    backend: B,
    controller: C,
    reports: Publisher<C::Report>,
    reports_sent: u64,
    config: HardwareConfig,
    period_ns: u64,
    active: bool,
    last_arrival_ns: Option<u64>,
}

impl<B, C> HardwareLoop<B, C>
where
    B: Backend,
    C: Controller<State = B::State, Command = B::Command>,
{
    /// Configured: the ports are open (the controller's, and its report topic), nothing is
    /// commanded until [`Self::activate`].
    pub fn configure(
        ipc: &Ipc,
        backend: B,
        controller: C,
        config: HardwareConfig,
    ) -> Result<Self, HardwareError> {
        let reports = ipc
            .publisher(&C::report_topic())
            .map_err(|source| HardwareError::Ipc {
                device: config.device,
                source,
            })?;
        Ok(Self {
            backend,
            controller,
            reports,
            reports_sent: 0,
            period_ns: config.period.as_nanos() as u64,
            config,
            active: false,
            last_arrival_ns: None,
        })
    }

    /// [`Self::activate`]d, for a caller that steps the loop itself (tests, benchmarks).
    pub fn activated(mut self) -> Result<Self, HardwareError> {
        self.activate()?;
        Ok(self)
    }

    /// Waits for the first state and lets the controller take over from it (a restarted
    /// controller takes over from the sim's braked hold). That state is not answered: the next
    /// step waits for a state again.
    pub fn activate(&mut self) -> Result<(), HardwareError> {
        let device = self.config.device;
        let timeout = self.config.first_state_timeout;
        let first = self
            .backend
            .next_state(timeout)
            .map_err(|source| HardwareError::Backend { device, source })?
            .ok_or(HardwareError::NoHardware {
                device,
                backend: self.backend.name(),
                waited_ms: timeout.as_millis(),
            })?;
        self.controller
            .activate(&first)
            .map_err(|source| HardwareError::TakeOver { device, source })?;
        self.active = true;
        self.last_arrival_ns = None;
        Ok(())
    }

    /// One tick: wait for the hardware's state, let the controller answer it, send the answer,
    /// publish the controller's report, count the tick in `health` and publish the heartbeat if due.
    pub fn step(&mut self, health: &mut Health) -> Result<StepOutcome, HardwareError> {
        let device = self.config.device;
        if !self.active {
            return Err(HardwareError::NotActive { device });
        }
        let timeout = self.config.state_timeout;
        let next = self
            .backend
            .next_state(timeout)
            .map_err(|source| HardwareError::Backend { device, source })?;
        self.backend.report_events(health);
        let Some(state) = next else {
            health.error_fmt(format_args!(
                "no state from the {} backend for {} ms",
                self.backend.name(),
                timeout.as_millis()
            ));
            health.tick(monotonic_ns());
            return Ok(StepOutcome::NoState);
        };
        let arrival_ns = monotonic_ns();
        let command = self
            .controller
            .control(&state, health)
            .map_err(|source| HardwareError::Ipc { device, source })?;
        if !command.is_finite() {
            return Err(HardwareError::NonFinite {
                device,
                backend: self.backend.name(),
            });
        }
        self.backend
            .send(&state, &command)
            .map_err(|source| HardwareError::Backend { device, source })?;
        self.reports_sent += 1;
        let report = self.controller.report(self.reports_sent, &state, &command);
        // A failed publish is counted by the publisher and reported in the heartbeat; control
        // goes on.
        let _ = self.reports.send(&report);
        health.set_publish_failures(self.reports.failures());
        let done_ns = monotonic_ns();
        // Period error and deadline misses: from the gap since the last state arrived.
        let gap_ns = self.last_arrival_ns.map(|last| arrival_ns - last);
        self.last_arrival_ns = Some(arrival_ns);
        health.record_paced_iteration(done_ns - arrival_ns, gap_ns, self.period_ns);
        health.tick(done_ns);
        Ok(StepOutcome::Commanded {
            mode: self.controller.mode(),
        })
    }

    pub fn config(&self) -> &HardwareConfig {
        &self.config
    }

    pub fn backend(&self) -> &B {
        &self.backend
    }

    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    pub fn controller(&self) -> &C {
        &self.controller
    }

    pub fn controller_mut(&mut self) -> &mut C {
        &mut self.controller
    }
}

impl<B, C> Lifecycle for HardwareLoop<B, C>
where
    B: Backend,
    C: Controller<State = B::State, Command = B::Command>,
{
    type Error = HardwareError;

    fn target_rate_hz(&self) -> f64 {
        1.0 / self.config.period.as_secs_f64()
    }

    fn activate(&mut self, _health: &mut Health) -> Result<(), HardwareError> {
        HardwareLoop::activate(self)
    }

    fn process(&mut self, health: &mut Health) -> Result<(), HardwareError> {
        self.step(health).map(drop)
    }

    fn deactivate(&mut self, _health: &mut Health) -> Result<(), HardwareError> {
        // The hardware brakes on its own once commands stop (the sim's and the FCI's reflex).
        self.active = false;
        Ok(())
    }
}

/// A hardware state message of the sim and the torque command that answers it.
pub trait SimCommand: core::fmt::Debug + Copy + ZeroCopySend + 'static {
    type State: core::fmt::Debug + Copy + ZeroCopySend + 'static;
    /// What the controller answers with (the sim applies its torques).
    type Command: ControlCommand;
    /// The `seq`-th command, answering `state`.
    fn answer(seq: u64, stamp_ns: u64, state: &Self::State, command: &Self::Command) -> Self;
}

macro_rules! sim_command {
    ($message:ty, $state:ty, $command:ty, |$c:ident| $tau_nm:expr) => {
        impl SimCommand for $message {
            type State = $state;
            type Command = $command;
            fn answer(seq: u64, stamp_ns: u64, state: &$state, $c: &$command) -> Self {
                Self {
                    seq,
                    stamp_ns,
                    state_seq: state.seq,
                    tau_nm: $tau_nm,
                }
            }
        }
    };
}

sim_command!(ArmTorqueCommand, ArmHardwareState, [f64; ARM_JOINTS], |c| {
    *c
});
// The sim's hand is torque-driven: it applies the PD's torques, not the setpoint.
sim_command!(HandActuatorCommand, HandHardwareState, HandCommand, |c| c
    .tau_nm);

/// A device of `services/sim` over its shared-memory hardware topics: a state topic it reads and
/// a command topic it answers on.
pub struct SimBackend<C: SimCommand> {
    state: Subscriber<C::State>,
    command: Publisher<C>,
    command_seq: u64,
}

/// The simulated arm (`sim/arm/state/v1`, `sim/arm/command/v1`).
pub type SimArm = SimBackend<ArmTorqueCommand>;
/// The simulated hand (`sim/hand/state/v1`, `sim/hand/command/v1`).
pub type SimHand = SimBackend<HandActuatorCommand>;

impl SimArm {
    pub fn open_arm(ipc: &Ipc) -> Result<Self, BackendError> {
        Self::open(
            ipc,
            &station_msgs::sim_arm_state(),
            &station_msgs::sim_arm_command(),
        )
    }
}

impl SimHand {
    pub fn open_hand(ipc: &Ipc) -> Result<Self, BackendError> {
        Self::open(
            ipc,
            &station_msgs::sim_hand_state(),
            &station_msgs::sim_hand_command(),
        )
    }
}

impl<C: SimCommand> SimBackend<C> {
    pub fn open(
        ipc: &Ipc,
        state: &Topic<C::State>,
        command: &Topic<C>,
    ) -> Result<Self, BackendError> {
        let err = |source| BackendError::Ipc {
            backend: "sim",
            source,
        };
        Ok(Self {
            state: ipc.waiting_subscriber(state).map_err(err)?,
            command: ipc.publisher(command).map_err(err)?,
            command_seq: 0,
        })
    }

    /// Commands that could not be sent.
    pub fn publish_failures(&self) -> u64 {
        self.command.failures()
    }
}

impl<C: SimCommand> Backend for SimBackend<C> {
    type State = C::State;
    type Command = C::Command;

    fn name(&self) -> &'static str {
        "sim"
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<C::State>, BackendError> {
        // The newest state only: answering an old one would command from a stale pose. `None`
        // means the sim was silent for the whole timeout, never a stale wake-up.
        let newest = self
            .state
            .wait_latest(timeout)
            .map_err(|source| BackendError::Ipc {
                backend: "sim",
                source,
            })?;
        Ok(newest.map(|s| *s.payload()))
    }

    fn send(&mut self, state: &C::State, command: &C::Command) -> Result<(), BackendError> {
        self.command_seq += 1;
        let command = C::answer(self.command_seq, monotonic_ns(), state, command);
        self.command
            .send(&command)
            .map_err(|source| BackendError::Publish {
                backend: "sim",
                source,
            })?;
        Ok(())
    }
}

/// The hardware's end of a [`SimBackend`], what the sim does: publish a state, read the answer.
/// For tests and benchmarks that play the device in their own thread.
pub struct SimDevice<C: SimCommand> {
    state: Publisher<C::State>,
    commands: Subscriber<C>,
}

impl<C: SimCommand> SimDevice<C> {
    pub fn open(ipc: &Ipc, state: &Topic<C::State>, command: &Topic<C>) -> Result<Self, IpcError> {
        Ok(Self {
            state: ipc.publisher(state)?,
            commands: ipc.subscriber(command)?,
        })
    }

    pub fn send_state(&self, state: &C::State) -> Result<(), PublishError> {
        self.state.send(state).map(drop)
    }

    /// How many commands arrived since the last call.
    pub fn take_commands(&self) -> Result<u64, IpcError> {
        let mut n = 0;
        while self.commands.receive()?.is_some() {
            n += 1;
        }
        Ok(n)
    }

    /// Plays the device of `hardware` for `ticks` ticks in this thread: `before(k)` (send
    /// targets, pause), the state `state(k)`, one step of the loop. Returns the commands that
    /// answered the states. Allocates nothing of its own.
    pub fn drive<B, L>(
        &self,
        hardware: &mut HardwareLoop<B, L>,
        health: &mut Health,
        ticks: u64,
        mut state: impl FnMut(u64) -> C::State,
        mut before: impl FnMut(u64),
    ) -> Result<u64, HardwareError>
    where
        B: Backend,
        L: Controller<State = B::State, Command = B::Command>,
    {
        let device = hardware.config().device;
        let mut answered = 0;
        for k in 0..ticks {
            before(k);
            self.send_state(&state(k))
                .map_err(|source| HardwareError::Backend {
                    device,
                    source: BackendError::Publish {
                        backend: "sim device",
                        source,
                    },
                })?;
            hardware.step(health)?;
            answered += self
                .take_commands()
                .map_err(|source| HardwareError::Ipc { device, source })?;
        }
        Ok(answered)
    }
}

/// The sim's end of the simulated arm.
pub type SimArmDevice = SimDevice<ArmTorqueCommand>;
/// The sim's end of the simulated hand.
pub type SimHandDevice = SimDevice<HandActuatorCommand>;

impl SimArmDevice {
    pub fn open_arm(ipc: &Ipc) -> Result<Self, IpcError> {
        Self::open(
            ipc,
            &station_msgs::sim_arm_state(),
            &station_msgs::sim_arm_command(),
        )
    }
}

impl SimHandDevice {
    pub fn open_hand(ipc: &Ipc) -> Result<Self, IpcError> {
        Self::open(
            ipc,
            &station_msgs::sim_hand_state(),
            &station_msgs::sim_hand_command(),
        )
    }
}
