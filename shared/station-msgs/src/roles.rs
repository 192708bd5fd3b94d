//! The station's data-flow graph as data: the topics each role publishes and subscribes.
//!
//! A role is what a process of the station file does (the sim, the arm controller, a camera, ...).
//! Its ports are declared here once, as plain static tables, so the orchestrator can check a
//! station (`orchestrator up`, `orchestrator graph`) without linking any service: every required
//! subscription must have a publisher in the station, and a command topic exactly one writer.
//! Each service opens exactly these ports (its tests compare against this table).

use crate::topics::names;

/// What a process of the station does. `External` is a program whose ports this table does not
/// know (a stand-in in a test, a user's own tool): the graph shows it and checks nothing of it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Role {
    Sim,
    Arm,
    Hand,
    Camera,
    Policy,
    Executor,
    /// Writes every episode to disk.
    Recorder,
    /// Serves the live station to the Foxglove app (WebSocket).
    Viewer,
    /// Turns an operator's devices into `teleop/command` and episode events.
    Teleop,
    /// Not a `[[service]]`: the supervisor itself, which writes `executor/control`.
    Orchestrator,
    External,
}

impl Role {
    /// The roles a `[[service]]` may have, by the name the station file uses.
    pub const SERVICE_ROLES: [Role; 10] = [
        Role::Sim,
        Role::Arm,
        Role::Hand,
        Role::Camera,
        Role::Policy,
        Role::Executor,
        Role::Recorder,
        Role::Viewer,
        Role::Teleop,
        Role::External,
    ];

    pub const fn name(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Arm => "arm",
            Role::Hand => "hand",
            Role::Camera => "camera",
            Role::Policy => "policy",
            Role::Executor => "executor",
            Role::Recorder => "recorder",
            Role::Viewer => "viewer",
            Role::Teleop => "teleop",
            Role::Orchestrator => "orchestrator",
            Role::External => "external",
        }
    }

    pub fn parse(name: &str) -> Option<Role> {
        Role::SERVICE_ROLES.into_iter().find(|r| r.name() == name)
    }
}

/// How many writers a topic admits in one station.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TopicKind {
    /// Tells a device or a service what to do: exactly one writer, enforced by the transport
    /// (`max_publishers: 1`) and checked before anything starts.
    Command,
    /// What something measured or decided; one writer per station (a hot-swapped policy's two
    /// instances share one service).
    State,
    /// Requests from any number of clients.
    Request,
}

/// A topic as the graph names it. Camera frames are one topic per camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum TopicId {
    ArmState,
    ArmTarget,
    /// Error recovery by hand (`station-cmd arm-recover`): any number of tool processes.
    ArmRequest,
    HandState,
    HandTarget,
    TeleopCommand,
    PolicyRequest,
    PolicyChunk,
    ExecutorControl,
    ExecutorStatus,
    /// Mode changes and targets set by hand (`station-cmd`): any number of tool processes.
    ExecutorRequest,
    EpisodeEvent,
    RecorderStatus,
    SimArmState,
    SimArmCommand,
    SimHandState,
    SimHandCommand,
    SimWorldState,
    /// The sim's judgement of its task.
    SimTaskOutcome,
    /// `camera/<name>/frame/v1` of every camera service of the station.
    CameraFrame,
}

impl TopicId {
    /// The iceoryx2 service name; `camera/*/frame/v1` for the camera frames.
    pub const fn name(self) -> &'static str {
        match self {
            TopicId::ArmState => names::ARM_STATE,
            TopicId::ArmTarget => names::ARM_TARGET,
            TopicId::ArmRequest => names::ARM_REQUEST,
            TopicId::HandState => names::HAND_STATE,
            TopicId::HandTarget => names::HAND_TARGET,
            TopicId::TeleopCommand => names::TELEOP_COMMAND,
            TopicId::PolicyRequest => names::POLICY_REQUEST,
            TopicId::PolicyChunk => names::POLICY_CHUNK,
            TopicId::ExecutorControl => names::EXECUTOR_CONTROL,
            TopicId::ExecutorStatus => names::EXECUTOR_STATUS,
            TopicId::ExecutorRequest => names::EXECUTOR_REQUEST,
            TopicId::EpisodeEvent => names::EPISODE_EVENT,
            TopicId::RecorderStatus => names::RECORDER_STATUS,
            TopicId::SimArmState => names::SIM_ARM_STATE,
            TopicId::SimArmCommand => names::SIM_ARM_COMMAND,
            TopicId::SimHandState => names::SIM_HAND_STATE,
            TopicId::SimHandCommand => names::SIM_HAND_COMMAND,
            TopicId::SimWorldState => names::SIM_WORLD_STATE,
            TopicId::SimTaskOutcome => names::SIM_TASK_OUTCOME,
            TopicId::CameraFrame => "camera/*/frame/v1",
        }
    }

    pub const fn kind(self) -> TopicKind {
        match self {
            TopicId::ArmTarget
            | TopicId::HandTarget
            | TopicId::ExecutorControl
            | TopicId::SimArmCommand
            | TopicId::SimHandCommand => TopicKind::Command,
            TopicId::PolicyRequest
            | TopicId::ExecutorRequest
            | TopicId::ArmRequest
            | TopicId::EpisodeEvent => TopicKind::Request,
            _ => TopicKind::State,
        }
    }
}

