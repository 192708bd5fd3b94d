//! What the Franka session tells the operator: a stop and its reasons, a refused recovery, a
//! resumed control. Stops and refusals go into the arm's heartbeat (`orchestrator status` shows
//! the last one), and while the arm stays braked its reason is said again every few seconds, so
//! a later error (a late state) does not hide why the robot is not moving; progress goes to the
//! log. Kept in a fixed queue and formatted in place, so the 1 kHz loop allocates nothing for it.

use core::fmt;

use franka_fci::wire::{ErrorRecoveryStatus, MoveStatus, RobotErrors, RobotMode, SetterStatus};
use station_config::ErrorRecovery;
use station_service::Health;

use super::FrankaSession;

/// How to recover, for the messages that leave the robot braked.
const RECOVER_HINT: &str = "station-cmd arm-recover";

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Event {
    /// The robot ended torque control on its own.
    Stopped {
        status: Option<MoveStatus>,
        robot_mode: RobotMode,
        reasons: RobotErrors,
    },
    BrakedAtStart {
        robot_mode: RobotMode,
        errors: RobotErrors,
    },
    RecoveredAtStart {
        robot_mode: RobotMode,
        errors: RobotErrors,
    },
    Recovering {
        robot_mode: RobotMode,
    },
    RecoveryRefused {
        status: ErrorRecoveryStatus,
        robot_mode: RobotMode,
    },
    SettingRefused {
        command: &'static str,
        status: SetterStatus,
        robot_mode: RobotMode,
    },
    /// The Move after a recovery was refused or did not start.
    RestartRefused {
        status: Option<MoveStatus>,
        robot_mode: RobotMode,
    },
    Resumed,
    NothingToRecover {
        session: FrankaSession,
    },
    UnknownRequest {
        kind: u32,
    },
    RobotModeWhileBraked {
        robot_mode: RobotMode,
    },
}

/// Events not yet reported; more than this in one tick drops the oldest.
const QUEUE: usize = 4;
/// How often the reason of a lasting brake is said again.
const REMIND_EVERY_NS: u64 = 2_000_000_000;

#[derive(Debug, Default)]
pub(super) struct News {
    queue: [Option<Event>; QUEUE],
    /// Why the arm is braked, while it is.
    braked_because: Option<Event>,
    next_reminder_ns: u64,
}

impl News {
    pub(super) fn push(&mut self, event: Event) {
        if event.brakes() {
            self.braked_because = Some(event);
        } else if event == Event::Resumed {
            self.braked_because = None;
        }
        match self.queue.iter_mut().find(|slot| slot.is_none()) {
            Some(slot) => *slot = Some(event),
            None => {
                self.queue.rotate_left(1);
                self.queue[QUEUE - 1] = Some(event);
            }
        }
    }

    #[cfg(test)]
    pub(super) fn pending(&self) -> impl Iterator<Item = &Event> {
        self.queue.iter().flatten()
    }

    pub(super) fn report(&mut self, health: &mut Health, policy: ErrorRecovery, now_ns: u64) {
        let mut reported = false;
        for event in self.queue.iter_mut().filter_map(Option::take) {
            report(event, health, policy);
            reported = true;
        }
        if reported {
            self.next_reminder_ns = now_ns + REMIND_EVERY_NS;
        } else if let Some(reason) = self.braked_because
            && now_ns >= self.next_reminder_ns
        {
            report(reason, health, policy);
            self.next_reminder_ns = now_ns + REMIND_EVERY_NS;
        }
    }
}

impl Event {
    /// The events that leave the arm braked, whose message stays the arm's word while it is.
    fn brakes(&self) -> bool {
        matches!(
            self,
            Event::Stopped { .. }
                | Event::BrakedAtStart { .. }
                | Event::RecoveryRefused { .. }
                | Event::SettingRefused { .. }
                | Event::RestartRefused { .. }
        )
    }
}

/// The set flags by their libfranka names, or "none".
struct Flags(RobotErrors);

impl fmt::Display for Flags {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mut names = self.0.active_names();
        match names.next() {
            None => f.write_str("none"),
            Some(first) => {
                f.write_str(first)?;
                names.try_for_each(|name| write!(f, ", {name}"))
            }
        }
    }
}

