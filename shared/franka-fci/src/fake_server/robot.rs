//! The fake robot's thread: one loop per state period handling TCP, UDP and the simulation.

use std::io;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Instant;

use super::log::{MAX_STORED_TORQUE_COMMANDS, ReceivedTorqueCommand, RecordedTcpCommand};
use super::sim_arm::SimulatedArm;
use super::{FakeRobotConfig, Shared};
use crate::net::{CommandChannelError, MessageStream, RawMessage};
use crate::wire::{
    Command, ConnectRequest, ConnectResponse, ConnectStatus, ControllerMode, MotionGeneratorMode,
    MoveControllerMode, MoveMotionGeneratorMode, MoveRequest, MoveResponse, MoveStatus,
    ROBOT_COMMAND_SIZE, ROBOT_STATE_SIZE, RobotCommand, RobotErrors, RobotMode, RobotState,
    StopMoveRequest, StopMoveResponse, StopMoveStatus, TcpPayload, decode_message, encode_message,
};
use crate::wire::{SetCollisionBehaviorRequest, SetLoadRequest};

/// Window of the reported `control_command_success_rate` (last 100 states).
const SUCCESS_WINDOW: usize = 100;

/// One connected client.
pub(super) struct Session {
    pub(super) tcp: MessageStream,
    peer_ip: std::net::IpAddr,
    /// Set by a successful Connect: where states go and commands must come from.
    pub(super) client_udp: Option<SocketAddr>,
    /// The client hung up: its last commands are handled, their answers go nowhere.
    hung_up: bool,
}

/// The running Move (torque control).
pub(super) struct Motion {
    pub(super) move_id: u32,
    /// Whether state `id % SUCCESS_WINDOW` was answered, for the reported success rate.
    answered: [bool; SUCCESS_WINDOW],
    states_in_window: usize,
    /// When a command last answered a new state (or the motion started).
    pub(super) last_answer: Instant,
}

/// An AutomaticErrorRecovery under way: the robot answers it when its mode returns to Idle.
pub(super) struct Recovery {
    pub(super) command_id: u32,
    pub(super) states_left: u32,
}

pub(super) struct FakeRobot {
    pub(super) config: FakeRobotConfig,
    arm: SimulatedArm,
    commanded_tau: [f64; 7],
    previous_tau: [f64; 7],
    message_id: u64,
    last_answered_id: u64,
    pub(super) motion: Option<Motion>,
    pub(super) robot_mode: RobotMode,
    /// The errors active now (set by a reflex, cleared by recovery).
    pub(super) errors: RobotErrors,
    /// The errors that stopped the last motion.
    pub(super) reflex_reason: RobotErrors,
    /// The active error is one only a person can clear (guiding the arm in Desk).
    pub(super) manual_recovery_required: bool,
    pub(super) user_stop: bool,
    pub(super) recovery: Option<Recovery>,
    pub(super) collision: Option<SetCollisionBehaviorRequest>,
    pub(super) load: SetLoadRequest,
    state_buffer: Box<[u8; ROBOT_STATE_SIZE]>,
    /// One byte more than a command so oversized datagrams are seen as such.
    command_buffer: [u8; ROBOT_COMMAND_SIZE + 1],
}

