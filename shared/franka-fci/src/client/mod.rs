//! `FciClient`: connect, start torque control, then a 1 kHz state/torque exchange.

mod error;
mod robot_commands;

pub use error::FciError;

use std::io;
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpStream, UdpSocket};
use std::time::{Duration, Instant};

use crate::net::{CommandChannelError, MessageStream, RawMessage, remaining, wait_readable};
use crate::wire::{
    COMMAND_PORT, ConnectRequest, ConnectResponse, ConnectStatus, ControllerMode,
    MotionGeneratorMode, MoveRequest, MoveResponse, MoveStatus, PROTOCOL_VERSION,
    ROBOT_COMMAND_SIZE, ROBOT_STATE_SIZE, RobotCommand, RobotMode, RobotState, StopMoveRequest,
    StopMoveResponse, StopMoveStatus, TcpPayload, decode_message, encode_message,
};

/// Connection settings. `Default` is the real robot's port with libfranka-like timeouts.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// 1337 on a robot; the fake server's port in tests.
    pub tcp_port: u16,
    pub connect_timeout: Duration,
    /// How long to wait for a command's TCP response and for the first RobotState.
    pub response_timeout: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            tcp_port: COMMAND_PORT,
            connect_timeout: Duration::from_secs(5),
            response_timeout: Duration::from_secs(5),
        }
    }
}

/// The two buffers a datagram can land in, so picking the newest of several is an index swap.
struct StateBuffers {
    // One byte more than a RobotState so an oversized datagram shows up as oversized.
    slots: [[u8; ROBOT_STATE_SIZE + 1]; 2],
    newest: usize,
}

/// A Move on its way: started once a state shows torque control, refused or late otherwise.
#[derive(Debug, Clone, Copy)]
struct PendingMove {
    command_id: u32,
    deadline: Instant,
}

/// A connected FCI session (protocol v5). Not thread-safe by design: one control thread owns it.
pub struct FciClient {
    tcp: MessageStream,
    /// Complete TCP messages read while waiting for something else.
    responses: Vec<RawMessage>,
    udp: UdpSocket,
    udp_port: u16,
    /// Where commands go: the source of the robot's state datagrams, as libfranka does.
    robot_udp: Option<SocketAddr>,
    next_command_id: u32,
    robot_version: u16,
    config: ClientConfig,
    /// Command id of the running Move (torque control), if any.
    motion_id: Option<u32>,
    /// A Move sent but not yet in effect (see `request_torque_control`).
    pending_move: Option<PendingMove>,
    /// Command id of an AutomaticErrorRecovery not yet answered.
    pending_recovery: Option<u32>,
    /// The robot's mode in the newest state, for errors that say what the robot was doing.
    robot_mode: RobotMode,
    last_message_id: u64,
    last_tau: [f64; 7],
    state_buffers: Box<StateBuffers>,
    command_buffer: [u8; ROBOT_COMMAND_SIZE],
}