/// One end of an edge of the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Port {
    pub topic: TopicId,
    /// A subscription the service cannot work without; publications are always "required".
    pub required: bool,
}

const fn req(topic: TopicId) -> Port {
    Port {
        topic,
        required: true,
    }
}

const fn opt(topic: TopicId) -> Port {
    Port {
        topic,
        required: false,
    }
}

/// The ports of one role, or of one backend of a role.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    pub publishes: &'static [Port],
    pub subscribes: &'static [Port],
}

impl Ports {
    const NONE: Ports = Ports {
        publishes: &[],
        subscribes: &[],
    };
}

/// The sim: hardware state out, torques in (it brakes when no command comes), the world for
/// renderers.
pub const SIM: Ports = Ports {
    publishes: &[
        req(TopicId::SimArmState),
        req(TopicId::SimHandState),
        req(TopicId::SimWorldState),
        req(TopicId::SimTaskOutcome),
    ],
    subscribes: &[opt(TopicId::SimArmCommand), opt(TopicId::SimHandCommand)],
};

/// The arm controller, whatever its backend: it holds its pose when no target comes.
pub const ARM: Ports = Ports {
    publishes: &[req(TopicId::ArmState)],
    subscribes: &[opt(TopicId::ArmTarget)],
};

/// What the arm's `sim` backend adds: the sim's hardware side.
pub const ARM_SIM_BACKEND: Ports = Ports {
    publishes: &[req(TopicId::SimArmCommand)],
    subscribes: &[req(TopicId::SimArmState)],
};

/// What the arm's `franka` backend adds: the operator's recovery requests, from tools outside
/// the station file (station-cmd), so never a publisher here.
pub const ARM_FRANKA_BACKEND: Ports = Ports {
    publishes: &[],
    subscribes: &[opt(TopicId::ArmRequest)],
};

pub const HAND: Ports = Ports {
    publishes: &[req(TopicId::HandState)],
    subscribes: &[opt(TopicId::HandTarget)],
};

pub const HAND_SIM_BACKEND: Ports = Ports {
    publishes: &[req(TopicId::SimHandCommand)],
    subscribes: &[req(TopicId::SimHandState)],
};

/// A camera publishes its own frame topic (`camera/<name>/frame/v1`).
pub const CAMERA: Ports = Ports {
    publishes: &[req(TopicId::CameraFrame)],
    subscribes: &[],
};

/// What a `sim` camera adds: the world it renders.
pub const CAMERA_SIM_SOURCE: Ports = Ports {
    publishes: &[],
    subscribes: &[req(TopicId::SimWorldState)],
};

/// The policy server reads the frames of the cameras its checkpoint names (at least one camera
/// must be in the station) and both robot states; without requests it only waits.
pub const POLICY: Ports = Ports {
    publishes: &[req(TopicId::PolicyChunk)],
    subscribes: &[
        req(TopicId::CameraFrame),
        req(TopicId::ArmState),
        req(TopicId::HandState),
        opt(TopicId::PolicyRequest),
    ],
};

/// The executor owns what the robot is told: the only writer of both target topics.
pub const EXECUTOR: Ports = Ports {
    publishes: &[
        req(TopicId::ArmTarget),
        req(TopicId::HandTarget),
        req(TopicId::PolicyRequest),
        req(TopicId::ExecutorStatus),
    ],
    subscribes: &[
        req(TopicId::ArmState),
        req(TopicId::HandState),
        opt(TopicId::ExecutorControl),
        opt(TopicId::PolicyChunk),
        opt(TopicId::TeleopCommand),
        // From tools outside the station file (station-cmd), so never a publisher here.
        opt(TopicId::ExecutorRequest),
    ],
};