pub(super) fn run(
    config: FakeRobotConfig,
    listener: TcpListener,
    udp: UdpSocket,
    shared: Arc<Shared>,
) {
    let period = config.state_period;
    let mut robot = FakeRobot {
        arm: SimulatedArm::new(config.arm.clone(), config.initial_q),
        config,
        commanded_tau: [0.0; 7],
        previous_tau: [0.0; 7],
        message_id: 0,
        last_answered_id: 0,
        motion: None,
        robot_mode: RobotMode::Idle,
        errors: RobotErrors::default(),
        reflex_reason: RobotErrors::default(),
        manual_recovery_required: false,
        user_stop: false,
        recovery: None,
        collision: None,
        load: SetLoadRequest {
            m_load: 0.0,
            F_x_Cload: [0.0; 3],
            I_load: [0.0; 9],
        },
        state_buffer: Box::new([0; ROBOT_STATE_SIZE]),
        command_buffer: [0; ROBOT_COMMAND_SIZE + 1],
    };
    let mut session: Option<Session> = None;
    let mut next_tick = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if next_tick > now {
            std::thread::sleep(next_tick - now);
        }
        next_tick += period;
        // After a long stall (loaded test machine) resume the cadence instead of bursting.
        if Instant::now() > next_tick + 10 * period {
            next_tick = Instant::now();
        }

        accept(&listener, &mut session, &mut robot, &shared);
        if let Some(active) = session.as_mut()
            && !robot.serve_tcp(active, &shared)
        {
            robot.end_motion_on_disconnect(&shared);
            session = None;
        }
        if let Some(active) = session.as_mut() {
            robot.receive_commands(&udp, active, &shared);
        }
        robot.apply_test_events(session.as_mut(), &shared);
        robot.watch_command_loss(session.as_mut(), &shared);
        robot.step_recovery(session.as_mut(), &shared);
        let dt = period.as_secs_f64();
        robot.step(dt);
        if let Some(client_udp) = session.as_ref().and_then(|s| s.client_udp) {
            robot.send_state(&udp, client_udp, dt, &shared);
        }
        let mut log = shared.log();
        log.q = robot.arm.q;
        log.dq = robot.arm.dq;
        log.applied_tau = robot.applied_tau();
        log.robot_mode = robot.robot_mode;
    }
    if let Some(active) = session {
        active.tcp.shutdown();
    }
}

fn accept(
    listener: &TcpListener,
    session: &mut Option<Session>,
    robot: &mut FakeRobot,
    shared: &Shared,
) {
    match listener.accept() {
        Ok((stream, peer)) => {
            // One client at a time, like the robot: a new connection replaces the old one.
            if let Some(old) = session.take() {
                old.tcp.shutdown();
                robot.end_motion_on_disconnect(shared);
            }
            match MessageStream::new(stream) {
                Ok(tcp) => {
                    shared.log().sessions_accepted += 1;
                    *session = Some(Session {
                        tcp,
                        peer_ip: peer.ip(),
                        client_udp: None,
                        hung_up: false,
                    });
                }
                Err(e) => shared
                    .log()
                    .violation(format!("configuring accepted TCP socket: {e}")),
            }
        }
        Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
        Err(e) => shared.log().violation(format!("accepting TCP: {e}")),
    }
}

impl FakeRobot {
    fn applied_tau(&self) -> [f64; 7] {
        if self.motion.is_some() {
            self.commanded_tau
        } else {
            [0.0; 7]
        }
    }

    fn step(&mut self, dt: f64) {
        let tau = self.applied_tau();
        self.arm.step(&tau, dt);
    }

    /// Handles all complete TCP messages; false when the session is over.
    fn serve_tcp(&mut self, session: &mut Session, shared: &Shared) -> bool {
        // A client that sends its last command and hangs up (a StopMove on drop) still has
        // that command handled, as the robot would.
        let open = match session.tcp.read_available() {
            Ok(()) => true,
            Err(CommandChannelError::Closed) => {
                session.hung_up = true;
                false
            }
            Err(e) => {
                shared.log().violation(format!("TCP read: {e}"));
                return false;
            }
        };
        loop {
            match session.tcp.pop_message() {
                Ok(Some(message)) => {
                    if !self.handle_message(session, message, shared) {
                        return false;
                    }
                }
                Ok(None) => return open,
                Err(e) => {
                    shared.log().violation(format!("TCP framing: {e}"));
                    return false;
                }
            }
        }
    }