impl FciClient {
    /// Connects over TCP, exchanges Connect (version check, our UDP port), then waits for the
    /// first RobotState so a blocked UDP path fails here rather than in the control loop.
    pub fn connect(host: IpAddr, config: ClientConfig) -> Result<Self, FciError> {
        let addr = SocketAddr::new(host, config.tcp_port);
        let stream =
            TcpStream::connect_timeout(&addr, config.connect_timeout).map_err(|e| {
                match e.kind() {
                    io::ErrorKind::ConnectionRefused => FciError::ConnectRefused { addr },
                    io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock => {
                        FciError::ConnectTimeout {
                            addr,
                            timeout: config.connect_timeout,
                        }
                    }
                    _ => FciError::Io {
                        what: "connecting TCP to FCI",
                        source: e,
                    },
                }
            })?;
        let tcp = MessageStream::new(stream).map_err(|source| FciError::Io {
            what: "configuring the FCI TCP socket",
            source,
        })?;
        let udp = UdpSocket::bind((Ipv4Addr::UNSPECIFIED, 0)).map_err(|source| FciError::Io {
            what: "binding the UDP state socket",
            source,
        })?;
        udp.set_nonblocking(true).map_err(|source| FciError::Io {
            what: "configuring the UDP state socket",
            source,
        })?;
        let udp_port = udp
            .local_addr()
            .map_err(|source| FciError::Io {
                what: "reading the UDP state socket's port",
                source,
            })?
            .port();

        let mut client = Self {
            tcp,
            responses: Vec::with_capacity(8),
            udp,
            udp_port,
            robot_udp: None,
            next_command_id: 0,
            robot_version: 0,
            config,
            motion_id: None,
            pending_move: None,
            pending_recovery: None,
            robot_mode: RobotMode::Other,
            last_message_id: 0,
            last_tau: [0.0; 7],
            state_buffers: Box::new(StateBuffers {
                slots: [[0; ROBOT_STATE_SIZE + 1]; 2],
                newest: 0,
            }),
            command_buffer: [0; ROBOT_COMMAND_SIZE],
        };

        let connect_id = client.send_request(&ConnectRequest {
            version: PROTOCOL_VERSION,
            udp_port,
        })?;
        let response: ConnectResponse =
            client.wait_response(connect_id, client.config.response_timeout)?;
        match response.status {
            ConnectStatus::IncompatibleLibraryVersion => {
                return Err(FciError::VersionMismatch {
                    library: PROTOCOL_VERSION,
                    robot: response.version,
                });
            }
            // A robot that says Success but another version would still lay out the state
            // differently; refuse it the same way.
            ConnectStatus::Success if response.version != PROTOCOL_VERSION => {
                return Err(FciError::VersionMismatch {
                    library: PROTOCOL_VERSION,
                    robot: response.version,
                });
            }
            ConnectStatus::Success => client.robot_version = response.version,
        }

        let first_state_timeout = client.config.response_timeout;
        client.receive_newest(first_state_timeout)?;
        Ok(client)
    }

    /// The robot's protocol version from the Connect response (always 5 once connected).
    pub fn robot_version(&self) -> u16 {
        self.robot_version
    }

    /// The local UDP port the robot streams RobotState to.
    pub fn udp_port(&self) -> u16 {
        self.udp_port
    }

    pub fn is_controlling(&self) -> bool {
        self.motion_id.is_some()
    }

    /// Starts torque control as libfranka's `Robot::control(torque callback)` does: Move with
    /// an external controller over a zero joint-velocity generator. Returns the first state in
    /// that mode; answer it (and every later one) with `send_torques`.
    pub fn start_torque_control(&mut self) -> Result<RobotState, FciError> {
        self.request_torque_control()?;
        let timeout = self.config.response_timeout;
        loop {
            // check_motion ends the wait: in torque control, refused, or past the deadline.
            let state = match self.receive_state(timeout) {
                Ok(state) => state,
                Err(FciError::StateTimeout { .. }) => {
                    self.pending_move = None;
                    return Err(FciError::StartTimeout {
                        timeout,
                        robot_mode: self.robot_mode,
                    });
                }
                Err(e) => return Err(e),
            };
            if self.is_controlling() {
                return Ok(state);
            }
        }
    }

    /// Sends the Move of [`Self::start_torque_control`] without waiting for it: the states that
    /// `receive_state` returns meanwhile are not yet under torque control; once one is,
    /// `is_controlling` turns true (a refusal or no start within the response timeout comes
    /// back from `receive_state` as an error). For a loop that must keep reading states.
    pub fn request_torque_control(&mut self) -> Result<(), FciError> {
        if self.motion_id.is_some() {
            return Err(FciError::AlreadyControlling);
        }
        if self.pending_move.is_some() {
            return Err(FciError::AlreadyPending { command: "Move" });
        }
        let command_id = self.send_request(&MoveRequest::TORQUE_CONTROL)?;
        self.pending_move = Some(PendingMove {
            command_id,
            deadline: Instant::now() + self.config.response_timeout,
        });
        Ok(())
    }

