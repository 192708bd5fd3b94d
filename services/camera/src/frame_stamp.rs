//! When a V4L2 frame was taken, on our clock. The driver stamps each buffer and says in its flags
//! which clock it used: `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC` is CLOCK_MONOTONIC, the clock every
//! station stamp uses, so the buffer time is the frame's time as is; `UNKNOWN` (an old or odd
//! driver) and `COPY` (a time copied from elsewhere, as output devices do) are not comparable
//! with ours. Then, and for a monotonic stamp that cannot be this frame's (after we dequeued it,
//! or more than a second before), the frame gets the time we dequeued it, which is later than the
//! picture by the transfer, and the camera says so once. UVC stamps the start of the frame or its
//! end (`TSTAMP_SRC_SOE` / `TSTAMP_SRC_EOF`); either is closer to the exposure than the dequeue.

use core::fmt;

/// `V4L2_BUF_FLAG_TIMESTAMP_MASK` and its values (videodev2.h).
pub const TIMESTAMP_MASK: u32 = 0x0000_e000;
pub const TIMESTAMP_UNKNOWN: u32 = 0x0000_0000;
pub const TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
pub const TIMESTAMP_COPY: u32 = 0x0000_4000;

/// A monotonic buffer stamp older than this at dequeue is no stamp of this frame.
pub const MAX_STAMP_AGE_NS: u64 = 1_000_000_000;

/// The buffer's `timeval` in ns; `None` for a negative or out-of-range one.
pub fn timeval_ns(sec: i64, usec: i64) -> Option<u64> {
    if sec < 0 || !(0..1_000_000).contains(&usec) {
        return None;
    }
    (sec as u64)
        .checked_mul(1_000_000_000)?
        .checked_add(usec as u64 * 1_000)
}

/// Why a frame carries its dequeue time instead of the driver's stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampFallback {
    /// The flags name another clock than CLOCK_MONOTONIC.
    NotMonotonic { flags: u32 },
    /// A CLOCK_MONOTONIC stamp after the dequeue, or older than [`MAX_STAMP_AGE_NS`].
    Implausible { stamp_ns: u64, dequeued_ns: u64 },
}

impl fmt::Display for StampFallback {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            StampFallback::NotMonotonic { flags } => {
                let clock = match flags & TIMESTAMP_MASK {
                    TIMESTAMP_UNKNOWN => "unknown",
                    TIMESTAMP_COPY => "copied",
                    _ => "unnamed",
                };
                write!(
                    f,
                    "buffer stamps on an {clock} clock (flags {flags:#x}), not CLOCK_MONOTONIC: \
                     frames stamped at dequeue"
                )
            }
            StampFallback::Implausible {
                stamp_ns,
                dequeued_ns,
            } => write!(
                f,
                "buffer stamp {stamp_ns} ns is no capture time at dequeue {dequeued_ns} ns: \
                 frames stamped at dequeue"
            ),
        }
    }
}

/// Stamps frames and remembers the first fallback until it is reported.
#[derive(Debug, Default)]
pub struct FrameStamper {
    reported: bool,
    pending: Option<StampFallback>,
    fallbacks: u64,
}

impl FrameStamper {
    /// The frame's time in CLOCK_MONOTONIC ns from its buffer's `flags` and `timeval`, dequeued
    /// at `dequeued_ns`.
    pub fn exposure_ns(&mut self, flags: u32, sec: i64, usec: i64, dequeued_ns: u64) -> u64 {
        let fallback = if flags & TIMESTAMP_MASK != TIMESTAMP_MONOTONIC {
            StampFallback::NotMonotonic { flags }
        } else {
            match timeval_ns(sec, usec) {
                Some(stamp_ns)
                    if stamp_ns <= dequeued_ns && dequeued_ns - stamp_ns <= MAX_STAMP_AGE_NS =>
                {
                    return stamp_ns;
                }
                stamp => StampFallback::Implausible {
                    stamp_ns: stamp.unwrap_or(0),
                    dequeued_ns,
                },
            }
        };
        self.fallbacks += 1;
        if !self.reported && self.pending.is_none() {
            self.pending = Some(fallback);
        }
        dequeued_ns
    }

    /// The first fallback, once: the camera's status says it, then never again.
    pub fn take_notice(&mut self) -> Option<StampFallback> {
        let notice = self.pending.take()?;
        self.reported = true;
        Some(notice)
    }

    /// Frames stamped with their dequeue time so far.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DEQUEUED: u64 = 12_345_678_000;

    #[test]
    fn a_monotonic_stamp_is_the_frames_time() {
        let mut s = FrameStamper::default();
        // A UVC camera's flags: mapped, done, monotonic, start of exposure.
        let flags = 0x1 | 0x4 | TIMESTAMP_MONOTONIC | 0x1_0000;
        assert_eq!(s.exposure_ns(flags, 12, 300_000, DEQUEUED), 12_300_000_000);
        assert_eq!(s.take_notice(), None);
        assert_eq!(s.fallbacks(), 0);
    }

    #[test]
    fn another_clock_falls_back_to_the_dequeue_time_and_says_so_once() {
        let mut s = FrameStamper::default();
        for flags in [TIMESTAMP_UNKNOWN, TIMESTAMP_COPY | 0x5] {
            assert_eq!(s.exposure_ns(flags, 12, 300_000, DEQUEUED), DEQUEUED);
        }
        let notice = s.take_notice().expect("the first fallback is told");
        assert_eq!(notice, StampFallback::NotMonotonic { flags: 0 });
        assert!(notice.to_string().contains("unknown clock"), "{notice}");
        assert_eq!(
            s.exposure_ns(TIMESTAMP_COPY, 1, 0, DEQUEUED + 1),
            DEQUEUED + 1
        );
        assert_eq!(s.take_notice(), None, "told once");
        assert_eq!(s.fallbacks(), 3);
        let copied = StampFallback::NotMonotonic {
            flags: TIMESTAMP_COPY,
        };
        assert!(copied.to_string().contains("copied clock"));
    }

    #[test]
    fn a_monotonic_stamp_that_cannot_be_this_frames_falls_back() {
        let mut s = FrameStamper::default();
        // A zero stamp, one from the future, one two seconds old, a malformed one.
        assert_eq!(s.exposure_ns(TIMESTAMP_MONOTONIC, 0, 0, DEQUEUED), DEQUEUED);
        assert_eq!(
            s.exposure_ns(TIMESTAMP_MONOTONIC, 13, 0, DEQUEUED),
            DEQUEUED
        );
        assert_eq!(
            s.exposure_ns(TIMESTAMP_MONOTONIC, 10, 0, DEQUEUED),
            DEQUEUED
        );
        assert_eq!(
            s.exposure_ns(TIMESTAMP_MONOTONIC, 12, -5, DEQUEUED),
            DEQUEUED
        );
        assert!(matches!(
            s.take_notice(),
            Some(StampFallback::Implausible { stamp_ns: 0, .. })
        ));
        // Up to a second old is a frame that waited in the queue.
        assert_eq!(
            s.exposure_ns(TIMESTAMP_MONOTONIC, 11, 400_000, DEQUEUED),
            11_400_000_000
        );
    }

    #[test]
    fn timevals_convert_to_ns() {
        assert_eq!(timeval_ns(12, 345_678), Some(12_345_678_000));
        assert_eq!(timeval_ns(-1, 5), None);
        assert_eq!(timeval_ns(1, 1_000_000), None);
        assert_eq!(timeval_ns(i64::MAX, 0), None);
    }
}
