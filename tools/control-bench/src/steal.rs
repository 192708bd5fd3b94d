//! Steal time: how long the hypervisor ran something else while our virtual CPUs were ready.
//!
//! A thread samples each CPU's steal counter (`/proc/stat`, in clock ticks) every few
//! milliseconds during a phase. Afterwards each deadline miss is checked against those samples:
//! a miss whose window saw steal grow on a CPU was, at least in part, the hypervisor's. The share
//! of all sampling intervals that saw steal is the base rate to compare with: if misses saw steal
//! far more often than a random interval does, the stalls come from the host, not from our code.

use procfs::prelude::*;
use serde::Serialize;
use station_msgs::monotonic_ns;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

const SAMPLE_EVERY: Duration = Duration::from_millis(5);

/// Steal is booked in whole ticks at the next timer tick, so a stall shows in a sample up to a
/// tick (10 ms at USER_HZ 100) after it ended; a miss's window is widened by this much each side.
const BOOKING_SLACK_NS: u64 = 20_000_000;

/// One reading: when, and each CPU's steal counter in ticks.
struct Sample {
    at_ns: u64,
    steal_ticks: Vec<u64>,
}

pub struct StealSampler {
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Vec<Sample>>,
}

/// What the samples say about a phase.
#[derive(Serialize, Default, Clone, Debug, PartialEq)]
pub struct StealReport {
    /// False where the kernel reports no steal counter (bare metal, or an old kernel).
    pub available: bool,
    /// Steal per CPU as a percentage of the phase's wall time.
    pub steal_pct_per_cpu: Vec<f64>,
    /// Deadline misses whose window saw the steal counter of any CPU grow.
    pub misses_with_steal: u64,
    pub misses: u64,
    /// Share of all sampling intervals that saw steal grow: the base rate.
    pub intervals_with_steal_pct: f64,
}

fn read_steal() -> Option<Vec<u64>> {
    let stats = procfs::KernelStats::current().ok()?;
    stats.cpu_time.iter().map(|c| c.steal).collect()
}

impl StealSampler {
    pub fn start() -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut samples = Vec::new();
            while !flag.load(Ordering::Relaxed) {
                match read_steal() {
                    Some(steal_ticks) => samples.push(Sample {
                        at_ns: monotonic_ns(),
                        steal_ticks,
                    }),
                    None => break,
                }
                std::thread::sleep(SAMPLE_EVERY);
            }
            samples
        });
        Self { stop, thread }
    }

    /// Stops sampling and judges `misses`, each given as (arrival ns, gap ns) of the late state.
    pub fn finish(self, misses: &[(u64, u64)]) -> StealReport {
        self.stop.store(true, Ordering::Relaxed);
        let samples = self.thread.join().unwrap_or_default();
        judge(&samples, misses, procfs::ticks_per_second())
    }
}

fn grew(a: &Sample, b: &Sample) -> bool {
    a.steal_ticks.iter().zip(&b.steal_ticks).any(|(x, y)| y > x)
}

fn judge(samples: &[Sample], misses: &[(u64, u64)], ticks_per_s: u64) -> StealReport {
    let (Some(first), Some(last)) = (samples.first(), samples.last()) else {
        return StealReport {
            misses: misses.len() as u64,
            ..Default::default()
        };
    };
    let wall_s = (last.at_ns.saturating_sub(first.at_ns)) as f64 / 1e9;
    let steal_pct_per_cpu = first
        .steal_ticks
        .iter()
        .zip(&last.steal_ticks)
        .map(|(a, b)| {
            let stolen_s = b.saturating_sub(*a) as f64 / ticks_per_s.max(1) as f64;
            if wall_s > 0.0 {
                100.0 * stolen_s / wall_s
            } else {
                0.0
            }
        })
        .collect();
    let stolen_intervals = samples.windows(2).filter(|w| grew(&w[0], &w[1])).count();
    let misses_with_steal = misses
        .iter()
        .filter(|(arrival, gap)| {
            let from = arrival.saturating_sub(*gap + BOOKING_SLACK_NS);
            let to = arrival + BOOKING_SLACK_NS;
            samples
                .windows(2)
                .any(|w| w[1].at_ns >= from && w[0].at_ns <= to && grew(&w[0], &w[1]))
        })
        .count() as u64;
    StealReport {
        available: true,
        steal_pct_per_cpu,
        misses_with_steal,
        misses: misses.len() as u64,
        intervals_with_steal_pct: 100.0 * stolen_intervals as f64
            / (samples.len().saturating_sub(1)).max(1) as f64,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(at_ms: u64, steal: [u64; 2]) -> Sample {
        Sample {
            at_ns: at_ms * 1_000_000,
            steal_ticks: steal.to_vec(),
        }
    }

    #[test]
    fn a_miss_is_blamed_on_steal_only_when_its_window_saw_steal() {
        // 1 s of samples every 5 ms; CPU 1 loses 2 ticks (20 ms at 100 Hz) around t = 500 ms.
        let samples: Vec<Sample> = (0..=200)
            .map(|i| {
                let t = i * 5;
                s(t, [0, if t >= 505 { 2 } else { 0 }])
            })
            .collect();
        let misses = [(510_000_000, 21_000_000), (900_000_000, 3_000_000)];
        let r = judge(&samples, &misses, 100);
        assert!(r.available);
        assert_eq!(r.misses, 2);
        assert_eq!(r.misses_with_steal, 1, "only the miss at 510 ms saw steal");
        assert_eq!(r.steal_pct_per_cpu, vec![0.0, 2.0]);
        assert!((r.intervals_with_steal_pct - 0.5).abs() < 1e-9);
    }

    #[test]
    fn this_kernel_is_sampled() {
        // Where /proc/stat has a steal column (Linux >= 2.6.11) the sampler reads it.
        if let Some(steal) = read_steal() {
            assert!(!steal.is_empty(), "a steal counter per CPU");
        }
    }
}
