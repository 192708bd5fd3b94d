//! `stall-probe`: how long this machine takes a CPU away from a thread that only reads the
//! clock. One thread per CPU, pinned and at SCHED_FIFO, spins on CLOCK_MONOTONIC (vDSO: no
//! syscall) and records every gap between two reads above a threshold. Nothing of the station
//! runs, so a gap is the machine's: an interrupt, a kernel thread above the probe's priority, or
//! (in a VM) the host descheduling the virtual CPU. Its figures are the floor under control-bench:
//! a 1 kHz loop cannot miss less than the machine stalls.
//!
//! Each thread spins 900 ms of every second and sleeps the rest, so the kernel's real-time
//! throttling (950 ms of every 1000 ms by default) never steps in; gaps across that sleep are not
//! counted.
//!
//! `stall-probe --seconds 60` (run as root for SCHED_FIFO; it warns and goes on without).

use clap::Parser;
use station_rt::{monotonic_ns, set_cpu_affinity, set_fifo_priority};
use std::time::Duration;

#[derive(Parser)]
#[command(
    name = "stall-probe",
    about = "Gaps a spinning SCHED_FIFO thread sees on each CPU"
)]
struct Args {
    /// Seconds to probe.
    #[arg(long, default_value_t = 60)]
    seconds: u64,
    /// Gaps above this many microseconds are recorded.
    #[arg(long, default_value_t = 100)]
    threshold_us: u64,
    /// SCHED_FIFO priority of the probe threads (0 = normal scheduling).
    #[arg(long, default_value_t = 80)]
    rt_priority: u8,
}

const SPIN_NS: u64 = 900_000_000;
const REST: Duration = Duration::from_millis(100);

/// Gaps (ns) seen on one CPU.
fn probe_cpu(cpu: usize, args: &Args) -> Vec<u64> {
    if let Err(e) = set_cpu_affinity(&[cpu]) {
        eprintln!("stall-probe: CPU {cpu}: {e}");
        return Vec::new();
    }
    if args.rt_priority > 0
        && let Err(e) = set_fifo_priority(args.rt_priority)
    {
        eprintln!("stall-probe: CPU {cpu}: {e}; probing at normal priority");
    }
    let threshold_ns = args.threshold_us * 1000;
    // Reserved up front: the probe must not allocate while it spins.
    let mut gaps = Vec::with_capacity(1 << 20);
    let end_ns = monotonic_ns() + args.seconds * 1_000_000_000;
    while monotonic_ns() < end_ns {
        let stint_end = (monotonic_ns() + SPIN_NS).min(end_ns);
        let mut last = monotonic_ns();
        while last < stint_end {
            let now = monotonic_ns();
            let gap = now - last;
            if gap > threshold_ns && gaps.len() < gaps.capacity() {
                gaps.push(gap);
            }
            last = now;
        }
        std::thread::sleep(REST);
    }
    gaps
}

fn main() {
    let args = Args::parse();
    let cpus = std::thread::available_parallelism().map_or(1, |n| n.get());
    let args = std::sync::Arc::new(args);
    let threads: Vec<_> = (0..cpus)
        .map(|cpu| {
            let args = args.clone();
            std::thread::spawn(move || probe_cpu(cpu, &args))
        })
        .collect();
    let spun_s = args.seconds as f64 * SPIN_NS as f64 / 1e9;
    println!(
        "stall-probe: {} s on {cpus} CPUs (spinning {:.0} s each), SCHED_FIFO {}, gaps over {} us",
        args.seconds, spun_s, args.rt_priority, args.threshold_us
    );
    println!(
        "| CPU | gaps > {} us | gaps > 1 ms | gaps > 10 ms | max ms | time lost ms |",
        args.threshold_us
    );
    println!("|---:|---:|---:|---:|---:|---:|");
    for (cpu, thread) in threads.into_iter().enumerate() {
        // A probe thread that panicked has nothing to report; say so rather than fail the rest.
        let Ok(gaps) = thread.join() else {
            println!("| {cpu} | failed | | | | |");
            continue;
        };
        let over = |ms: u64| gaps.iter().filter(|&&g| g > ms * 1_000_000).count();
        println!(
            "| {cpu} | {} | {} | {} | {:.2} | {:.1} |",
            gaps.len(),
            over(1),
            over(10),
            gaps.iter().max().copied().unwrap_or(0) as f64 / 1e6,
            gaps.iter().sum::<u64>() as f64 / 1e6
        );
    }
}
