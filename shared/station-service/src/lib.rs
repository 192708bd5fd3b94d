//! The lifecycle every station process shares (copper-rs style: one way to start, one heartbeat,
//! one way to stop):
//!
//! 1. [`start`] reads `--station <file> --service <name> [--instance <N>]` (clap), loads and validates
//!    the station file, installs the SIGINT/SIGTERM shutdown path, applies the service's real-time
//!    settings and creates its iceoryx2 node and heartbeat publisher, both named
//!    [`process_name`]`(service, instance)`;
//! 2. the service opens its topics (configure) and [`lifecycle::run`] takes it through its
//!    lifecycle: inactive, activate, active (the orchestrator waits for that), process until
//!    shutdown, deactivate, finalized; the state goes out in the heartbeat;
//! 3. its loop records each iteration in [`Health`] (no allocation) and calls [`Health::tick`],
//!    which publishes the heartbeat at 10 Hz;
//! 4. when [`station_ipc::shutdown::requested`] turns true the loop ends and dropping the context
//!    removes the node.
//!
//! A controller its hardware paces (arm, hand) is a [`hardware::HardwareLoop`]: one loop over a
//! [`hardware::Backend`] and a [`hardware::Controller`].

pub mod hardware;
mod health;
pub mod lifecycle;

pub use health::Health;
pub use lifecycle::Lifecycle;

