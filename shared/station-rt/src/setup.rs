use nix::sched::{CpuSet, sched_setaffinity};
use nix::sys::mman::{MlockAllFlags, mlockall};
use nix::unistd::Pid;

#[derive(Debug, thiserror::Error)]
pub enum RtError {
    #[error("CPU {cpu} cannot be used for affinity: {source}")]
    BadCpu { cpu: usize, source: nix::Error },
    #[error("sched_setaffinity to CPUs {cpus:?} refused: {source}")]
    Affinity {
        cpus: Vec<usize>,
        source: nix::Error,
    },
    #[error(
        "SCHED_FIFO priority {priority} refused by the kernel: {source} (needs CAP_SYS_NICE or an rtprio limit)"
    )]
    Fifo { priority: u8, source: nix::Error },
    #[error("mlockall refused: {source} (needs CAP_IPC_LOCK or a memlock limit)")]
    Mlock { source: nix::Error },
}

/// What a process asks of the scheduler, from its station-file entry.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtSettings {
    /// CPUs the process may run on; empty = leave as inherited.
    pub cpu_affinity: Vec<usize>,
    /// 0 = normal scheduling; 1..=99 = SCHED_FIFO at that priority.
    pub rt_priority: u8,
    /// Lock current and future pages so a page fault never stalls a loop.
    pub lock_memory: bool,
}

/// What `apply` achieved; a refused step is a fallback, not a failure.
#[derive(Debug, Default)]
pub struct RtReport {
    pub affinity: Option<Result<(), RtError>>,
    pub fifo: Option<Result<(), RtError>>,
    pub mlock: Option<Result<(), RtError>>,
}

impl RtReport {
    pub fn fully_applied(&self) -> bool {
        [&self.affinity, &self.fifo, &self.mlock]
            .iter()
            .all(|r| !matches!(r, Some(Err(_))))
    }

    pub fn refusals(&self) -> impl Iterator<Item = &RtError> {
        [&self.affinity, &self.fifo, &self.mlock]
            .into_iter()
            .filter_map(|r| match r {
                Some(Err(e)) => Some(e),
                _ => None,
            })
    }
}

/// Applies the settings to the calling process. Where the kernel refuses a step (no privilege,
/// a CPU that does not exist) the process carries on with normal scheduling and prints one
/// warning line naming `who` and every refused step.
pub fn apply(who: &str, settings: &RtSettings) -> RtReport {
    let mut report = RtReport::default();
    if !settings.cpu_affinity.is_empty() {
        report.affinity = Some(set_cpu_affinity(&settings.cpu_affinity));
    }
    if settings.rt_priority > 0 {
        report.fifo = Some(set_fifo_priority(settings.rt_priority));
    }
    if settings.lock_memory {
        report.mlock = Some(lock_memory());
    }
    let refused: Vec<String> = report.refusals().map(|e| e.to_string()).collect();
    if !refused.is_empty() {
        eprintln!(
            "warning: {who}: running without full real-time set-up: {}",
            refused.join("; ")
        );
    }
    report
}

pub fn set_cpu_affinity(cpus: &[usize]) -> Result<(), RtError> {
    let mut set = CpuSet::new();
    for &cpu in cpus {
        set.set(cpu)
            .map_err(|source| RtError::BadCpu { cpu, source })?;
    }
    sched_setaffinity(Pid::from_raw(0), &set).map_err(|source| RtError::Affinity {
        cpus: cpus.to_vec(),
        source,
    })
}

pub fn set_fifo_priority(priority: u8) -> Result<(), RtError> {
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // SAFETY: plain syscall on the calling process with a parameter we own. nix has no wrapper.
    let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
    if rc == 0 {
        Ok(())
    } else {
        Err(RtError::Fifo {
            priority,
            source: nix::Error::last(),
        })
    }
}

pub fn lock_memory() -> Result<(), RtError> {
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE)
        .map_err(|source| RtError::Mlock { source })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn affinity_to_cpu0_works_and_a_huge_cpu_is_refused() {
        assert!(set_cpu_affinity(&[0]).is_ok());
        assert!(matches!(
            set_cpu_affinity(&[100_000]),
            Err(RtError::BadCpu { .. })
        ));
        // Put the test thread back on every CPU for the tests that follow.
        let all: Vec<usize> =
            (0..std::thread::available_parallelism().map_or(1, |n| n.get())).collect();
        let _ = set_cpu_affinity(&all);
    }

    #[test]
    fn nothing_requested_means_nothing_refused() {
        let report = apply("test", &RtSettings::default());
        assert!(report.fully_applied());
        assert!(report.affinity.is_none() && report.fifo.is_none() && report.mlock.is_none());
    }
}
