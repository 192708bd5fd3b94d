//! What the fake robot saw, for test assertions.

use crate::wire::{
    CommandHeader, ConnectRequest, MoveRequest, RobotMode, SetCollisionBehaviorRequest,
    SetLoadRequest,
};

/// One TCP command as decoded by the fake robot.
#[derive(Debug, Clone, PartialEq)]
pub enum RecordedTcpCommand {
    Connect(CommandHeader, ConnectRequest),
    Move(CommandHeader, MoveRequest),
    StopMove(CommandHeader),
    /// Boxed: 416 bytes of thresholds would size every other entry.
    SetCollisionBehavior(CommandHeader, Box<SetCollisionBehaviorRequest>),
    SetLoad(CommandHeader, SetLoadRequest),
    AutomaticErrorRecovery(CommandHeader),
    /// A well-framed command the fake does not implement (also listed as a violation).
    Unsupported {
        raw_command: u32,
        command_id: u32,
    },
}

/// One UDP RobotCommand, compact.
#[allow(non_snake_case)] // libfranka's name for the torque field
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReceivedTorqueCommand {
    pub message_id: u64,
    /// The newest state id the fake had sent when this arrived (equal = answered in time).
    pub latest_state_id: u64,
    pub tau_J_d: [f64; 7],
    pub motion_generation_finished: bool,
}

/// Upper bound on stored torque commands (two minutes at 1 kHz); counters keep counting.
pub const MAX_STORED_TORQUE_COMMANDS: usize = 120_000;

#[derive(Debug, Clone, PartialEq)]
pub struct FakeServerLog {
    pub tcp_commands: Vec<RecordedTcpCommand>,
    /// Everything not as libfranka would send it, in words. Empty means well-formed traffic.
    pub violations: Vec<String>,
    pub sessions_accepted: u32,
    pub states_sent: u64,
    /// States sent while torque control was running: the ones a command must answer.
    pub motion_states_sent: u64,
    pub commands_received: u64,
    /// Commands that answered a state not answered before (each state counts once).
    pub commands_answering_new_state: u64,
    /// Commands that echoed an older state than the newest sent (late but valid).
    pub late_commands: u64,
    /// Commands that arrived while no motion ran (e.g. a finish repeated after the robot stopped).
    pub commands_outside_motion: u64,
    pub torque_commands: Vec<ReceivedTorqueCommand>,
    pub motions_started: u32,
    pub motions_finished: u32,
    pub motions_stopped: u32,
    /// Simulated joint state after the last tick.
    pub q: [f64; 7],
    pub dq: [f64; 7],
    /// Torques the simulation applied in the last tick.
    pub applied_tau: [f64; 7],
    /// The robot's mode after the last tick.
    pub robot_mode: RobotMode,
    /// The thresholds the robot accepted last, and the load (both `None` until set).
    pub collision_behavior: Option<SetCollisionBehaviorRequest>,
    pub load: Option<SetLoadRequest>,
    /// Why settings were refused as invalid arguments, in words.
    pub setting_refusals: Vec<String>,
    /// Recoveries that brought the robot from a reflex back to Idle.
    pub error_recoveries: u32,
}

impl Default for FakeServerLog {
    fn default() -> Self {
        Self {
            tcp_commands: Vec::new(),
            violations: Vec::new(),
            sessions_accepted: 0,
            states_sent: 0,
            motion_states_sent: 0,
            commands_received: 0,
            commands_answering_new_state: 0,
            late_commands: 0,
            commands_outside_motion: 0,
            torque_commands: Vec::new(),
            motions_started: 0,
            motions_finished: 0,
            motions_stopped: 0,
            q: [0.0; 7],
            dq: [0.0; 7],
            applied_tau: [0.0; 7],
            robot_mode: RobotMode::Idle,
            collision_behavior: None,
            load: None,
            setting_refusals: Vec::new(),
            error_recoveries: 0,
        }
    }
}

impl FakeServerLog {
    /// Commands received for distinct states / states sent during torque control.
    pub fn command_success_rate(&self) -> f64 {
        if self.motion_states_sent == 0 {
            return 0.0;
        }
        self.commands_answering_new_state as f64 / self.motion_states_sent as f64
    }

    pub(crate) fn violation(&mut self, text: String) {
        // Bounded so a misbehaving client cannot grow the log without end.
        if self.violations.len() < 1000 {
            self.violations.push(text);
        }
    }
}