    /// One TCP command; false ends the session (as after a refused Connect).
    fn handle_message(
        &mut self,
        session: &mut Session,
        message: RawMessage,
        shared: &Shared,
    ) -> bool {
        let Some(command) = Command::from_wire(message.raw_command) else {
            shared
                .log()
                .violation(format!("TCP: unknown command {}", message.raw_command));
            return true;
        };
        if command != Command::Connect && session.client_udp.is_none() {
            shared
                .log()
                .violation(format!("TCP: {command:?} before a successful Connect"));
        }
        match command {
            Command::Connect => self.handle_connect(session, &message, shared),
            Command::Move => {
                self.handle_move(session, &message, shared);
                true
            }
            Command::StopMove => {
                self.handle_stop_move(session, &message, shared);
                true
            }
            Command::SetCollisionBehavior => {
                self.handle_set_collision_behavior(session, &message, shared);
                true
            }
            Command::SetLoad => {
                self.handle_set_load(session, &message, shared);
                true
            }
            Command::AutomaticErrorRecovery => {
                self.handle_error_recovery(session, &message, shared);
                true
            }
            other => {
                let mut log = shared.log();
                log.tcp_commands.push(RecordedTcpCommand::Unsupported {
                    raw_command: message.raw_command,
                    command_id: message.command_id,
                });
                log.violation(format!(
                    "TCP: {other:?} is not implemented by the fake robot"
                ));
                true
            }
        }
    }

    fn handle_connect(
        &mut self,
        session: &mut Session,
        message: &RawMessage,
        shared: &Shared,
    ) -> bool {
        let (header, request) = match decode_message::<ConnectRequest>(&message.bytes) {
            Ok(decoded) => decoded,
            Err(e) => {
                shared.log().violation(format!("TCP: {e}"));
                return false;
            }
        };
        shared
            .log()
            .tcp_commands
            .push(RecordedTcpCommand::Connect(header, request));
        let ours = self.config.protocol_version;
        if session.client_udp.is_some() {
            shared
                .log()
                .violation("TCP: second Connect in one session".to_string());
        }
        let status = if request.version == ours {
            ConnectStatus::Success
        } else {
            shared.log().violation(format!(
                "Connect::Request.version is {}, the fake robot speaks {ours}",
                request.version
            ));
            ConnectStatus::IncompatibleLibraryVersion
        };
        let response = ConnectResponse {
            status,
            version: ours,
        };
        if let Err(e) = session
            .tcp
            .send(&encode_message(header.command_id, &response))
        {
            shared
                .log()
                .violation(format!("TCP send Connect::Response: {e}"));
            return false;
        }
        if status != ConnectStatus::Success {
            return false;
        }
        if request.udp_port == 0 {
            shared
                .log()
                .violation("Connect::Request.udp_port is 0".to_string());
        }
        session.client_udp = Some(SocketAddr::new(session.peer_ip, request.udp_port));
        true
    }

    fn handle_move(&mut self, session: &mut Session, message: &RawMessage, shared: &Shared) {
        let (header, request) = match decode_message::<MoveRequest>(&message.bytes) {
            Ok(decoded) => decoded,
            Err(e) => {
                shared.log().violation(format!("TCP: {e}"));
                return;
            }
        };
        shared
            .log()
            .tcp_commands
            .push(RecordedTcpCommand::Move(header, request));
        let torque_control = request.controller_mode == MoveControllerMode::ExternalController
            && request.motion_generator_mode == MoveMotionGeneratorMode::JointVelocity;
        let status = if self.motion.is_some() {
            shared
                .log()
                .violation("Move while a motion is running".to_string());
            MoveStatus::CommandNotPossibleRejected
        } else if self.robot_mode != RobotMode::Idle {
            // A reflex (until recovered), the user stop, a recovery under way: the robot will
            // not move. Asking is no protocol error, so no violation.
            MoveStatus::CommandNotPossibleRejected
        } else if !torque_control {
            shared.log().violation(format!(
                "Move {:?}/{:?}: the fake robot only does torque control \
                 (ExternalController/JointVelocity)",
                request.controller_mode, request.motion_generator_mode
            ));
            MoveStatus::CommandNotPossibleRejected
        } else {
            self.motion = Some(Motion {
                move_id: header.command_id,
                answered: [false; SUCCESS_WINDOW],
                states_in_window: 0,
                last_answer: Instant::now(),
            });
            self.commanded_tau = [0.0; 7];
            self.robot_mode = RobotMode::Move;
            self.reflex_reason = RobotErrors::default();
            shared.log().motions_started += 1;
            MoveStatus::MotionStarted
        };
        Self::respond(session, header.command_id, &MoveResponse { status }, shared);
    }

