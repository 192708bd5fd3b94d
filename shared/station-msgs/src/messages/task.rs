//! The task plane: how the simulated episode is going, as the sim measures it (the paper's
//! success criteria and failure taxonomy), for the recorder's metadata and evaluation tools.

use super::*;

wire_enum! {
    /// Where the episode's task stands now.
    pub enum TaskVerdict {
        /// The task's success criterion holds now (it may still be undone).
        Succeeded = 1 => "succeeded",
        /// Not (yet) a success: `failure` says what the episode is, were it to end now.
        NotYet = 2 => "not_yet",
        /// The scene has no task the sim can judge (`arm`, `table`).
        NoTask = 3 => "no_task",
    }
}

wire_enum! {
    /// What an episode that is not a success failed at: the paper's taxonomy (codes as
    /// [`StagedFailure`]) and three kinds of our own the sim can also tell apart.
    pub enum TaskFailure {
        None = 0 => "none",
        /// Lifted, then lost on the way (dropped outside the target).
        UnstableGrasp = 1 => "unstable_grasp",
        /// Never lifted off its start.
        NoGrasp = 2 => "no_grasp",
        /// Carried to the target and let go there, but not inside it (on a wall or rim, beside
        /// the slot).
        Misalignment = 3 => "misalignment",
        /// Inside the target, but it hit the target faster than a gentle placement (ours: the
        /// paper says "placed gently" and gives no speed).
        RoughPlacement = 4 => "rough_placement",
        /// Carried over the target and still held: never let go.
        NotReleased = 5 => "not_released",
        /// In the slot but not pushed home (battery: resting on the slot's latches; the final
        /// push is missing).
        NotSeated = 6 => "not_seated",
    }
}

/// `sim/task/outcome/v1`: the sim's judgement of its task, at 10 Hz. `seq` is the sim step.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend, serde::Serialize)]
#[type_name("station.SimTaskOutcome.v1")]
pub struct SimTaskOutcome {
    pub seq: u64,
    pub stamp_ns: u64,
    /// The seed the world was reset with.
    pub seed: u64,
    /// The scene's name (`bread`).
    pub scene: FixedStr<32>,
    /// A [`TaskVerdict`] code.
    pub verdict: u32,
    /// A [`TaskFailure`] code: what the episode is if it ends now and is no success.
    pub failure: u32,
    /// The task object's position (the loaf, the bottle being sorted, the battery), world frame.
    pub object_pos_m: [f64; 3],
    /// Highest the object has been above its start height so far.
    pub max_lift_m: f64,
    /// Fastest the object was moving when it first touched the target (0: it has not).
    pub impact_speed_m_s: f64,
    /// 1 while the object is inside the target.
    pub in_target: u32,
    /// 1 while the robot's hand touches the object.
    pub in_hand: u32,
}
stamped!(SimTaskOutcome);

impl SimTaskOutcome {
    /// The sim publishes it every this many steps (10 Hz).
    pub const EVERY_STEPS: u64 = 100;
}
