//! The fixed-layout messages, one module per plane (hardware, robot, policy, executor,
//! supervision). Units live in field names where they are not SI; poses name their frames
//! (`ee_in_base`).

use crate::FixedStr;
use iceoryx2::prelude::ZeroCopySend;

/// Sequence number and sample time, present in every message so generic tools (the topic
/// monitor, the recorder) can rate, age and gap-check any stream without knowing its type.
pub trait Stamped {
    fn seq(&self) -> u64;
    /// CLOCK_MONOTONIC ns of when the data was true.
    fn stamp_ns(&self) -> u64;
}

macro_rules! stamped {
    ($($t:ty),* $(,)?) => {$(
        impl Stamped for $t {
            fn seq(&self) -> u64 { self.seq }
            fn stamp_ns(&self) -> u64 { self.stamp_ns }
        }
    )*};
}

mod executor;
mod hardware;
mod policy;
mod recording;
mod robot;
mod supervision;
mod task;

pub use executor::*;
pub use hardware::*;
pub use policy::*;
pub use recording::*;
pub use robot::*;
pub use supervision::*;
pub use task::*;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_round_trip() {
        for f in [PixelFormat::Rgb8, PixelFormat::Bgr8, PixelFormat::Gray8] {
            assert_eq!(PixelFormat::from_code(f.code()), Some(f));
        }
        assert_eq!(PixelFormat::from_code(0), None);
        for c in 0..8 {
            assert_eq!(SupervisedState::from_code(c).map(|s| s as u32), Some(c));
        }
        for c in 0..6 {
            assert_eq!(ServiceState::from_code(c).map(|s| s as u32), Some(c));
        }
        assert_eq!(ServiceState::from_code(9), None);
        for c in 0..5 {
            assert_eq!(SwapPhase::from_code(c).map(|s| s as u32), Some(c));
        }
        for c in 0..3 {
            assert_eq!(SwapOutcome::from_code(c).map(|s| s as u32), Some(c));
        }
    }

    #[test]
    fn frame_bytes_uses_stride() {
        let h = CameraFrameHeader {
            width: 640,
            height: 480,
            stride: 1920,
            ..Default::default()
        };
        assert_eq!(h.frame_bytes(), 640 * 480 * 3);
    }
}
