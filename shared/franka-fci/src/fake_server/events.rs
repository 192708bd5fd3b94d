//! What happens to the fake robot from outside the session: a reflex or the user stop a test
//! asks for, and the reflex the robot raises itself when a motion's commands stop coming.

use std::time::Instant;

use super::robot::{FakeRobot, Session};
use super::{COMMUNICATION_REFLEX, Shared, TestEvent};
use crate::wire::{MoveResponse, MoveStatus, RobotErrors, RobotMode};

impl FakeRobot {
    /// The robot stops: mode Reflex with `flag` as the active error and the reason.
    pub(super) fn enter_reflex(&mut self, flag: usize, manual_recovery: bool) {
        self.errors = RobotErrors::default();
        self.errors.0[flag] = true;
        self.reflex_reason = self.errors;
        self.manual_recovery_required = manual_recovery;
        self.recovery = None;
        if !self.user_stop {
            self.robot_mode = RobotMode::Reflex;
        }
    }

    /// Ends the running Move with `status`, answering it on the session's channel.
    fn abort_motion(&mut self, status: MoveStatus, session: Option<&mut Session>, shared: &Shared) {
        if let (Some(motion), Some(session)) = (self.motion.take(), session) {
            Self::respond(session, motion.move_id, &MoveResponse { status }, shared);
        }
        // A motion without a session was already ended by the disconnect.
    }

    pub(super) fn apply_test_events(&mut self, mut session: Option<&mut Session>, shared: &Shared) {
        let events: Vec<TestEvent> = std::mem::take(
            &mut *shared
                .events
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner()),
        );
        for event in events {
            match event {
                TestEvent::Reflex {
                    flag,
                    manual_recovery,
                } => {
                    self.enter_reflex(flag, manual_recovery);
                    self.abort_motion(MoveStatus::ReflexAborted, session.as_deref_mut(), shared);
                }
                TestEvent::UserStop { pressed: true } => {
                    self.user_stop = true;
                    self.recovery = None;
                    self.robot_mode = RobotMode::UserStopped;
                    self.abort_motion(MoveStatus::EmergencyAborted, session.as_deref_mut(), shared);
                }
                TestEvent::UserStop { pressed: false } => {
                    self.user_stop = false;
                    self.robot_mode = if self.errors.any() {
                        RobotMode::Reflex
                    } else {
                        RobotMode::Idle
                    };
                }
                TestEvent::GuidedOutOfError => self.manual_recovery_required = false,
            }
        }
    }

    /// A motion whose commands stop for longer than `command_loss_reflex` ends in the
    /// communication reflex, as on the robot.
    pub(super) fn watch_command_loss(&mut self, session: Option<&mut Session>, shared: &Shared) {
        let (Some(limit), Some(motion)) = (self.config.command_loss_reflex, self.motion.as_ref())
        else {
            return;
        };
        if Instant::now().duration_since(motion.last_answer) > limit {
            self.enter_reflex(COMMUNICATION_REFLEX, false);
            self.abort_motion(MoveStatus::ReflexAborted, session, shared);
        }
    }
}
