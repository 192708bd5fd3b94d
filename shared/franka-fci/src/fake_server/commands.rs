//! The fake robot's answers to the setters and to error recovery, as the robot gives them:
//! settings only while no motion runs, recovery only from a reflex a machine may clear.

use super::Shared;
use super::log::RecordedTcpCommand;
use super::robot::{FakeRobot, Recovery, Session};
use crate::net::RawMessage;
use crate::wire::{
    AutomaticErrorRecoveryRequest, AutomaticErrorRecoveryResponse, ErrorRecoveryStatus,
    RobotErrors, RobotMode, SetCollisionBehaviorRequest, SetCollisionBehaviorResponse,
    SetLoadRequest, SetLoadResponse, SetterStatus, decode_message,
};

/// The heaviest load the Panda carries (datasheet payload), kg.
pub const MAX_LOAD_KG: f64 = 3.0;

/// Why the fake refuses thresholds as an invalid argument: not finite, not positive, or a contact
/// (lower) threshold above the collision (upper) one it pairs with. The robot's own limits are not
/// published; these are the ones no sensible setting breaks.
pub fn collision_behavior_problem(request: &SetCollisionBehaviorRequest) -> Option<String> {
    for (field, values) in request.fields() {
        if let Some((i, v)) = values
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v > 0.0))
        {
            return Some(format!("{field}[{i}] is {v}, not a positive number"));
        }
    }
    let fields = request.fields();
    for pair in fields.chunks(2) {
        let ((lower_name, lower), (upper_name, upper)) = (pair[0], pair[1]);
        if let Some(i) = (0..lower.len()).find(|&i| lower[i] > upper[i]) {
            return Some(format!(
                "{lower_name}[{i}] {} is above {upper_name}[{i}] {}",
                lower[i], upper[i]
            ));
        }
    }
    None
}

/// Why the fake refuses a load: a mass outside 0..=3 kg, anything not finite, or an inertia that is
/// not symmetric positive semi-definite (checked on its diagonal and 2x2 minors).
pub fn load_problem(load: &SetLoadRequest) -> Option<String> {
    let finite = load.m_load.is_finite()
        && load.F_x_Cload.iter().all(|v| v.is_finite())
        && load.I_load.iter().all(|v| v.is_finite());
    if !finite {
        return Some("a value is not finite".into());
    }
    if !(0.0..=MAX_LOAD_KG).contains(&load.m_load) {
        return Some(format!(
            "m_load {} kg is outside 0..={MAX_LOAD_KG}",
            load.m_load
        ));
    }
    let i = |r: usize, c: usize| load.I_load[c * 3 + r];
    for (r, c) in [(0, 1), (0, 2), (1, 2)] {
        if (i(r, c) - i(c, r)).abs() > 1e-12 {
            return Some(format!("I_load is not symmetric at ({r}, {c})"));
        }
        if i(r, r) * i(c, c) < i(r, c) * i(r, c) {
            return Some(format!(
                "I_load is not positive semi-definite ({r}, {c} minor)"
            ));
        }
    }
    if (0..3).any(|k| i(k, k) < 0.0) {
        return Some("I_load has a negative diagonal entry".into());
    }
    None
}

impl FakeRobot {
    /// A setter is possible whenever no motion runs (Idle, and after a reflex).
    fn setter_status(&self, problem: Option<String>, shared: &Shared) -> SetterStatus {
        if self.motion.is_some() || self.robot_mode == RobotMode::Move {
            return SetterStatus::CommandNotPossibleRejected;
        }
        match problem {
            Some(text) => {
                shared.log().setting_refusals.push(text);
                SetterStatus::InvalidArgumentRejected
            }
            None => SetterStatus::Success,
        }
    }

    pub(super) fn handle_set_collision_behavior(
        &mut self,
        session: &mut Session,
        message: &RawMessage,
        shared: &Shared,
    ) {
        let (header, request) = match decode_message::<SetCollisionBehaviorRequest>(&message.bytes)
        {
            Ok(decoded) => decoded,
            Err(e) => return shared.log().violation(format!("TCP: {e}")),
        };
        shared
            .log()
            .tcp_commands
            .push(RecordedTcpCommand::SetCollisionBehavior(
                header,
                Box::new(request),
            ));
        let status = self.setter_status(collision_behavior_problem(&request), shared);
        if status == SetterStatus::Success {
            self.collision = Some(request);
            shared.log().collision_behavior = Some(request);
        }
        let response = SetCollisionBehaviorResponse { status };
        Self::respond(session, header.command_id, &response, shared);
    }

    pub(super) fn handle_set_load(
        &mut self,
        session: &mut Session,
        message: &RawMessage,
        shared: &Shared,
    ) {
        let (header, request) = match decode_message::<SetLoadRequest>(&message.bytes) {
            Ok(decoded) => decoded,
            Err(e) => return shared.log().violation(format!("TCP: {e}")),
        };
        shared
            .log()
            .tcp_commands
            .push(RecordedTcpCommand::SetLoad(header, request));
        let status = self.setter_status(load_problem(&request), shared);
        if status == SetterStatus::Success {
            // The robot reports the load in every state from now on.
            self.load = request;
            shared.log().load = Some(request);
        }
        Self::respond(
            session,
            header.command_id,
            &SetLoadResponse { status },
            shared,
        );
    }

    pub(super) fn handle_error_recovery(
        &mut self,
        session: &mut Session,
        message: &RawMessage,
        shared: &Shared,
    ) {
        let (header, _) = match decode_message::<AutomaticErrorRecoveryRequest>(&message.bytes) {
            Ok(decoded) => decoded,
            Err(e) => return shared.log().violation(format!("TCP: {e}")),
        };
        shared
            .log()
            .tcp_commands
            .push(RecordedTcpCommand::AutomaticErrorRecovery(header));
        let immediate = if self.motion.is_some() || self.recovery.is_some() {
            Some(ErrorRecoveryStatus::CommandNotPossibleRejected)
        } else if self.user_stop {
            Some(ErrorRecoveryStatus::EmergencyAborted)
        } else if self.manual_recovery_required {
            Some(ErrorRecoveryStatus::ManualErrorRecoveryRequiredRejected)
        } else if self.robot_mode == RobotMode::Reflex {
            // The robot passes through its recovery mode for a while, then answers.
            self.robot_mode = RobotMode::AutomaticErrorRecovery;
            self.recovery = Some(Recovery {
                command_id: header.command_id,
                states_left: self.config.recovery_states,
            });
            None
        } else {
            // Nothing to recover: done at once.
            Some(ErrorRecoveryStatus::Success)
        };
        if let Some(status) = immediate {
            let response = AutomaticErrorRecoveryResponse { status };
            Self::respond(session, header.command_id, &response, shared);
        }
    }

    /// Counts a recovery down and answers it; the errors are gone, the robot Idle.
    pub(super) fn step_recovery(&mut self, session: Option<&mut Session>, shared: &Shared) {
        let Some(recovery) = self.recovery.as_mut() else {
            return;
        };
        if recovery.states_left > 0 {
            recovery.states_left -= 1;
            return;
        }
        let command_id = recovery.command_id;
        self.recovery = None;
        self.robot_mode = RobotMode::Idle;
        self.errors = RobotErrors::default();
        self.reflex_reason = RobotErrors::default();
        shared.log().error_recoveries += 1;
        if let Some(session) = session {
            let response = AutomaticErrorRecoveryResponse {
                status: ErrorRecoveryStatus::Success,
            };
            Self::respond(session, command_id, &response, shared);
        }
    }
}