    fn handle_stop_move(&mut self, session: &mut Session, message: &RawMessage, shared: &Shared) {
        let (header, _) = match decode_message::<StopMoveRequest>(&message.bytes) {
            Ok(decoded) => decoded,
            Err(e) => {
                shared.log().violation(format!("TCP: {e}"));
                return;
            }
        };
        shared
            .log()
            .tcp_commands
            .push(RecordedTcpCommand::StopMove(header));
        let status = match self.motion.take() {
            Some(motion) => {
                self.robot_mode = RobotMode::Idle;
                shared.log().motions_stopped += 1;
                // The fake's choice: the stopped Move is answered Aborted (libfranka ignores it).
                Self::respond(
                    session,
                    motion.move_id,
                    &MoveResponse {
                        status: MoveStatus::Aborted,
                    },
                    shared,
                );
                StopMoveStatus::Success
            }
            None => StopMoveStatus::CommandNotPossibleRejected,
        };
        Self::respond(
            session,
            header.command_id,
            &StopMoveResponse { status },
            shared,
        );
    }

    pub(super) fn respond<P: TcpPayload>(
        session: &mut Session,
        command_id: u32,
        payload: &P,
        shared: &Shared,
    ) {
        match session.tcp.send(&encode_message(command_id, payload)) {
            Ok(()) => {}
            // A client may send its last command and hang up before the answer arrives (a
            // StopMove on drop); the hang-up is seen here when it wins the race with the read.
            Err(CommandChannelError::Closed) => session.hung_up = true,
            Err(_) if session.hung_up => {}
            Err(e) => shared.log().violation(format!("TCP send {}: {e}", P::NAME)),
        }
    }

    /// Reads every queued RobotCommand, validates it, and applies the newest torques.
    fn receive_commands(&mut self, udp: &UdpSocket, session: &mut Session, shared: &Shared) {
        loop {
            let (len, source) = match udp.recv_from(&mut self.command_buffer) {
                Ok(received) => received,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                Err(e) => {
                    // Linux reports an earlier send to a closed port here; not the client's fault.
                    if e.kind() != io::ErrorKind::ConnectionRefused {
                        shared.log().violation(format!("UDP receive: {e}"));
                    }
                    return;
                }
            };
            let mut log = shared.log();
            log.commands_received += 1;
            if Some(source) != session.client_udp {
                log.violation(format!(
                    "RobotCommand from {source}, the client's UDP address is {:?}",
                    session.client_udp
                ));
            }
            let command = match RobotCommand::decode(&self.command_buffer[..len]) {
                Ok(command) => command,
                Err(e) => {
                    log.violation(format!("UDP: {e}"));
                    continue;
                }
            };
            let id = command.message_id;
            if id > self.message_id {
                log.violation(format!(
                    "RobotCommand.message_id {id} was never sent (newest state is {})",
                    self.message_id
                ));
                continue;
            }
            if id <= self.last_answered_id {
                log.violation(format!(
                    "RobotCommand.message_id {id} repeats or goes back (last answered {})",
                    self.last_answered_id
                ));
                continue;
            }
            self.last_answered_id = id;
            if log.torque_commands.len() < MAX_STORED_TORQUE_COMMANDS {
                log.torque_commands.push(ReceivedTorqueCommand {
                    message_id: id,
                    latest_state_id: self.message_id,
                    tau_J_d: command.control.tau_J_d,
                    motion_generation_finished: command.motion.motion_generation_finished,
                });
            }
            if let Some((joint, value)) = command
                .control
                .tau_J_d
                .iter()
                .enumerate()
                .find(|(_, t)| !t.is_finite())
            {
                log.violation(format!("RobotCommand.control.tau_J_d[{joint}] is {value}"));
                continue;
            }
            if command.motion.dq_c.iter().any(|&v| v != 0.0) {
                log.violation(format!(
                    "RobotCommand.motion.dq_c is {:?}; torque control commands zero velocity",
                    command.motion.dq_c
                ));
            }
            let Some(motion) = self.motion.as_mut() else {
                log.commands_outside_motion += 1;
                continue;
            };
            log.commands_answering_new_state += 1;
            motion.last_answer = Instant::now();
            if id < self.message_id {
                log.late_commands += 1;
            }
            // `as usize` on a u64 modulo 100 cannot truncate.
            motion.answered[(id % SUCCESS_WINDOW as u64) as usize] = true;
            self.commanded_tau = command.control.tau_J_d;
            if command.motion.motion_generation_finished {
                let move_id = motion.move_id;
                self.motion = None;
                self.robot_mode = RobotMode::Idle;
                log.motions_finished += 1;
                drop(log);
                Self::respond(
                    session,
                    move_id,
                    &MoveResponse {
                        status: MoveStatus::Success,
                    },
                    shared,
                );
            }
        }
    }