    /// A Move is sent and torque control not yet in effect.
    pub fn is_starting(&self) -> bool {
        self.pending_move.is_some()
    }

    /// The robot's mode in the newest state received.
    pub fn robot_mode(&self) -> RobotMode {
        self.robot_mode
    }

    /// Waits up to `timeout` for a state newer than the last one and returns the newest
    /// available (older queued ones are skipped, as libfranka does). While controlling, a state
    /// that shows the motion has ended turns into `MotionAborted` with the robot's reasons.
    pub fn receive_state(&mut self, timeout: Duration) -> Result<RobotState, FciError> {
        self.check_command_channel()?;
        match self.receive_newest(timeout)? {
            Some(state) => self.check_motion(state),
            None => Err(FciError::StateTimeout {
                udp_port: self.udp_port,
                timeout,
            }),
        }
    }

    /// Non-blocking `receive_state`: `Ok(None)` when no new state has arrived yet.
    pub fn try_receive_state(&mut self) -> Result<Option<RobotState>, FciError> {
        self.check_command_channel()?;
        match self.receive_newest(Duration::ZERO)? {
            Some(state) => self.check_motion(state).map(Some),
            None => Ok(None),
        }
    }

    /// Sends desired joint torques (without gravity) answering the state `message_id`; echo the
    /// id of the state the torques were computed from. No allocation.
    pub fn send_torques(&mut self, message_id: u64, tau_j_d: &[f64; 7]) -> Result<(), FciError> {
        if self.motion_id.is_none() {
            return Err(FciError::NotControlling);
        }
        if let Some((joint, &value)) = tau_j_d.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(FciError::NonFiniteTorque { joint, value });
        }
        self.send_command(message_id, tau_j_d, false)?;
        self.last_tau = *tau_j_d;
        Ok(())
    }

    /// Ends torque control cleanly (libfranka's `finishMotion`): answers each state with the
    /// last torques and `motion_generation_finished` until the robot leaves the mode, then
    /// expects the Move command's final Success.
    pub fn stop(&mut self) -> Result<(), FciError> {
        let Some(move_id) = self.motion_id else {
            return Ok(());
        };
        let timeout = self.config.response_timeout;
        let deadline = Instant::now() + timeout;
        let last_tau = self.last_tau;
        loop {
            let Some(state) = self.receive_newest(remaining(deadline))? else {
                return Err(FciError::ResponseTimeout {
                    command: "Move (finish)",
                    timeout,
                });
            };
            if !is_motion_running(&state) {
                break;
            }
            self.send_command(state.message_id, &last_tau, true)?;
        }
        self.motion_id = None;
        match self.wait_move_result(move_id, remaining(deadline))? {
            MoveStatus::Success => Ok(()),
            status => Err(FciError::MotionAborted {
                status: Some(status),
                robot_mode: self.robot_mode,
                reflex_reasons: Vec::new(),
            }),
        }
    }

    /// Aborts torque control with StopMove (libfranka's `cancelMotion`), for error paths.
    pub fn cancel(&mut self) -> Result<(), FciError> {
        let running = self.motion_id.take();
        let starting = self.pending_move.take().map(|p| p.command_id);
        let Some(move_id) = running.or(starting) else {
            return Ok(());
        };
        let stop_id = self.send_request(&StopMoveRequest)?;
        let timeout = self.config.response_timeout;
        let response: StopMoveResponse = self.wait_response(stop_id, timeout)?;
        if response.status != StopMoveStatus::Success {
            return Err(FciError::StopMoveRejected {
                status: response.status,
            });
        }
        let deadline = Instant::now() + timeout;
        while let Some(state) = self.receive_newest(remaining(deadline))? {
            if !is_motion_running(&state) {
                break;
            }
        }
        // The Move's own final response is of no interest after a cancel.
        self.responses.retain(|m| m.command_id != move_id);
        Ok(())
    }

    /// Stops torque control cleanly if running, then closes the command connection.
    pub fn close(mut self) -> Result<(), FciError> {
        let result = self.stop();
        self.tcp.shutdown();
        result
    }

    // ---- internals ----

    fn send_request<P: TcpPayload>(&mut self, payload: &P) -> Result<u32, FciError> {
        let id = self.next_command_id;
        self.next_command_id = self.next_command_id.wrapping_add(1);
        self.tcp.send(&encode_message(id, payload))?;
        Ok(id)
    }

    fn collect_responses(&mut self) -> Result<(), FciError> {
        while let Some(message) = self.tcp.pop_message()? {
            self.responses.push(message);
        }
        Ok(())
    }

    fn take_response<P: TcpPayload>(&mut self, command_id: u32) -> Result<Option<P>, FciError> {
        let Some(index) = self
            .responses
            .iter()
            .position(|m| m.command_id == command_id)
        else {
            return Ok(None);
        };
        let message = self.responses.swap_remove(index);
        let (_, payload) = decode_message::<P>(&message.bytes)?;
        Ok(Some(payload))
    }

    fn wait_response<P: TcpPayload>(
        &mut self,
        command_id: u32,
        timeout: Duration,
    ) -> Result<P, FciError> {
        let deadline = Instant::now() + timeout;
        loop {
            // A robot may answer and hang up at once (refused Connect): keep the answer.
            let read = self.tcp.read_available();
            self.collect_responses()?;
            if let Some(response) = self.take_response::<P>(command_id)? {
                return Ok(response);
            }
            read?;
            let left = remaining(deadline);
            if left.is_zero() {
                return Err(FciError::ResponseTimeout {
                    command: P::NAME,
                    timeout,
                });
            }
            wait_readable(self.tcp.stream(), left).map_err(|source| FciError::Io {
                what: "waiting on the FCI TCP socket",
                source,
            })?;
        }
    }

    /// The Move's final status, skipping the MotionStarted that precedes it.
    fn wait_move_result(
        &mut self,
        move_id: u32,
        timeout: Duration,
    ) -> Result<MoveStatus, FciError> {
        let deadline = Instant::now() + timeout;
        loop {
            let response: MoveResponse = self.wait_response(move_id, remaining(deadline))?;
            if response.status != MoveStatus::MotionStarted {
                return Ok(response.status);
            }
        }
    }

    /// Per tick: notices a closed connection (like libfranka's tcpThrowIfConnectionClosed) and
    /// keeps responses that arrive unasked, such as a Move aborted by a reflex.
    fn check_command_channel(&mut self) -> Result<(), FciError> {
        let read = self.tcp.read_available();
        self.collect_responses()?;
        match read {
            Ok(()) => Ok(()),
            Err(CommandChannelError::Closed) => {
                self.motion_id = None;
                Err(FciError::Tcp(CommandChannelError::Closed))
            }
            Err(e) => Err(e.into()),
        }
    }

    fn check_motion(&mut self, state: RobotState) -> Result<RobotState, FciError> {
        if let Some(pending) = self.pending_move {
            return self.check_start(pending, state);
        }
        let Some(move_id) = self.motion_id else {
            return Ok(state);
        };
        if is_torque_control_mode(&state) {
            return Ok(state);
        }
        // The robot left the mode on its own: its Move response says why.
        self.motion_id = None;
        let status = self
            .wait_move_result(move_id, self.config.response_timeout)
            .ok();
        Err(FciError::MotionAborted {
            status,
            robot_mode: state.robot_mode,
            reflex_reasons: state.reflex_reason.active_names().collect(),
        })
    }

    /// A pending Move: refused (its response says so), started (the state is in torque
    /// control), or too late.
    fn check_start(
        &mut self,
        pending: PendingMove,
        state: RobotState,
    ) -> Result<RobotState, FciError> {
        if let Some(response) = self.take_response::<MoveResponse>(pending.command_id)? {
            match response.status {
                // MotionStarted comes first; the state tells us when it is in effect.
                MoveStatus::MotionStarted => {}
                status => {
                    self.pending_move = None;
                    return Err(FciError::MoveRejected { status });
                }
            }
        }
        if is_torque_control_mode(&state) {
            self.pending_move = None;
            self.motion_id = Some(pending.command_id);
            self.last_tau = [0.0; 7];
        } else if Instant::now() >= pending.deadline {
            self.pending_move = None;
            return Err(FciError::StartTimeout {
                timeout: self.config.response_timeout,
                robot_mode: state.robot_mode,
            });
        }
        Ok(state)
    }

    fn send_command(
        &mut self,
        message_id: u64,
        tau_j_d: &[f64; 7],
        finished: bool,
    ) -> Result<(), FciError> {
        let mut command = RobotCommand {
            message_id,
            ..RobotCommand::default()
        };
        // dq_c stays zero: the joint-velocity generator of torque control commands standstill.
        command.motion.motion_generation_finished = finished;
        command.control.tau_J_d = *tau_j_d;
        command.encode(&mut self.command_buffer);
        let Some(robot) = self.robot_udp else {
            // connect() waits for the first state, which sets robot_udp.
            unreachable!("robot UDP address is known once connect() has returned");
        };
        self.udp
            .send_to(&self.command_buffer, robot)
            .map_err(|source| FciError::Io {
                what: "sending RobotCommand over UDP",
                source,
            })?;
        Ok(())
    }

    /// Returns the newest state newer than the last one returned, waiting up to `timeout`;
    /// `Ok(None)` on timeout. Decodes only the winner.
    fn receive_newest(&mut self, timeout: Duration) -> Result<Option<RobotState>, FciError> {
        let deadline = Instant::now() + timeout;
        let mut best_id = self.last_message_id;
        let mut found = false;
        loop {
            // Drain everything already queued, keeping the highest message_id.
            loop {
                let spare = 1 - self.state_buffers.newest;
                match self.udp.recv_from(&mut self.state_buffers.slots[spare]) {
                    Ok((len, source)) => {
                        if len != ROBOT_STATE_SIZE {
                            return Err(FciError::StateSize {
                                expected: ROBOT_STATE_SIZE,
                                actual: len,
                            });
                        }
                        let datagram = &self.state_buffers.slots[spare][..len];
                        let id = RobotState::peek_message_id(datagram).unwrap_or(0);
                        self.robot_udp.get_or_insert(source);
                        if id > best_id {
                            best_id = id;
                            found = true;
                            self.state_buffers.newest = spare;
                        }
                    }
                    Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                    Err(source) => {
                        return Err(FciError::Io {
                            what: "receiving RobotState over UDP",
                            source,
                        });
                    }
                }
            }
            if found {
                let newest = self.state_buffers.newest;
                let state =
                    RobotState::decode(&self.state_buffers.slots[newest][..ROBOT_STATE_SIZE])?;
                self.last_message_id = state.message_id;
                self.robot_mode = state.robot_mode;
                return Ok(Some(state));
            }
            let left = remaining(deadline);
            if left.is_zero() {
                return Ok(None);
            }
            wait_readable(&self.udp, left).map_err(|source| FciError::Io {
                what: "waiting on the UDP state socket",
                source,
            })?;
        }
    }
}

impl Drop for FciClient {
    /// If control is still running, ask the robot to stop (best effort, no waiting: a drop must
    /// not block), then close the command connection, which also ends the session on the robot.
    fn drop(&mut self) {
        if self.motion_id.is_some() || self.pending_move.is_some() {
            let id = self.next_command_id;
            let _ = self.tcp.send(&encode_message(id, &StopMoveRequest));
        }
        self.tcp.shutdown();
    }
}

fn is_torque_control_mode(state: &RobotState) -> bool {
    state.robot_mode == crate::wire::RobotMode::Move
        && state.motion_generator_mode == MotionGeneratorMode::JointVelocity
        && state.controller_mode == ControllerMode::ExternalController
}

/// libfranka's `motionGeneratorRunning() || controllerRunning()`.
fn is_motion_running(state: &RobotState) -> bool {
    state.motion_generator_mode != MotionGeneratorMode::Idle
        || state.controller_mode == ControllerMode::ExternalController
}
