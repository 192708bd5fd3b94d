//! Every message type and every service name of the station, in one place.
//!
//! Messages are `#[repr(C)]` plain data with an explicit iceoryx2 type name, so a process built
//! from another commit either agrees on the layout or is refused with `IncompatibleTypes`. Every
//! service name ends in a version: change a type, bump its version.
//!
//! Times are `CLOCK_MONOTONIC` nanoseconds of when the data was true (`stamp_ns`, `exposure_ns`);
//! every message carries a sequence number so readers can count what they missed.

#[macro_use]
mod wire_enum;
mod fixed_str;
mod messages;
pub mod roles;
mod topics;

pub use fixed_str::FixedStr;
pub use messages::*;
pub use topics::*;

/// Reads the monotonic clock the whole station stamps its messages with.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes into the timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
