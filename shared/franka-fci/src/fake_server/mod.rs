//! A fake Panda on loopback that speaks FCI v5 like the robot: answers Connect, Move,
//! StopMove, SetCollisionBehavior, SetLoad and AutomaticErrorRecovery over TCP, streams
//! RobotState over UDP at 1 kHz from a simulated arm, applies the torques it receives, and
//! records (and validates) everything, for tests in any crate.
//!
//! It behaves as the robot does where a client can tell: a reflex (a test asks for one, or a
//! motion's commands stop, or its client vanishes mid-motion) leaves it in Reflex mode, where a
//! Move is refused until AutomaticErrorRecovery passes through the recovery mode back to Idle;
//! settings are refused during a motion; the user stop aborts a motion and refuses recovery.
//!
//! ```no_run
//! use franka_fci::fake_server::{FakeFciServer, FakeRobotConfig};
//! let server = FakeFciServer::start(FakeRobotConfig::default()).unwrap();
//! // FciClient::connect(server.address().ip(), ClientConfig { tcp_port: server.tcp_port(), .. })
//! let log = server.shutdown();
//! assert!(log.violations.is_empty());
//! ```

mod commands;
mod events;
mod log;
mod robot;
mod sim_arm;

pub use commands::{MAX_LOAD_KG, collision_behavior_problem, load_problem};

pub use log::{
    FakeServerLog, MAX_STORED_TORQUE_COMMANDS, ReceivedTorqueCommand, RecordedTcpCommand,
};
pub use sim_arm::{PANDA_Q_MAX, PANDA_Q_MIN, SimulatedArm, SimulatedArmParams};

use std::io;
use std::net::{Ipv4Addr, SocketAddr, TcpListener, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::wire::{PROTOCOL_VERSION, RobotErrors};

/// `communication_constraints_violation`: the reflex of a motion whose commands stopped.
pub(crate) const COMMUNICATION_REFLEX: usize = 25;

#[derive(Debug, Clone)]
pub struct FakeRobotConfig {
    /// The version the fake robot speaks; set it to another value to test a mismatch.
    pub protocol_version: u16,
    pub initial_q: [f64; 7],
    pub arm: SimulatedArmParams,
    /// Time between states (1 ms on a robot); also the simulation step.
    pub state_period: Duration,
    /// States the robot spends in AutomaticErrorRecovery mode before it answers a recovery.
    pub recovery_states: u32,
    /// A running motion with no new command for this long ends in the communication reflex.
    /// `None` (the default): only a vanished client does; the robot itself is stricter (tens of
    /// ms), which a debug build on a loaded test machine cannot promise.
    pub command_loss_reflex: Option<Duration>,
}

impl Default for FakeRobotConfig {
    fn default() -> Self {
        Self {
            protocol_version: PROTOCOL_VERSION,
            // The Panda's usual ready pose.
            initial_q: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785],
            arm: SimulatedArmParams::default(),
            state_period: Duration::from_millis(1),
            recovery_states: 20,
            command_loss_reflex: None,
        }
    }
}

/// State shared between the server thread and the test.
pub(crate) struct Shared {
    pub(crate) stop: AtomicBool,
    pub(crate) log: Mutex<FakeServerLog>,
    /// What the test asked for, applied on the next tick.
    pub(crate) events: Mutex<Vec<TestEvent>>,
}

/// Something a test does to the robot from outside the session.
#[derive(Debug, Clone, Copy)]
pub(crate) enum TestEvent {
    Reflex {
        flag: usize,
        manual_recovery: bool,
    },
    UserStop {
        pressed: bool,
    },
    /// A person guided the arm out of an error only they could clear.
    GuidedOutOfError,
}

impl Shared {
    pub(crate) fn log(&self) -> MutexGuard<'_, FakeServerLog> {
        // A poisoned lock means the server thread panicked; the log is still worth reading.
        self.log
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }
}

/// The running fake robot; stops its thread on `shutdown` or drop.
pub struct FakeFciServer {
    address: SocketAddr,
    shared: Arc<Shared>,
    thread: Option<JoinHandle<()>>,
}

impl FakeFciServer {
    /// Binds TCP and UDP on 127.0.0.1 with free ports, so tests can run in parallel.
    pub fn start(config: FakeRobotConfig) -> io::Result<Self> {
        let listener = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?;
        listener.set_nonblocking(true)?;
        let udp = UdpSocket::bind((Ipv4Addr::LOCALHOST, 0))?;
        udp.set_nonblocking(true)?;
        let address = listener.local_addr()?;
        let shared = Arc::new(Shared {
            stop: AtomicBool::new(false),
            log: Mutex::new(FakeServerLog {
                q: config.initial_q,
                ..FakeServerLog::default()
            }),
            events: Mutex::new(Vec::new()),
        });
        let thread_shared = Arc::clone(&shared);
        let thread = std::thread::Builder::new()
            .name("fake-fci".into())
            .spawn(move || robot::run(config, listener, udp, thread_shared))?;
        Ok(Self {
            address,
            shared,
            thread: Some(thread),
        })
    }

    /// The TCP command address (127.0.0.1 and the port to give the client).
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    pub fn tcp_port(&self) -> u16 {
        self.address.port()
    }

    /// A snapshot of what the fake has seen so far.
    pub fn log(&self) -> FakeServerLog {
        self.shared.log().clone()
    }

    /// Makes the robot stop as a reflex with the named libfranka error flag (e.g.
    /// "joint_reflex"): the state turns to Reflex mode with the flag in `errors` and
    /// `reflex_reason`, a running Move is answered ReflexAborted, and the robot moves again only
    /// after AutomaticErrorRecovery. Returns false for an unknown flag name.
    pub fn trigger_reflex(&self, error_name: &str) -> bool {
        self.reflex(error_name, false)
    }

    /// A reflex that AutomaticErrorRecovery refuses (ManualErrorRecoveryRequiredRejected) until
    /// [`Self::guide_out_of_error`], as after a joint limit violation.
    pub fn trigger_reflex_needing_manual_recovery(&self, error_name: &str) -> bool {
        self.reflex(error_name, true)
    }

    /// The person at the robot cleared what only a person can (guiding mode in Desk).
    pub fn guide_out_of_error(&self) {
        self.push(TestEvent::GuidedOutOfError);
    }

    /// The user stop: a running Move is answered EmergencyAborted, the mode is UserStopped and
    /// recovery is refused until it is released.
    pub fn press_user_stop(&self) {
        self.push(TestEvent::UserStop { pressed: true });
    }

    pub fn release_user_stop(&self) {
        self.push(TestEvent::UserStop { pressed: false });
    }

    fn reflex(&self, error_name: &str, manual_recovery: bool) -> bool {
        let Some(flag) = RobotErrors::index_of(error_name) else {
            return false;
        };
        self.push(TestEvent::Reflex {
            flag,
            manual_recovery,
        });
        true
    }

    fn push(&self, event: TestEvent) {
        self.shared
            .events
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .push(event);
    }

    /// Stops the server thread and returns the final log.
    pub fn shutdown(mut self) -> FakeServerLog {
        self.stop_thread();
        self.shared.log().clone()
    }

    fn stop_thread(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(thread) = self.thread.take()
            && thread.join().is_err()
        {
            self.shared
                .log()
                .violation("fake server thread panicked".to_string());
        }
    }
}

impl Drop for FakeFciServer {
    fn drop(&mut self) {
        self.stop_thread();
    }
}