/// The recorder reads the robot plane: what the robot measured and was told, what the policy
/// and the operator asked for, the frames, the sim's world (the objects' true poses) and the
/// episode events. All optional: it records what the station has. The sim's hardware side
/// (`sim/arm/*`, `sim/hand/*`) stays out: `arm/state` and `hand/state` carry its measurements.
pub const RECORDER: Ports = Ports {
    publishes: &[req(TopicId::RecorderStatus)],
    subscribes: &[
        opt(TopicId::ArmState),
        opt(TopicId::ArmTarget),
        opt(TopicId::HandState),
        opt(TopicId::HandTarget),
        opt(TopicId::TeleopCommand),
        opt(TopicId::PolicyRequest),
        opt(TopicId::PolicyChunk),
        opt(TopicId::ExecutorControl),
        opt(TopicId::ExecutorStatus),
        opt(TopicId::ExecutorRequest),
        opt(TopicId::EpisodeEvent),
        opt(TopicId::SimWorldState),
        opt(TopicId::SimTaskOutcome),
        opt(TopicId::CameraFrame),
    ],
};

/// The viewer shows the operator what teleoperation needs: the cameras, the arm's and hand's
/// state, the executor's mode, the recorder's status. All optional.
pub const VIEWER: Ports = Ports {
    publishes: &[],
    subscribes: &[
        opt(TopicId::CameraFrame),
        opt(TopicId::ArmState),
        opt(TopicId::HandState),
        opt(TopicId::ExecutorStatus),
        opt(TopicId::RecorderStatus),
    ],
};

/// Teleop maps the operator's devices onto the robot: it starts from the arm's pose (the target
/// the executor sends, else the measured pose), so engaging the clutch never moves the robot,
/// and holds the hand where it is until finger input comes. Its buttons start, stop and label
/// episodes.
pub const TELEOP: Ports = Ports {
    publishes: &[req(TopicId::TeleopCommand), req(TopicId::EpisodeEvent)],
    subscribes: &[
        req(TopicId::ArmState),
        opt(TopicId::ArmTarget),
        opt(TopicId::HandState),
        opt(TopicId::HandTarget),
        // Whether an episode records: the episode button starts one or stops it.
        opt(TopicId::RecorderStatus),
        // The sim's time, for a script that plays on it.
        opt(TopicId::SimWorldState),
    ],
};

/// The orchestrator writes the executor's control (the live policy instance of a hot swap).
pub const ORCHESTRATOR: Ports = Ports {
    publishes: &[req(TopicId::ExecutorControl)],
    subscribes: &[opt(TopicId::PolicyChunk), opt(TopicId::ExecutorStatus)],
};

/// The ports every process of `role` has, whatever its backend.
pub const fn ports(role: Role) -> Ports {
    match role {
        Role::Sim => SIM,
        Role::Arm => ARM,
        Role::Hand => HAND,
        Role::Camera => CAMERA,
        Role::Policy => POLICY,
        Role::Executor => EXECUTOR,
        Role::Recorder => RECORDER,
        Role::Viewer => VIEWER,
        Role::Teleop => TELEOP,
        Role::Orchestrator => ORCHESTRATOR,
        Role::External => Ports::NONE,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_service_role_parses_back() {
        for r in Role::SERVICE_ROLES {
            assert_eq!(Role::parse(r.name()), Some(r));
        }
        assert_eq!(Role::parse("orchestrator"), None, "not a [[service]] role");
    }

    #[test]
    fn the_target_topics_are_commands_written_only_by_the_executor() {
        for t in [TopicId::ArmTarget, TopicId::HandTarget] {
            assert_eq!(t.kind(), TopicKind::Command);
            let writers: Vec<Role> = [
                Role::Sim,
                Role::Arm,
                Role::Hand,
                Role::Camera,
                Role::Policy,
                Role::Executor,
                Role::Recorder,
                Role::Viewer,
                Role::Teleop,
                Role::Orchestrator,
            ]
            .into_iter()
            .filter(|&r| ports(r).publishes.iter().any(|p| p.topic == t))
            .collect();
            assert_eq!(writers, [Role::Executor], "{}", t.name());
        }
    }
}
