//! A Franka Panda over FCI (libfranka protocol v5) in torque control, through its whole session:
//! the robot's settings (collision thresholds, the hand as its load) before every start of torque
//! control, a reflex reported as `Braked`, and error recovery only when the station file's
//! `error_recovery` or the operator allows it.
//!
//! The session as `next_state` keeps it:
//! - controlling: states are in torque control and answered with the controller's torques
//!   (`Tracking`);
//! - braked: the robot stopped (a reflex, the user stop) or was found stopped at start; states are
//!   reported `Braked` and not answered, and the controller follows the measured pose;
//! - recovering: AutomaticErrorRecovery sent (the operator's `station-cmd arm-recover`), its answer
//!   awaited while states keep coming;
//! - starting: the settings sent again and the Move sent, torque control not yet in effect.
//!
//! It never recovers by itself after a reflex during the run: a robot that stopped for a reason
//! stays stopped until a person says otherwise.

use franka_fci::wire::{
    RobotErrors, RobotMode, RobotState, SetCollisionBehaviorRequest, SetLoadRequest,
};
use franka_fci::{ClientConfig, FciClient, FciError};
use station_config::{ArmSpec, ErrorRecovery};
use station_ipc::{Ipc, Subscriber};
use station_msgs::{ArmHardwareState, ArmRequest, ArmRequestKind, ControlMode, monotonic_ns};
use station_service::Health;
use station_service::hardware::{Backend, BackendError};
use std::net::IpAddr;
use std::time::Duration;

use super::franka_news::{Event, News};

fn fci_error(e: FciError) -> BackendError {
    BackendError::Device {
        backend: "franka",
        source: Box::new(e),
    }
}

/// What the session tells the robot, from `[service.arm]`.
#[derive(Debug, Clone)]
pub struct FrankaSettings {
    pub client: ClientConfig,
    pub error_recovery: ErrorRecovery,
    pub collision: SetCollisionBehaviorRequest,
    pub load: SetLoadRequest,
}

impl FrankaSettings {
    pub fn from_spec(spec: &ArmSpec) -> Self {
        let franka = &spec.franka;
        let c = &franka.collision;
        Self {
            client: ClientConfig {
                tcp_port: franka.fci_port,
                ..ClientConfig::default()
            },
            error_recovery: franka.error_recovery,
            collision: SetCollisionBehaviorRequest::uniform(
                c.contact_torque_nm,
                c.collision_torque_nm,
                c.contact_force,
                c.collision_force,
            ),
            load: SetLoadRequest {
                m_load: spec.load.mass_kg,
                F_x_Cload: spec.load.com_in_flange_m,
                I_load: spec.load.inertia_column_major(),
            },
        }
    }
}

/// Where the session stands (see the module's documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrankaSession {
    Controlling,
    Braked,
    Recovering,
    Starting,
}

/// Modes in which the robot has stopped on its own and will not move until recovered.
fn is_stopped(mode: RobotMode) -> bool {
    matches!(mode, RobotMode::Reflex | RobotMode::UserStopped)
}

pub struct FrankaBackend {
    client: FciClient,
    settings: FrankaSettings,
    requests: Subscriber<ArmRequest>,
    handled_request: u64,
    session: FrankaSession,
    robot_mode: RobotMode,
    news: News,
}

impl FrankaBackend {
    /// Connects, opens `arm/request` for the operator's recovery requests and takes over: a
    /// robot found stopped (a reflex, the user stop) is recovered once if `error_recovery =
    /// "on_start"`, else left braked for the operator; then the settings go to the robot and
    /// torque control starts.
    pub fn connect(
        ipc: &Ipc,
        robot: IpAddr,
        settings: FrankaSettings,
    ) -> Result<Self, BackendError> {
        let requests = ipc
            .subscriber(&station_msgs::arm_request())
            .map_err(|source| BackendError::Ipc {
                backend: "franka",
                source,
            })?;
        let client = FciClient::connect(robot, settings.client.clone()).map_err(fci_error)?;
        let mut backend = Self {
            client,
            settings,
            requests,
            handled_request: 0,
            session: FrankaSession::Braked,
            robot_mode: RobotMode::Other,
            news: News::default(),
        };
        backend.take_over()?;
        Ok(backend)
    }

