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
    #[error("{path}: cannot hold the CPU wake-up latency at {max_us} us: {source} (needs root)")]
    CpuLatency {
        path: &'static str,
        max_us: u32,
        source: std::io::Error,
    },
}

/// The kernel's PM QoS file for the CPUs' wake-up latency (Documentation/power/pm_qos_interface).
pub const CPU_DMA_LATENCY: &str = "/dev/cpu_dma_latency";

/// Keeps every CPU out of idle states that take longer than the requested latency to wake from,
/// for as long as it lives (the kernel drops the request when the file is closed). A halted CPU
/// (or, in a VM, a halted virtual CPU the host has descheduled) wakes late for a loop's next
/// period; cyclictest holds the same request for the same reason. It costs power: idle CPUs poll.
#[derive(Debug)]
pub struct CpuLatencyGuard {
    _file: std::fs::File,
    pub max_us: u32,
}

/// Asks the kernel to keep CPU wake-up latency at or below `max_us` while the guard lives.
pub fn hold_cpu_wakeup_latency(max_us: u32) -> Result<CpuLatencyGuard, RtError> {
    use std::io::Write;
    let err = |source| RtError::CpuLatency {
        path: CPU_DMA_LATENCY,
        max_us,
        source,
    };
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(CPU_DMA_LATENCY)
        .map_err(err)?;
    // The file takes the value as a native-endian 32-bit integer.
    let value = i32::try_from(max_us).unwrap_or(i32::MAX);
    file.write_all(&value.to_ne_bytes()).map_err(err)?;
    Ok(CpuLatencyGuard {
        _file: file,
        max_us,
    })
}

/// A refused step of a set-up that was required ([`RtSettings::required`]).
#[derive(Debug, thiserror::Error)]
#[error("{who}: real-time set-up is required, and the kernel refused it: {}", joined(.refused))]
pub struct RtRequiredError {
    pub who: String,
    /// The refused required steps (SCHED_FIFO, mlockall), in that order.
    pub refused: Vec<RtError>,
}

fn joined(errors: &[RtError]) -> String {
    errors
        .iter()
        .map(|e| e.to_string())
        .collect::<Vec<_>>()
        .join("; ")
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
    /// Hold every CPU's wake-up latency at or below this many microseconds while the process
    /// lives ([`hold_cpu_wakeup_latency`]); `None` = leave the idle states alone.
    pub max_cpu_wakeup_latency_us: Option<u32>,
    /// A refused SCHED_FIFO or mlockall is an error, not a warning: a 1 kHz loop on normal
    /// scheduling, or one a page fault can stall, is not what was asked for. A refused
    /// affinity or wake-up latency request stays a warning (the loop is still real-time).
    pub required: bool,
}

/// What `apply` achieved; a refused step is a fallback, not a failure.
#[derive(Debug, Default)]
pub struct RtReport {
    pub affinity: Option<Result<(), RtError>>,
    pub fifo: Option<Result<(), RtError>>,
    pub mlock: Option<Result<(), RtError>>,
    /// Keep the guard: dropping it ends the latency request.
    pub cpu_latency: Option<Result<CpuLatencyGuard, RtError>>,
}

impl RtReport {
    pub fn fully_applied(&self) -> bool {
        self.refusals().next().is_none()
    }

    pub fn refusals(&self) -> impl Iterator<Item = &RtError> {
        let latency = match &self.cpu_latency {
            Some(Err(e)) => Some(e),
            _ => None,
        };
        [&self.affinity, &self.fifo, &self.mlock]
            .into_iter()
            .filter_map(|r| match r {
                Some(Err(e)) => Some(e),
                _ => None,
            })
            .chain(latency)
    }
}

/// The calls [`apply_with`] makes: [`Kernel`] makes them of the kernel; a test passes its own
/// to see what a refusal does.
pub trait RtKernel {
    fn set_cpu_affinity(&self, cpus: &[usize]) -> Result<(), RtError>;
    fn set_fifo_priority(&self, priority: u8) -> Result<(), RtError>;
    fn lock_memory(&self) -> Result<(), RtError>;
    fn hold_cpu_wakeup_latency(&self, max_us: u32) -> Result<CpuLatencyGuard, RtError>;
}

/// The running kernel.
#[derive(Debug, Clone, Copy, Default)]
pub struct Kernel;

impl RtKernel for Kernel {
    fn set_cpu_affinity(&self, cpus: &[usize]) -> Result<(), RtError> {
        set_cpu_affinity(cpus)
    }

    fn set_fifo_priority(&self, priority: u8) -> Result<(), RtError> {
        set_fifo_priority(priority)
    }

    fn lock_memory(&self) -> Result<(), RtError> {
        lock_memory()
    }

    fn hold_cpu_wakeup_latency(&self, max_us: u32) -> Result<CpuLatencyGuard, RtError> {
        hold_cpu_wakeup_latency(max_us)
    }
}

/// Applies the settings to the calling process ([`apply_with`] on the running kernel).
pub fn apply(who: &str, settings: &RtSettings) -> Result<RtReport, RtRequiredError> {
    apply_with(&Kernel, who, settings)
}

