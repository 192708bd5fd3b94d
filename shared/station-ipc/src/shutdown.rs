//! The one deliberate shutdown path of every process: SIGINT and SIGTERM set a flag, the
//! process's loop sees it, leaves, and drops its node (which removes it and its ports cleanly).
//!
//! The handler is installed without `SA_RESTART`, so a blocking sleep (`clock_nanosleep`, a
//! listener wait) returns early and the loop notices at once.
//!
//! iceoryx2 installs handlers of its own for SIGINT/SIGTERM the first time it zeroes a new
//! shared-memory segment (its `SignalHandler` singleton), which would silently replace ours.
//! Every port this crate opens therefore re-asserts our handler ([`reassert`]).

use nix::sys::signal::{SaFlags, SigAction, SigHandler, SigSet, Signal, sigaction};
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static REQUESTED: AtomicBool = AtomicBool::new(false);
static INSTALLED: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(signal: i32) {
    // Only async-signal-safe work here: two atomic stores.
    SIGNAL.store(signal, Ordering::SeqCst);
    REQUESTED.store(true, Ordering::SeqCst);
}

/// Installs the SIGINT/SIGTERM handler. Call once, first thing in `main`.
pub fn install() -> Result<(), nix::Error> {
    let action = SigAction::new(
        SigHandler::Handler(on_signal),
        SaFlags::empty(),
        SigSet::empty(),
    );
    for signal in [Signal::SIGINT, Signal::SIGTERM] {
        // SAFETY: the handler only stores to atomics, which is async-signal-safe.
        unsafe { sigaction(signal, &action) }?;
    }
    INSTALLED.store(true, Ordering::SeqCst);
    Ok(())
}

/// Puts our handler back if the process installed it and something (iceoryx2) replaced it.
/// Called after every port is opened; costs two `sigaction` calls, never in a loop.
pub fn reassert() {
    if INSTALLED.load(Ordering::SeqCst) {
        // The same installation succeeded before; it cannot fail now.
        let _ = install();
    }
}

/// True once SIGINT or SIGTERM arrived (or [`request`] was called).
pub fn requested() -> bool {
    REQUESTED.load(Ordering::Relaxed)
}

/// Asks the process's own loop to stop, as a signal would.
pub fn request() {
    REQUESTED.store(true, Ordering::SeqCst);
}

/// The signal that asked for shutdown, if one did.
pub fn signal() -> Option<Signal> {
    Signal::try_from(SIGNAL.load(Ordering::Relaxed)).ok()
}
