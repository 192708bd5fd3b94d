//! Service names and their sizing. A topic's name, payload type and shared-memory settings are one
//! value, so a reader and a writer cannot disagree on any of them.

use crate::messages::*;
use core::marker::PhantomData;

/// The fixed topic names, for tables that cannot call the constructors below (the role table
/// of [`crate::roles`]).
pub mod names {
    pub const ARM_STATE: &str = "arm/state/v1";
    pub const ARM_TARGET: &str = "arm/target/v1";
    pub const ARM_REQUEST: &str = "arm/request/v1";
    pub const HAND_STATE: &str = "hand/state/v1";
    pub const HAND_TARGET: &str = "hand/target/v1";
    pub const TELEOP_COMMAND: &str = "teleop/command/v2";
    pub const POLICY_REQUEST: &str = "policy/request/v2";
    pub const POLICY_CHUNK: &str = "policy/chunk/v2";
    pub const EXECUTOR_CONTROL: &str = "executor/control/v1";
    pub const EXECUTOR_STATUS: &str = "executor/status/v2";
    pub const EXECUTOR_REQUEST: &str = "executor/request/v1";
    pub const EPISODE_EVENT: &str = "episode/event/v2";
    pub const RECORDER_STATUS: &str = "recorder/status/v1";
    pub const SIM_ARM_STATE: &str = "sim/arm/state/v1";
    pub const SIM_ARM_COMMAND: &str = "sim/arm/command/v1";
    pub const SIM_HAND_STATE: &str = "sim/hand/state/v1";
    pub const SIM_HAND_COMMAND: &str = "sim/hand/command/v1";
    pub const SIM_WORLD_STATE: &str = "sim/world/state/v2";
    pub const SIM_TASK_OUTCOME: &str = "sim/task/outcome/v1";
}

/// How a topic's shared memory is sized. The publisher's data segment holds about
/// `max_subscribers * buffer + history + max_loaned` samples, so these numbers are the memory bill.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Samples each subscriber queues; the oldest is overwritten when full (safe overflow).
    pub buffer: usize,
    pub max_subscribers: usize,
    /// Two lets a replacement process open the topic while its dead predecessor is cleaned up,
    /// and lets a hot-swapped policy publish beside the old one.
    pub max_publishers: usize,
}

/// A typed topic: `T` is the payload (`[u8]` for frames), `H` the user header.
#[derive(Debug)]
pub struct Topic<T: ?Sized, H = ()> {
    name: String,
    qos: Qos,
    /// The queue a reader that must not lose samples asks for (the recorder): up to this many,
    /// beyond `qos.buffer`, which every other reader gets.
    deep_buffer: usize,
    _types: PhantomData<fn(&T, H)>,
}

impl<T: ?Sized, H> Clone for Topic<T, H> {
    fn clone(&self) -> Self {
        Self {
            name: self.name.clone(),
            qos: self.qos,
            deep_buffer: self.deep_buffer,
            _types: PhantomData,
        }
    }
}

impl<T: ?Sized, H> Topic<T, H> {
    pub fn new(name: String, qos: Qos) -> Self {
        Self {
            name,
            deep_buffer: qos.buffer,
            qos,
            _types: PhantomData,
        }
    }

    /// This topic with a deeper queue for the readers that ask for one ([`Self::deep_buffer`]);
    /// the shared memory is sized for it.
    pub fn with_deep_buffer(mut self, samples: usize) -> Self {
        self.deep_buffer = samples.max(self.qos.buffer);
        self
    }

