//! The CPU load: a child process of busy threads at normal priority (nice 0, SCHED_OTHER), each
//! mixing arithmetic with sweeps over a private 4 MiB buffer (cache and memory pressure), like
//! `stress --cpu N --vm N` without the allocation churn. It runs until killed, and dies with its
//! parent (PR_SET_PDEATHSIG).

use anyhow::Result;
use std::hint::black_box;

pub fn run(threads: usize) -> Result<()> {
    // SAFETY: prctl with PR_SET_PDEATHSIG only sets this process's parent-death signal.
    unsafe { libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL) };
    let handles: Vec<_> = (0..threads.max(1))
        .map(|i| {
            std::thread::spawn(move || {
                let mut buf = vec![i as u64; 512 * 1024];
                let mut x = 1.0f64 + i as f64;
                loop {
                    for _ in 0..200_000 {
                        x = black_box(x.sqrt() * 1.000_001 + 0.5);
                    }
                    let mut acc = 0u64;
                    for (k, v) in buf.iter_mut().enumerate().step_by(8) {
                        *v = v.wrapping_mul(6364136223846793005).wrapping_add(k as u64);
                        acc ^= *v;
                    }
                    black_box(acc);
                }
            })
        })
        .collect();
    for h in handles {
        let _ = h.join();
    }
    Ok(())
}

/// Spawns `exe __load --threads n` at nice 0 with normal scheduling, whatever the caller's.
pub fn spawn(exe: &std::path::Path, threads: usize) -> Result<std::process::Child> {
    use std::os::unix::process::CommandExt;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["__load", "--threads", &threads.to_string()])
        .stdin(std::process::Stdio::null());
    // SAFETY: only async-signal-safe calls between fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let param = libc::sched_param { sched_priority: 0 };
            libc::sched_setscheduler(0, libc::SCHED_OTHER, &param);
            libc::setpriority(libc::PRIO_PROCESS, 0, 0);
            Ok(())
        });
    }
    Ok(cmd.spawn()?)
}