    /// The client is gone. A motion it left running ends as one whose commands stopped: the
    /// communication reflex, which the next session must recover from.
    fn end_motion_on_disconnect(&mut self, shared: &Shared) {
        if self.motion.take().is_some() {
            shared.log().motions_stopped += 1;
            self.enter_reflex(super::COMMUNICATION_REFLEX, false);
        }
        self.last_answered_id = self.message_id;
    }

    fn send_state(&mut self, udp: &UdpSocket, client_udp: SocketAddr, dt: f64, shared: &Shared) {
        self.message_id += 1;
        let in_motion = self.motion.is_some();
        let success_rate = match self.motion.as_mut() {
            Some(motion) => {
                // This state's slot starts unanswered; the rate covers the states before it.
                let rate = if motion.states_in_window == 0 {
                    0.0
                } else {
                    let answered = motion.answered.iter().filter(|&&a| a).count();
                    answered as f64 / motion.states_in_window as f64
                };
                motion.answered[(self.message_id % SUCCESS_WINDOW as u64) as usize] = false;
                motion.states_in_window = (motion.states_in_window + 1).min(SUCCESS_WINDOW);
                rate
            }
            None => 0.0,
        };
        let state = self.build_state(in_motion, success_rate, dt);
        state.encode(&mut self.state_buffer);
        let sent = udp.send_to(&self.state_buffer[..], client_udp);
        let mut log = shared.log();
        match sent {
            Ok(_) => {
                log.states_sent += 1;
                if in_motion {
                    log.motion_states_sent += 1;
                }
            }
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {}
            // The client's socket may be gone already; that ends up as a TCP close.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
            Err(e) => log.violation(format!("UDP send RobotState: {e}")),
        }
    }

    fn build_state(&mut self, in_motion: bool, success_rate: f64, dt: f64) -> RobotState {
        let tau = self.applied_tau();
        let mut dtau = [0.0; 7];
        for j in 0..7 {
            dtau[j] = (tau[j] - self.previous_tau[j]) / dt;
        }
        self.previous_tau = tau;
        // No kinematics here: the end effector pose is a fixed, plausible transform.
        let identity_at = |x: f64, y: f64, z: f64| {
            [
                1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, x, y, z, 1.0,
            ]
        };
        let identity = [
            1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
        ];
        let pose = identity_at(0.307, 0.0, 0.487);
        RobotState {
            message_id: self.message_id,
            O_T_EE: pose,
            O_T_EE_d: pose,
            F_T_EE: identity,
            EE_T_K: identity,
            F_T_NE: identity,
            NE_T_EE: identity,
            q: self.arm.q,
            q_d: self.arm.q,
            dq: self.arm.dq,
            theta: self.arm.q,
            dtheta: self.arm.dq,
            tau_J: tau,
            tau_J_d: tau,
            dtau_J: dtau,
            elbow: [self.arm.q[2], -1.0],
            elbow_d: [self.arm.q[2], -1.0],
            elbow_c: [self.arm.q[2], -1.0],
            O_T_EE_c: pose,
            O_ddP_O: [0.0, 0.0, -9.81],
            motion_generator_mode: if in_motion {
                MotionGeneratorMode::JointVelocity
            } else {
                MotionGeneratorMode::Idle
            },
            controller_mode: if in_motion {
                ControllerMode::ExternalController
            } else {
                ControllerMode::JointImpedance
            },
            errors: self.errors,
            reflex_reason: self.reflex_reason,
            robot_mode: self.robot_mode,
            m_load: self.load.m_load,
            F_x_Cload: self.load.F_x_Cload,
            I_load: self.load.I_load,
            control_command_success_rate: success_rate,
            ..RobotState::default()
        }
    }
}