    pub fn deep_buffer(&self) -> usize {
        self.deep_buffer
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn qos(&self) -> Qos {
        self.qos
    }

    /// The event service a reader sleeps on, paired with this topic.
    pub fn event_name(&self) -> String {
        format!("{}/event", self.name)
    }
}

/// The recorder's queue of camera frames: about half a second at 15 Hz, a quarter at 30 Hz, so a
/// recorder starved of CPU for that long (a loaded 2-core machine, a VM's stall) loses no frame.
/// The readers that want the newest frame keep the topic's queue of 2. iceoryx2 reserves the
/// deep queue for every reader slot: three 640x480 cameras of 4 readers hold about 115 MiB at 8
/// (the station's shared-memory budget is 128 MiB, `tests/station_up.rs`), 196 MiB at 16.
pub const CAMERA_RECORDER_QUEUE: usize = 8;

/// Frames of one camera: `[u8]` pixels behind a [`CameraFrameHeader`].
/// `max_readers` comes from the station file; one more slot is kept for the topic monitor.
/// Shared memory holds about `(max_readers + 1) * (CAMERA_RECORDER_QUEUE + 2)` frames a camera.
pub fn camera_frame(camera: &str, max_readers: usize) -> Topic<[u8], CameraFrameHeader> {
    Topic::new(
        format!("camera/{camera}/frame/v1"),
        Qos {
            history: 1,
            buffer: 2,
            max_subscribers: max_readers + 1,
            max_publishers: 2,
        },
    )
    .with_deep_buffer(CAMERA_RECORDER_QUEUE)
}

/// The heartbeat of one service.
pub fn heartbeat(service: &str) -> Topic<Heartbeat> {
    Topic::new(
        format!("health/{service}/v2"),
        Qos {
            history: 1,
            buffer: 4,
            max_subscribers: 4,
            max_publishers: 2,
        },
    )
}

/// The orchestrator's table of the station. One publisher: a second orchestrator on the same
/// station cannot start.
pub fn orchestrator_status() -> Topic<OrchestratorStatus> {
    Topic::new(
        "orchestrator/status/v5".to_string(),
        Qos {
            history: 1,
            buffer: 2,
            max_subscribers: 8,
            max_publishers: 1,
        },
    )
}

/// Swap requests to the running orchestrator. No history: a request is meant for the orchestrator
/// running when it is sent, never for a later one. A few clients may ask at once (all but one are
/// refused).
pub fn swap_request() -> Topic<SwapRequest> {
    Topic::new(
        "orchestrator/swap/request/v1".to_string(),
        Qos {
            history: 0,
            buffer: 8,
            max_subscribers: 2,
            max_publishers: 4,
        },
    )
}

/// The orchestrator's answers to swap requests, one line at a time, each tagged with its request.
/// The buffer holds a whole swap's lines for a client that polls slowly.
pub fn swap_progress() -> Topic<SwapProgress> {
    Topic::new(
        "orchestrator/swap/progress/v2".to_string(),
        Qos {
            history: 0,
            buffer: 64,
            max_subscribers: 8,
            max_publishers: 1,
        },
    )
}

const STATE_QOS: Qos = Qos {
    history: 1,
    buffer: 16,
    max_subscribers: 8,
    max_publishers: 2,
};
/// A command topic has exactly one writer ([`crate::roles::TopicKind::Command`]): a second
/// process that opens it as a publisher is refused by the transport, so two writers can never
/// fight over what the robot is told. A restarted writer gets the port once its dead
/// predecessor's node is cleaned up (the orchestrator does that before each restart).
const COMMAND_QOS: Qos = Qos {
    history: 1,
    buffer: 8,
    max_subscribers: 8,
    max_publishers: 1,
};
/// Two writers: a restarted writer opens the topic while its dead predecessor's port lingers.
const TWO_WRITER_QOS: Qos = Qos {
    history: 1,
    buffer: 8,
    max_subscribers: 8,
    max_publishers: 2,
};

/// The recorder's queue of a 1 kHz state: a second, so a stalled recorder (a VM that takes its CPU
/// away, a 2-core machine running the sim, the policy and a build) loses nothing shorter; its
/// cameras' queue ([`CAMERA_RECORDER_QUEUE`]) holds half of that at 15 Hz.
const DEEP_1KHZ: usize = 1024;
/// The same second of a topic of up to 100 Hz (teleop commands, the sim's world state).
const DEEP_100HZ: usize = 128;
/// The same second of a topic of up to 30 Hz (targets, the sim's outcome).
const DEEP_30HZ: usize = 32;

pub fn arm_state() -> Topic<ArmState> {
    Topic::new(names::ARM_STATE.into(), STATE_QOS).with_deep_buffer(DEEP_1KHZ)
}

pub fn arm_target() -> Topic<ArmTarget> {
    Topic::new(names::ARM_TARGET.into(), COMMAND_QOS).with_deep_buffer(DEEP_30HZ)
}

/// Commands by hand to the arm controller (`station-cmd arm-recover`): any few clients, no
/// history (a request is for the controller running when it is sent; the client resends).
pub fn arm_request() -> Topic<ArmRequest> {
    Topic::new(
        names::ARM_REQUEST.into(),
        Qos {
            history: 0,
            buffer: 8,
            max_subscribers: 4,
            max_publishers: 4,
        },
    )
}

pub fn hand_state() -> Topic<HandState> {
    Topic::new(names::HAND_STATE.into(), STATE_QOS).with_deep_buffer(DEEP_1KHZ)
}

pub fn hand_target() -> Topic<HandTarget> {
    Topic::new(names::HAND_TARGET.into(), COMMAND_QOS).with_deep_buffer(DEEP_30HZ)
}

pub fn teleop_command() -> Topic<TeleopCommand> {
    // Up to 90 Hz (a Vision Pro's stream).
    Topic::new(names::TELEOP_COMMAND.into(), TWO_WRITER_QOS).with_deep_buffer(DEEP_100HZ)
}

/// Two policy instances publish chunks during a swap; a killed one's port lingers until cleanup.
const POLICY_CHUNK_QOS: Qos = Qos {
    history: 1,
    buffer: 8,
    max_subscribers: 8,
    max_publishers: 4,
};

pub fn policy_request() -> Topic<PolicyRequest> {
    Topic::new(names::POLICY_REQUEST.into(), TWO_WRITER_QOS)
}

pub fn policy_chunk() -> Topic<ActionChunk> {
    Topic::new(names::POLICY_CHUNK.into(), POLICY_CHUNK_QOS)
}

/// Mode and live policy instance for the executor; history 1 so a restarted executor gets it.
pub fn executor_control() -> Topic<ExecutorControl> {
    Topic::new(names::EXECUTOR_CONTROL.into(), COMMAND_QOS)
}

pub fn executor_status() -> Topic<ExecutorStatus> {
    Topic::new(names::EXECUTOR_STATUS.into(), STATE_QOS)
}

/// Commands by hand to the executor (`station-cmd`): any few clients, no history (a request is
/// for the executor running when it is sent; the client resends until it is answered).
pub fn executor_request() -> Topic<ExecutorRequest> {
    Topic::new(
        names::EXECUTOR_REQUEST.into(),
        Qos {
            history: 0,
            buffer: 8,
            max_subscribers: 4,
            max_publishers: 4,
        },
    )
}

pub fn episode_event() -> Topic<EpisodeEvent> {
    Topic::new(
        names::EPISODE_EVENT.into(),
        Qos {
            history: 0,
            buffer: 32,
            max_subscribers: 8,
            max_publishers: 4,
        },
    )
}

pub fn recorder_status() -> Topic<RecorderStatus> {
    Topic::new(names::RECORDER_STATUS.into(), STATE_QOS)
}

/// The simulated (or real) arm's hardware side: state out, torques in, at 1 kHz. A deep buffer
/// lets a lock-step reader never miss a tick.
const HARDWARE_QOS: Qos = Qos {
    history: 1,
    buffer: 32,
    max_subscribers: 4,
    max_publishers: 2,
};

pub fn sim_arm_state() -> Topic<ArmHardwareState> {
    Topic::new(names::SIM_ARM_STATE.into(), HARDWARE_QOS)
}

pub fn sim_arm_command() -> Topic<ArmTorqueCommand> {
    Topic::new(names::SIM_ARM_COMMAND.into(), HARDWARE_QOS)
}

pub fn sim_hand_state() -> Topic<HandHardwareState> {
    Topic::new(names::SIM_HAND_STATE.into(), HARDWARE_QOS)
}

pub fn sim_hand_command() -> Topic<HandActuatorCommand> {
    Topic::new(names::SIM_HAND_COMMAND.into(), HARDWARE_QOS)
}

/// The simulated world's pose for renderers (sim cameras): about 100 Hz, newest wins.
pub fn sim_world_state() -> Topic<SimWorldState> {
    Topic::new(
        names::SIM_WORLD_STATE.into(),
        Qos {
            history: 1,
            buffer: 2,
            max_subscribers: 8,
            max_publishers: 2,
        },
    )
    // The recorder keeps every one (the objects' true poses).
    .with_deep_buffer(DEEP_100HZ)
}

/// The sim's judgement of its task (success, failure mode): 10 Hz, newest wins.
pub fn sim_task_outcome() -> Topic<SimTaskOutcome> {
    Topic::new(
        names::SIM_TASK_OUTCOME.into(),
        Qos {
            history: 1,
            buffer: 2,
            max_subscribers: 8,
            max_publishers: 2,
        },
    )
    .with_deep_buffer(DEEP_30HZ)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_name_is_versioned() {
        let names = [
            camera_frame("wrist_top", 4).name().to_string(),
            heartbeat("camera_wrist_top").name().to_string(),
            orchestrator_status().name().to_string(),
            swap_request().name().to_string(),
            swap_progress().name().to_string(),
            arm_state().name().to_string(),
            arm_target().name().to_string(),
            arm_request().name().to_string(),
            hand_state().name().to_string(),
            hand_target().name().to_string(),
            teleop_command().name().to_string(),
            policy_request().name().to_string(),
            policy_chunk().name().to_string(),
            executor_control().name().to_string(),
            executor_status().name().to_string(),
            executor_request().name().to_string(),
            episode_event().name().to_string(),
            recorder_status().name().to_string(),
            sim_arm_state().name().to_string(),
            sim_arm_command().name().to_string(),
            sim_hand_state().name().to_string(),
            sim_hand_command().name().to_string(),
            sim_world_state().name().to_string(),
        ];
        for n in names {
            assert!(
                n.rsplit('/').next().unwrap().starts_with('v'),
                "{n} has no version"
            );
        }
    }
}