    fn take_over(&mut self) -> Result<(), BackendError> {
        let timeout = self.settings.client.response_timeout;
        let state = self.client.receive_state(timeout).map_err(fci_error)?;
        self.robot_mode = state.robot_mode;
        if is_stopped(state.robot_mode) {
            let policy = self.settings.error_recovery;
            if policy == ErrorRecovery::Manual {
                self.news.push(Event::BrakedAtStart {
                    robot_mode: state.robot_mode,
                    errors: state.errors,
                });
                return Ok(());
            }
            match self.client.automatic_error_recovery() {
                Ok(()) => self.news.push(Event::RecoveredAtStart {
                    robot_mode: state.robot_mode,
                    errors: state.errors,
                }),
                Err(FciError::ErrorRecoveryRejected { status, robot_mode }) => {
                    self.news
                        .push(Event::RecoveryRefused { status, robot_mode });
                    return Ok(());
                }
                Err(e) => return Err(fci_error(e)),
            }
        }
        // Settings the robot refuses at start are a configuration to fix, not a state to wait in.
        self.configure_robot().map_err(fci_error)?;
        self.client.start_torque_control().map_err(fci_error)?;
        self.session = FrankaSession::Controlling;
        Ok(())
    }

    /// The collision thresholds and the load, before every start of torque control (the robot
    /// refuses settings during a motion, and a recovered robot is a new start).
    fn configure_robot(&mut self) -> Result<(), FciError> {
        self.client
            .set_collision_behavior(&self.settings.collision)?;
        self.client.set_load(&self.settings.load)
    }

    pub fn session(&self) -> FrankaSession {
        self.session
    }

    /// The operator's requests: a recovery is begun only while braked, each request once.
    fn take_requests(&mut self) -> Result<(), BackendError> {
        while let Some(request) = self
            .requests
            .receive()
            .map_err(|source| BackendError::Ipc {
                backend: "franka",
                source,
            })?
        {
            if request.request_id == 0 || request.request_id == self.handled_request {
                continue;
            }
            self.handled_request = request.request_id;
            match ArmRequestKind::from_code(request.kind) {
                Some(ArmRequestKind::RecoverFromReflex)
                    if self.session == FrankaSession::Braked =>
                {
                    self.client.request_error_recovery().map_err(fci_error)?;
                    self.session = FrankaSession::Recovering;
                    self.news.push(Event::Recovering {
                        robot_mode: self.robot_mode,
                    });
                }
                Some(ArmRequestKind::RecoverFromReflex) => {
                    self.news.push(Event::NothingToRecover {
                        session: self.session,
                    })
                }
                None => self.news.push(Event::UnknownRequest { kind: request.kind }),
            }
        }
        Ok(())
    }

    /// Moves the session on from what the newest state and the robot's answers say.
    fn advance(&mut self, state: &RobotState) -> Result<(), BackendError> {
        if state.robot_mode != self.robot_mode {
            if self.session == FrankaSession::Braked {
                self.news.push(Event::RobotModeWhileBraked {
                    robot_mode: state.robot_mode,
                });
            }
            self.robot_mode = state.robot_mode;
        }
        match self.session {
            FrankaSession::Recovering => match self.client.poll_error_recovery() {
                None => {}
                Some(Ok(())) => self.resume()?,
                Some(Err(FciError::ErrorRecoveryRejected { status, robot_mode })) => {
                    self.session = FrankaSession::Braked;
                    self.news
                        .push(Event::RecoveryRefused { status, robot_mode });
                }
                Some(Err(e)) => return Err(fci_error(e)),
            },
            FrankaSession::Starting if self.client.is_controlling() => {
                self.session = FrankaSession::Controlling;
                self.news.push(Event::Resumed);
            }
            FrankaSession::Starting | FrankaSession::Braked | FrankaSession::Controlling => {}
        }
        Ok(())
    }