use station_config::{ServiceSpec, Station};
use station_ipc::{Ipc, IpcSettings};
use station_rt::RtSettings;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum ServiceError {
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Config(#[from] station_config::ConfigError),
    #[error("{file}: no service named {service:?}")]
    UnknownService { file: PathBuf, service: String },
    #[error("service {service}: {message}")]
    Setup { service: String, message: String },
    #[error("service {service}: {source}")]
    Ipc {
        service: String,
        source: station_ipc::IpcError,
    },
    #[error("{source} ({file} sets station.rt_required = true)")]
    RtRequired {
        file: PathBuf,
        source: station_rt::RtRequiredError,
    },
}

/// The arguments every service gets from the orchestrator. A service's settings are its role
/// table in the station file; only a policy gets more (`--checkpoint`, `--instance`, from the
/// orchestrator's hot swap), and only an `external` service gets the station file's `args`,
/// after `--`.
#[derive(Debug, Clone, PartialEq, Eq, clap::Parser)]
#[command(about = "A process of the station, started by the orchestrator")]
pub struct ServiceArgs {
    /// The station file.
    #[arg(long = "station", value_name = "STATION_TOML")]
    pub station_file: PathBuf,
    /// The overlay the station runs with (the orchestrator's `--overlay`): keys that replace
    /// the station file's.
    #[arg(long, value_name = "OVERLAY_TOML")]
    pub overlay: Option<PathBuf>,
    /// This service's `name` in the station file.
    #[arg(long)]
    pub service: String,
    /// Which process of the service this is: 1 for the first, N+1 for the one a hot swap starts
    /// beside instance N. Names the node and the heartbeat ([`process_name`]).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    pub instance: u64,
    /// The checkpoint folder a policy instance loads (a hot swap's); otherwise the one of
    /// `[service.policy]`.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: Option<PathBuf>,
    /// An `external` service's own arguments (the station file's `args`).
    #[arg(last = true)]
    pub extra: Vec<String>,
}

/// The node and heartbeat name of one process of a service: `<service>` for instance 1 (so a
/// service that is never swapped looks as it always did), `<service>#<N>` otherwise. Service
/// names use only `[a-z0-9_]`, so the `#` cannot be part of one.
pub fn process_name(service: &str, instance: u64) -> String {
    if instance <= 1 {
        service.to_string()
    } else {
        format!("{service}#{instance}")
    }
}

/// The inverse of [`process_name`]: `("policy", 2)` from `policy#2`, `("arm", 1)` from `arm`.
/// `None` when the suffix is not a number above 1.
pub fn split_process_name(name: &str) -> Option<(&str, u64)> {
    match name.split_once('#') {
        None => Some((name, 1)),
        Some((service, n)) => n
            .parse::<u64>()
            .ok()
            .filter(|&n| n > 1)
            .map(|n| (service, n)),
    }
}

impl ServiceArgs {
    /// Parses a command line (program name first); the error is clap's usage message.
    pub fn parse_from(args: impl IntoIterator<Item = String>) -> Result<Self, ServiceError> {
        <Self as clap::Parser>::try_parse_from(args).map_err(|e| ServiceError::Usage(e.to_string()))
    }
}

/// The exit of a service's `main`: success, or the error (its whole chain with `{:#}`) on stderr
/// after the program's name, and failure.
pub fn exit_code<E: core::fmt::Display>(
    program: &str,
    result: Result<(), E>,
) -> std::process::ExitCode {
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("{program}: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Where the station's iceoryx2 files live, from its station file.
pub fn ipc_settings(station: &Station) -> IpcSettings {
    IpcSettings {
        config_file: station.iceoryx2_config.clone(),
        prefix: station.ipc_prefix.clone(),
        root: station.ipc_root.clone(),
    }
}

/// The directories a bare `binary` name is looked up in: the one holding the running program,
/// so a station runs from the build it was started from.
pub fn own_binary_dirs() -> Vec<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(PathBuf::from))
        .into_iter()
        .collect()
}

/// Loads a station file (with `overlay` laid over it, see [`Station::load_with_overlay`]),
/// looking up bare binary names beside the running program.
pub fn load_station(
    path: &std::path::Path,
    overlay: Option<&std::path::Path>,
) -> Result<Station, station_config::ConfigError> {
    Station::load_with_overlay(path, overlay, &own_binary_dirs())
}

/// Runs a command-line tool (`orchestrator status`, `station-cmd`, ...) on a short-lived node of
/// its own (`<name>_<pid>`) with the station's iceoryx2 settings. Afterwards it removes the
/// station's last iceoryx2 file and empty directories only if no node is left (no station
/// running), so a tool run without a station leaves nothing behind; it touches nothing else.
pub fn with_tool_node<T, E: From<station_ipc::IpcError>>(
    station: &Station,
    name: &str,
    f: impl FnOnce(&Ipc) -> Result<T, E>,
) -> Result<T, E> {
    let ipc = Ipc::new(
        &format!("{name}_{}", std::process::id()),
        &ipc_settings(station),
    )?;
    let result = f(&ipc);
    let config = ipc.config().clone();
    drop(ipc);
    let _ = station_ipc::resources::remove_domain_if_unused(&config);
    station_ipc::resources::remove_empty_dirs(&station.ipc_root);
    result
}

/// A service's node and heartbeat on a private iceoryx2 domain, for in-process tests and
/// benchmarks of a service's loop. Dropped in order: heartbeat, node, then the domain's files.
pub struct ScratchService {
    pub health: Health,
    pub ipc: Ipc,
    _domain: station_ipc::resources::ScratchDomain,
}

impl ScratchService {
    /// `name` (`[a-z0-9_]`) names the node and the heartbeat, and tags the domain.
    pub fn new(name: &str) -> Result<Self, station_ipc::IpcError> {
        let domain = station_ipc::resources::ScratchDomain::new(&name.replace('_', ""));
        let ipc = Ipc::new(name, &domain.settings)?;
        Ok(Self {
            health: Health::new(&ipc, name)?,
            ipc,
            _domain: domain,
        })
    }
}

/// A started service: its station, its own entry, its node and its heartbeat.
pub struct ServiceContext {
    pub args: ServiceArgs,
    /// [`process_name`] of this process: its node's and its heartbeat's name.
    pub process_name: String,
    pub station: Station,
    pub spec: ServiceSpec,
    pub health: Health,
    /// The CPU wake-up latency request of a real-time service, held while the process lives.
    _cpu_latency: Option<station_rt::CpuLatencyGuard>,
    // Dropped last: the node outlives every port opened on it.
    pub ipc: Ipc,
}

/// The service's real-time settings from its entry, applied through `kernel`. Memory is
/// locked, and the CPUs kept out of slow-waking idle states, only for real-time services: a
/// camera buys nothing with either. A refused SCHED_FIFO or mlockall fails the start where the
/// station sets `rt_required`.
fn real_time_set_up(
    kernel: &impl station_rt::RtKernel,
    station: &Station,
    spec: &ServiceSpec,
) -> Result<station_rt::RtReport, ServiceError> {
    let settings = RtSettings {
        cpu_affinity: spec.cpu_affinity.clone(),
        rt_priority: spec.rt_priority,
        lock_memory: spec.rt_priority > 0,
        max_cpu_wakeup_latency_us: (spec.rt_priority > 0).then_some(0),
        required: station.rt_required,
    };
    let who = format!("service {}", spec.name);
    station_rt::apply_with(kernel, &who, &settings).map_err(|source| ServiceError::RtRequired {
        file: station.path.clone(),
        source,
    })
}

/// Steps 1 of the lifecycle (see the crate docs). Errors name the file, service or topic.
pub fn start() -> Result<ServiceContext, ServiceError> {
    start_with(ServiceArgs::parse_from(std::env::args())?)
}

pub fn start_with(args: ServiceArgs) -> Result<ServiceContext, ServiceError> {
    station_ipc::shutdown::install().map_err(|e| ServiceError::Setup {
        service: args.service.clone(),
        message: format!("cannot install signal handlers: {e}"),
    })?;
    let station = load_station(&args.station_file, args.overlay.as_deref())?;
    let spec =
        station
            .service(&args.service)
            .cloned()
            .ok_or_else(|| ServiceError::UnknownService {
                file: args.station_file.clone(),
                service: args.service.clone(),
            })?;
    let rt = real_time_set_up(&station_rt::Kernel, &station, &spec)?;
    let process = process_name(&spec.name, args.instance);
    let ipc = Ipc::new(&process, &ipc_settings(&station)).map_err(|source| ServiceError::Ipc {
        service: process.clone(),
        source,
    })?;
    let health = Health::new(&ipc, &process).map_err(|source| ServiceError::Ipc {
        service: process.clone(),
        source,
    })?;
    Ok(ServiceContext {
        _cpu_latency: rt.cpu_latency.and_then(Result::ok),
        args,
        process_name: process,
        station,
        spec,
        health,
        ipc,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(list: &[&str]) -> Result<ServiceArgs, ServiceError> {
        ServiceArgs::parse_from(list.iter().map(|s| s.to_string()))
    }

    #[test]
    fn parses_station_service_and_an_external_services_args() {
        let a = args(&[
            "camera",
            "--station",
            "s.toml",
            "--service",
            "cam",
            "--",
            "--verbose",
        ])
        .unwrap();
        assert_eq!(a.station_file, PathBuf::from("s.toml"));
        assert_eq!(a.service, "cam");
        assert_eq!(a.extra, vec!["--verbose".to_string()]);
        assert_eq!((a.instance, a.checkpoint, a.overlay), (1, None, None));
        let a = args(&[
            "arm",
            "--station",
            "s.toml",
            "--overlay",
            "fakes.toml",
            "--service",
            "arm",
        ])
        .unwrap();
        assert_eq!(a.overlay, Some(PathBuf::from("fakes.toml")));
        let e = args(&[
            "camera",
            "--station",
            "s.toml",
            "--service",
            "cam",
            "--verbose",
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains("--verbose"), "{e}");
    }

    #[test]
    fn instance_and_checkpoint_are_parsed_and_name_the_process() {
        let a = args(&[
            "policy",
            "--station",
            "s.toml",
            "--service",
            "policy",
            "--checkpoint",
            "/c",
            "--instance",
            "3",
        ])
        .unwrap();
        assert_eq!(a.instance, 3);
        assert_eq!(a.checkpoint, Some(PathBuf::from("/c")));
        assert!(a.extra.is_empty());
        for bad in ["0", "x", "-1"] {
            let e = args(&["p", "--station", "s", "--service", "p", "--instance", bad])
                .unwrap_err()
                .to_string();
            // clap reads "-1" as an unknown flag, so --instance then lacks its value.
            assert!(e.contains("--instance") || e.contains("'-1'"), "{e}");
        }
        assert_eq!(process_name("policy", 1), "policy");
        assert_eq!(process_name("policy", 2), "policy#2");
        assert_eq!(split_process_name("policy#2"), Some(("policy", 2)));
        assert_eq!(split_process_name("arm"), Some(("arm", 1)));
        assert_eq!(split_process_name("arm#1"), None);
        assert_eq!(split_process_name("arm#x"), None);
    }

    /// A kernel that refuses SCHED_FIFO (and every other step), as one without CAP_SYS_NICE
    /// or an rtprio limit does.
    struct NoRealTime;

    impl station_rt::RtKernel for NoRealTime {
        fn set_cpu_affinity(&self, cpus: &[usize]) -> Result<(), station_rt::RtError> {
            Err(station_rt::RtError::Affinity {
                cpus: cpus.to_vec(),
                source: nix_eperm(),
            })
        }

        fn set_fifo_priority(&self, priority: u8) -> Result<(), station_rt::RtError> {
            Err(station_rt::RtError::Fifo {
                priority,
                source: nix_eperm(),
            })
        }

        fn lock_memory(&self) -> Result<(), station_rt::RtError> {
            Err(station_rt::RtError::Mlock {
                source: nix_eperm(),
            })
        }

        fn hold_cpu_wakeup_latency(
            &self,
            max_us: u32,
        ) -> Result<station_rt::CpuLatencyGuard, station_rt::RtError> {
            Err(station_rt::RtError::CpuLatency {
                path: station_rt::CPU_DMA_LATENCY,
                max_us,
                source: std::io::Error::from(std::io::ErrorKind::PermissionDenied),
            })
        }
    }

    fn nix_eperm() -> nix::Error {
        nix::Error::EPERM
    }

    /// A station with one SCHED_FIFO service `arm_loop`, `rt_required` as given; the files
    /// live in a temporary directory removed on return.
    fn with_rt_station(rt_required: bool, f: impl FnOnce(&Station)) {
        use std::os::unix::fs::PermissionsExt;
        let dir = std::env::temp_dir().join(format!(
            "station-service-rt-{}-{rt_required}",
            std::process::id()
        ));
        std::fs::create_dir_all(dir.join("bin")).unwrap();
        let tool = dir.join("bin/tool");
        std::fs::write(&tool, "#!/bin/sh\n").unwrap();
        std::fs::set_permissions(&tool, std::fs::Permissions::from_mode(0o755)).unwrap();
        std::fs::write(dir.join("iceoryx2.toml"), "").unwrap();
        let path = dir.join("station.toml");
        std::fs::write(
            &path,
            format!(
                "[station]\nname = \"t\"\niceoryx2_config = \"iceoryx2.toml\"\n\
                 rt_required = {rt_required}\n\n[[service]]\nname = \"arm_loop\"\n\
                 binary = \"tool\"\nrt_priority = 80\n"
            ),
        )
        .unwrap();
        let station = Station::load(&path, &[dir.join("bin")]);
        let _ = std::fs::remove_dir_all(&dir);
        f(&station.unwrap_or_else(|e| panic!("{e}")));
    }

    #[test]
    fn a_refused_real_time_set_up_fails_the_start_only_where_required() {
        with_rt_station(true, |station| {
            let spec = station.service("arm_loop").unwrap();
            let e = real_time_set_up(&NoRealTime, station, spec)
                .expect_err("rt_required: a refused SCHED_FIFO is a start failure");
            let text = e.to_string();
            assert!(text.starts_with("service arm_loop: "), "{text}");
            for part in [
                "station.toml sets station.rt_required = true",
                "SCHED_FIFO priority 80 refused",
                "mlockall refused",
            ] {
                assert!(text.contains(part), "{part:?} missing in {text}");
            }
        });
        with_rt_station(false, |station| {
            let spec = station.service("arm_loop").unwrap();
            let report = real_time_set_up(&NoRealTime, station, spec)
                .expect("not required: the service runs on with a warning");
            assert!(!report.fully_applied());
        });
    }

    #[test]
    fn missing_arguments_are_named() {
        let e = args(&["camera", "--station", "s.toml"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--service"), "{e}");
        let e = args(&["camera", "--service"]).unwrap_err().to_string();
        assert!(e.contains("--service"), "{e}");
    }
}
