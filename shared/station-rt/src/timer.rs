use nix::sys::time::TimeSpec;
use nix::time::{ClockId, ClockNanosleepFlags, clock_gettime, clock_nanosleep};
use std::time::Duration;

pub fn monotonic_ns() -> u64 {
    // CLOCK_MONOTONIC always exists on Linux; a failure would mean a broken libc.
    let ts = clock_gettime(ClockId::CLOCK_MONOTONIC).expect("CLOCK_MONOTONIC is readable");
    ts.tv_sec() as u64 * 1_000_000_000 + ts.tv_nsec() as u64
}

/// Sleeps until an absolute CLOCK_MONOTONIC time. Returns false if a signal interrupted the
/// sleep, so the caller can look at its shutdown flag.
pub fn sleep_until_ns(deadline_ns: u64) -> bool {
    let ts = TimeSpec::new(
        (deadline_ns / 1_000_000_000) as i64,
        (deadline_ns % 1_000_000_000) as i64,
    );
    match clock_nanosleep(
        ClockId::CLOCK_MONOTONIC,
        ClockNanosleepFlags::TIMER_ABSTIME,
        &ts,
    ) {
        Ok(_) => true,
        Err(nix::Error::EINTR) => false,
        // Other errors (EINVAL) cannot happen with a valid absolute time; retrying would spin.
        Err(_) => true,
    }
}

/// One wake-up of a [`PeriodicTimer`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// The deadline this wake-up was for.
    pub deadline_ns: u64,
    /// How late the wake-up came (period error).
    pub lateness_ns: u64,
    /// Deadlines skipped because the loop fell behind by whole periods.
    pub skipped: u64,
    /// A signal cut the sleep short: the deadline has not been reached.
    pub interrupted: bool,
}

/// An absolute-deadline periodic timer: deadlines are `start + k * period`, so lateness never
/// accumulates into drift. When the loop falls behind by a whole period it skips the missed
/// deadlines (and counts them) rather than firing a burst.
#[derive(Debug, Clone)]
pub struct PeriodicTimer {
    period_ns: u64,
    next_ns: u64,
}

impl PeriodicTimer {
    /// The first deadline is one period from now.
    pub fn new(period: Duration) -> Self {
        Self::starting_at(period, monotonic_ns() + period.as_nanos() as u64)
    }

    pub fn starting_at(period: Duration, first_deadline_ns: u64) -> Self {
        let period_ns = (period.as_nanos() as u64).max(1);
        Self {
            period_ns,
            next_ns: first_deadline_ns,
        }
    }

    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    pub fn next_deadline_ns(&self) -> u64 {
        self.next_ns
    }

    pub fn wait(&mut self) -> Tick {
        let deadline_ns = self.next_ns;
        if !sleep_until_ns(deadline_ns) {
            return Tick {
                deadline_ns,
                lateness_ns: 0,
                skipped: 0,
                interrupted: true,
            };
        }
        let now = monotonic_ns();
        let lateness_ns = now.saturating_sub(deadline_ns);
        let skipped = lateness_ns / self.period_ns;
        self.next_ns = deadline_ns + (skipped + 1) * self.period_ns;
        Tick {
            deadline_ns,
            lateness_ns,
            skipped,
            interrupted: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deadlines_are_absolute_and_do_not_drift() {
        let period = Duration::from_millis(2);
        let start = monotonic_ns() + 1_000_000;
        let mut timer = PeriodicTimer::starting_at(period, start);
        // Periods skipped before the last wake-up: a tick's own `skipped` moves the deadlines
        // after it, not its own `deadline_ns`, so the last tick's count is not in the sum.
        let mut skipped = 0;
        let mut last = 0;
        for i in 0..20 {
            let tick = timer.wait();
            assert!(!tick.interrupted);
            assert!(
                monotonic_ns() >= tick.deadline_ns,
                "woke before its deadline"
            );
            assert_eq!(
                (tick.deadline_ns - start) % 2_000_000,
                0,
                "deadline off the grid"
            );
            if i < 19 {
                skipped += tick.skipped;
            }
            last = tick.deadline_ns;
        }
        // Twenty wake-ups plus whatever was skipped before the last land exactly on the grid.
        assert_eq!(last, start + (19 + skipped) * 2_000_000);
    }

    #[test]
    fn a_late_loop_skips_instead_of_bursting() {
        let period = Duration::from_millis(1);
        let mut timer = PeriodicTimer::starting_at(period, monotonic_ns());
        std::thread::sleep(Duration::from_millis(5));
        let tick = timer.wait();
        assert!(tick.skipped >= 4, "skipped {}", tick.skipped);
        assert!(timer.next_deadline_ns() > monotonic_ns());
    }
}