    /// After a recovery: the settings again, then the Move, answered over the next states. The
    /// settings wait for the robot (milliseconds); nothing is commanded meanwhile.
    fn resume(&mut self) -> Result<(), BackendError> {
        match self.configure_robot() {
            Ok(()) => {}
            Err(FciError::SettingRejected {
                command,
                status,
                robot_mode,
            }) => {
                self.session = FrankaSession::Braked;
                self.news.push(Event::SettingRefused {
                    command,
                    status,
                    robot_mode,
                });
                return Ok(());
            }
            Err(e) => return Err(fci_error(e)),
        }
        self.client.request_torque_control().map_err(fci_error)?;
        self.session = FrankaSession::Starting;
        Ok(())
    }

    /// The robot ended torque control, or refused to restart it: braked from here.
    fn stopped(&mut self, e: FciError) -> Result<(), BackendError> {
        let event = match e {
            FciError::MotionAborted {
                status,
                robot_mode,
                reflex_reasons,
            } => {
                let mut reasons = RobotErrors::default();
                for index in reflex_reasons
                    .iter()
                    .filter_map(|n| RobotErrors::index_of(n))
                {
                    reasons.0[index] = true;
                }
                Event::Stopped {
                    status,
                    robot_mode,
                    reasons,
                }
            }
            FciError::MoveRejected { status } => Event::RestartRefused {
                status: Some(status),
                robot_mode: self.robot_mode,
            },
            FciError::StartTimeout { robot_mode, .. } => Event::RestartRefused {
                status: None,
                robot_mode,
            },
            other => return Err(fci_error(other)),
        };
        self.session = FrankaSession::Braked;
        self.news.push(event);
        Ok(())
    }

    fn hardware_state(&self, s: &RobotState) -> ArmHardwareState {
        let mode = if self.client.is_controlling() {
            ControlMode::Tracking
        } else {
            ControlMode::Braked
        };
        ArmHardwareState {
            seq: s.message_id,
            // The robot's clock is its own; the controller runs on ours.
            stamp_ns: monotonic_ns(),
            q_rad: s.q,
            dq_rad_s: s.dq,
            tau_measured_nm: s.tau_J,
            applied_command_seq: 0,
            mode: mode as u32,
            _pad: 0,
        }
    }
}

impl Backend for FrankaBackend {
    type State = ArmHardwareState;
    type Command = [f64; 7];

    fn name(&self) -> &'static str {
        "franka"
    }

    fn next_state(&mut self, timeout: Duration) -> Result<Option<ArmHardwareState>, BackendError> {
        self.take_requests()?;
        // A stop arrives as an error in place of a state; the next state follows within 1 ms.
        let mut stops = 0;
        let state = loop {
            match self.client.receive_state(timeout) {
                Ok(state) => break state,
                Err(FciError::StateTimeout { .. }) => return Ok(None),
                Err(e) if stops == 0 => {
                    stops += 1;
                    self.stopped(e)?;
                }
                Err(e) => return Err(fci_error(e)),
            }
        };
        self.advance(&state)?;
        Ok(Some(self.hardware_state(&state)))
    }

    fn send(&mut self, state: &ArmHardwareState, tau_nm: &[f64; 7]) -> Result<(), BackendError> {
        // Braked, recovering, starting: the robot takes no torques from us.
        if !self.client.is_controlling() {
            return Ok(());
        }
        self.client
            .send_torques(state.seq, tau_nm)
            .map_err(fci_error)
    }

    fn report_events(&mut self, health: &mut Health) {
        self.news
            .report(health, self.settings.error_recovery, monotonic_ns());
    }
}