/// Applies the settings through `kernel`. Where it refuses a step (no privilege, a CPU that
/// does not exist) the process carries on with normal scheduling and prints one warning line
/// naming `who` and every refused step; unless the settings are `required` and the refused
/// step is SCHED_FIFO or mlockall: then the error names `who` and those refusals.
pub fn apply_with(
    kernel: &impl RtKernel,
    who: &str,
    settings: &RtSettings,
) -> Result<RtReport, RtRequiredError> {
    let mut report = RtReport::default();
    if !settings.cpu_affinity.is_empty() {
        report.affinity = Some(kernel.set_cpu_affinity(&settings.cpu_affinity));
    }
    if settings.rt_priority > 0 {
        report.fifo = Some(kernel.set_fifo_priority(settings.rt_priority));
    }
    if settings.lock_memory {
        report.mlock = Some(kernel.lock_memory());
    }
    if let Some(max_us) = settings.max_cpu_wakeup_latency_us {
        report.cpu_latency = Some(kernel.hold_cpu_wakeup_latency(max_us));
    }
    let required_refused =
        matches!(report.fifo, Some(Err(_))) || matches!(report.mlock, Some(Err(_)));
    if settings.required && required_refused {
        let refused = [report.fifo.take(), report.mlock.take()]
            .into_iter()
            .flatten()
            .filter_map(Result::err)
            .collect();
        return Err(RtRequiredError {
            who: who.to_string(),
            refused,
        });
    }
    let refused: Vec<String> = report.refusals().map(|e| e.to_string()).collect();
    if !refused.is_empty() {
        eprintln!(
            "warning: {who}: running without full real-time set-up: {}",
            refused.join("; ")
        );
    }
    Ok(report)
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

    /// A kernel that grants affinity and refuses the rest, as one without CAP_SYS_NICE,
    /// CAP_IPC_LOCK, an rtprio or memlock limit, or root does.
    struct Unprivileged;

    impl RtKernel for Unprivileged {
        fn set_cpu_affinity(&self, _cpus: &[usize]) -> Result<(), RtError> {
            Ok(())
        }

        fn set_fifo_priority(&self, priority: u8) -> Result<(), RtError> {
            Err(RtError::Fifo {
                priority,
                source: nix::Error::EPERM,
            })
        }

        fn lock_memory(&self) -> Result<(), RtError> {
            Err(RtError::Mlock {
                source: nix::Error::ENOMEM,
            })
        }

        fn hold_cpu_wakeup_latency(&self, max_us: u32) -> Result<CpuLatencyGuard, RtError> {
            Err(RtError::CpuLatency {
                path: CPU_DMA_LATENCY,
                max_us,
                source: std::io::Error::from(std::io::ErrorKind::PermissionDenied),
            })
        }
    }

    fn loop_settings(required: bool) -> RtSettings {
        RtSettings {
            cpu_affinity: vec![1],
            rt_priority: 80,
            lock_memory: true,
            max_cpu_wakeup_latency_us: Some(0),
            required,
        }
    }

    #[test]
    fn a_refusal_is_a_warning_unless_required() {
        let report = apply_with(&Unprivileged, "arm", &loop_settings(false))
            .expect("not required: the service runs on");
        assert!(!report.fully_applied());
        assert_eq!(report.refusals().count(), 3);
        assert!(matches!(report.affinity, Some(Ok(()))));
    }

    #[test]
    fn a_required_set_up_refused_names_the_service_and_each_refusal() {
        let e = apply_with(&Unprivileged, "arm", &loop_settings(true))
            .expect_err("required: the start fails");
        assert_eq!(e.who, "arm");
        assert!(matches!(
            e.refused[..],
            [RtError::Fifo { priority: 80, .. }, RtError::Mlock { .. }]
        ));
        let text = e.to_string();
        for part in [
            "arm:",
            "required",
            "SCHED_FIFO priority 80",
            "mlockall refused",
        ] {
            assert!(text.contains(part), "{part:?} missing in {text}");
        }
        // Only SCHED_FIFO and mlockall are required: with neither asked for, nothing fails.
        let no_fifo = RtSettings {
            rt_priority: 0,
            lock_memory: false,
            ..loop_settings(true)
        };
        assert!(apply_with(&Unprivileged, "arm", &no_fifo).is_ok());
    }

    #[test]
    fn nothing_requested_means_nothing_refused() {
        let report = apply("test", &RtSettings::default()).expect("nothing was required");
        assert!(report.fully_applied());
        assert!(report.affinity.is_none() && report.fifo.is_none() && report.mlock.is_none());
        assert!(report.cpu_latency.is_none());
    }

    #[test]
    fn a_wake_up_latency_request_is_held_or_refused_naming_the_file() {
        match hold_cpu_wakeup_latency(0) {
            Ok(guard) => {
                use std::io::Read;
                assert_eq!(guard.max_us, 0);
                // While the request is held, the kernel's effective target reads back as 0.
                let mut value = [0u8; 4];
                std::fs::File::open(CPU_DMA_LATENCY)
                    .and_then(|mut f| f.read_exact(&mut value))
                    .expect("the PM QoS file reads back");
                assert_eq!(i32::from_ne_bytes(value), 0);
                drop(guard);
            }
            Err(e) => {
                let text = e.to_string();
                assert!(text.contains(CPU_DMA_LATENCY), "{text}");
            }
        }
    }
}