/// A Move status, or that none came.
struct MoveOutcome(Option<MoveStatus>);

impl fmt::Display for MoveOutcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(status) => write!(f, "{status:?}"),
            None => f.write_str("no answer"),
        }
    }
}

/// Heartbeat messages are cut at 128 bytes: what happened first, what to do last.
fn report(event: Event, health: &mut Health, policy: ErrorRecovery) {
    match event {
        Event::Stopped {
            status,
            robot_mode,
            reasons,
        } => health.error_fmt(format_args!(
            "braked: reflex {} (robot {robot_mode:?}, Move {}): {RECOVER_HINT}",
            Flags(reasons),
            MoveOutcome(status)
        )),
        Event::BrakedAtStart { robot_mode, errors } => health.error_fmt(format_args!(
            "braked at start: robot {robot_mode:?} ({}), error_recovery \"{}\": {RECOVER_HINT}",
            Flags(errors),
            policy.name()
        )),
        Event::RecoveredAtStart { robot_mode, errors } => eprintln!(
            "arm: the robot was in {robot_mode:?} at start (errors: {}); recovered once, as \
             error_recovery = \"on_start\" allows",
            Flags(errors)
        ),
        Event::Recovering { robot_mode } => {
            eprintln!("arm: error recovery asked for by the operator (robot mode {robot_mode:?})")
        }
        Event::RecoveryRefused { status, robot_mode } => health.error_fmt(format_args!(
            "braked: recovery refused, {status:?} (robot {robot_mode:?}){}",
            match status {
                ErrorRecoveryStatus::ManualErrorRecoveryRequiredRejected =>
                    "; guide the arm out of the error by hand (Desk) first",
                ErrorRecoveryStatus::EmergencyAborted => "; release the user stop first",
                _ => "",
            }
        )),
        Event::SettingRefused {
            command,
            status,
            robot_mode,
        } => health.error_fmt(format_args!(
            "braked: recovery failed, {command} refused, {status:?} (robot {robot_mode:?})"
        )),
        Event::RestartRefused { status, robot_mode } => health.error_fmt(format_args!(
            "braked: recovery failed, no torque control (Move {}, robot {robot_mode:?}): \
             {RECOVER_HINT}",
            MoveOutcome(status)
        )),
        Event::Resumed => eprintln!("arm: torque control resumed, holding the present pose"),
        Event::NothingToRecover { session } => {
            eprintln!("arm: recovery request ignored: the session is {session:?}, not braked")
        }
        Event::UnknownRequest { kind } => {
            health.error_fmt(format_args!("arm/request kind {kind} is unknown: ignored"))
        }
        Event::RobotModeWhileBraked { robot_mode } => {
            eprintln!("arm: braked; the robot is now in {robot_mode:?}")
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_queue_keeps_the_newest_and_reports_in_order() {
        let mut news = News::default();
        for kind in 0..6 {
            news.push(Event::UnknownRequest { kind });
        }
        let kinds: Vec<u32> = news
            .pending()
            .map(|e| match e {
                Event::UnknownRequest { kind } => *kind,
                _ => unreachable!("only unknown requests were pushed"),
            })
            .collect();
        assert_eq!(kinds, [2, 3, 4, 5]);
    }

    #[test]
    fn a_lasting_brake_is_remembered_until_control_resumes() {
        let mut news = News::default();
        let stop = Event::Stopped {
            status: Some(MoveStatus::ReflexAborted),
            robot_mode: RobotMode::Reflex,
            reasons: RobotErrors::default(),
        };
        news.push(stop);
        news.push(Event::Recovering {
            robot_mode: RobotMode::Reflex,
        });
        assert_eq!(news.braked_because, Some(stop), "progress is no reason");
        news.push(Event::Resumed);
        assert_eq!(news.braked_because, None);
    }

    #[test]
    fn flags_are_named_like_libfranka() {
        let mut errors = RobotErrors::default();
        assert_eq!(Flags(errors).to_string(), "none");
        errors.0[6] = true;
        errors.0[25] = true;
        assert_eq!(
            Flags(errors).to_string(),
            "joint_reflex, communication_constraints_violation"
        );
    }
}
