//! The operator as the devices report them: every input source (SpaceMouse, glove, Vision Pro,
//! a scripted operator) folds what it received into one [`OperatorInput`], which the teleop core
//! maps onto the robot. A source never blocks: `poll` reads what has arrived and returns.

use nalgebra::Isometry3;
use station_msgs::{HAND_ACTUATED, TeleopSource};

/// MANO order: wrist 0, thumb 1-4, index 5-8, middle 9-12, ring 13-16, little 17-20.
pub const KEYPOINTS: usize = 21;
pub type Keypoints = [[f64; 3]; KEYPOINTS];

/// What drives the wrist.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WristSample {
    /// A rate device's deflection, in raw units (a SpaceMouse): velocity, not position.
    Rate {
        translation: [i32; 3],
        rotation: [i32; 3],
    },
    /// A tracked wrist in the operator's frame: while clutched, its motion is followed.
    Pose(Isometry3<f64>),
    /// Where the end effector should be, in the robot's base frame (a scripted operator that
    /// plans in the robot's frame): followed while clutched, speed limited.
    Target(Isometry3<f64>),
}

/// What drives the fingers.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum FingerSample {
    /// Hand keypoints in the hand's root frame (MANO order, metres), to be retargeted.
    Keypoints(Keypoints),
    /// The 16 actuated joints directly (`HAND_ACTUATED_NAMES` order).
    Joints([f64; HAND_ACTUATED]),
}

/// A sample and when it was received (monotonic ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received<T> {
    pub value: T,
    pub received_ns: u64,
    pub source: TeleopSource,
}

/// Everything the devices said, newest first.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OperatorInput {
    pub wrist: Option<Received<WristSample>>,
    pub fingers: Option<Received<FingerSample>>,
    /// Buttons held now, one bit each, from every device that has buttons.
    pub buttons: u32,
    /// A scripted operator says directly whether it is clutched (devices use a button).
    pub clutch: Option<bool>,
}

impl OperatorInput {
    /// Forgets what the devices said (a source that lost its device calls it for its part).
    pub fn clear_wrist(&mut self) {
        self.wrist = None;
    }
}

/// One input device (or stream) of the operator.
pub trait InputSource {
    /// The name errors and logs use (`spacemouse`, `glove`, ...).
    fn name(&self) -> &'static str;

    /// Reads what has arrived since the last call, without blocking, into `input`. An error is
    /// a problem of the device or its link (disconnected, a malformed message): the service
    /// reports it and holds; the source tries to recover on later polls by itself.
    fn poll(&mut self, now_ns: u64, input: &mut OperatorInput) -> Result<(), SourceError>;

    /// The simulated world's time (ns since its reset), before each poll, for a source that
    /// plays on the sim's clock; the others ignore it.
    fn sim_time(&mut self, _sim_ns: u64) {}
}

#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    #[error("{source_name}: {message}")]
    Device {
        source_name: &'static str,
        message: String,
    },
    #[error("{source_name}: {message}")]
    Malformed {
        source_name: &'static str,
        message: String,
    },
}

/// True when every keypoint is a finite number.
pub fn keypoints_finite(k: &Keypoints) -> bool {
    k.iter().flatten().all(|x| x.is_finite())
}
