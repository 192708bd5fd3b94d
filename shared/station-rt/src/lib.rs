//! Real-time helpers for the fixed-rate loops of the station.
//!
//! Set-up (`apply`) may allocate and make syscalls; everything used inside a loop
//! (`PeriodicTimer::wait`, `LatencyHistogram::record`) allocates nothing and makes no syscall but
//! `clock_nanosleep` / `clock_gettime`.

mod histogram;
mod setup;
mod timer;

pub use histogram::LatencyHistogram;
pub use setup::{
    CPU_DMA_LATENCY, CpuLatencyGuard, Kernel, RtError, RtKernel, RtReport, RtRequiredError,
    RtSettings, apply, apply_with, hold_cpu_wakeup_latency, lock_memory, set_cpu_affinity,
    set_fifo_priority,
};
pub use timer::{PeriodicTimer, Tick, monotonic_ns, sleep_until_ns};
