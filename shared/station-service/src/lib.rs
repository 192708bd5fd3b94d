//! The lifecycle every station process shares (copper-rs style: one way to start, one heartbeat,
//! one way to stop):
//!
//! 1. [`start`] reads `--station <file> --service <name> [--instance <N>]`, loads and validates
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
    #[error(
        "usage: {program} --station <station.toml> --service <name> [--instance <N>] [service args...]: {problem}"
    )]
    Usage { program: String, problem: String },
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
}

/// The arguments every service gets from the orchestrator, and whatever the station file (or the
/// orchestrator, for a policy: `--checkpoint`) adds after them.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServiceArgs {
    pub station_file: PathBuf,
    pub service: String,
    /// Which process of the service this is: 1 for the first, N+1 for the one a hot swap starts
    /// beside instance N. Names the node and the heartbeat ([`process_name`]). `--instance N`
    /// stays in `extra` too.
    pub instance: u64,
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
    pub fn parse(mut args: impl Iterator<Item = String>) -> Result<Self, ServiceError> {
        let program = args.next().unwrap_or_else(|| "service".into());
        let usage = |problem: &str| ServiceError::Usage {
            program: program.clone(),
            problem: problem.into(),
        };
        let (mut station_file, mut service, mut instance, mut extra) = (None, None, 1, Vec::new());
        while let Some(arg) = args.next() {
            match arg.as_str() {
                "--station" => {
                    station_file = Some(PathBuf::from(
                        args.next()
                            .ok_or_else(|| usage("--station needs a value"))?,
                    ))
                }
                "--service" => {
                    service = Some(
                        args.next()
                            .ok_or_else(|| usage("--service needs a value"))?,
                    )
                }
                "--instance" => {
                    let value = args
                        .next()
                        .ok_or_else(|| usage("--instance needs a value"))?;
                    instance = value
                        .parse::<u64>()
                        .ok()
                        .filter(|&n| n >= 1)
                        .ok_or_else(|| {
                            usage(&format!("--instance must be a number >= 1, got {value:?}"))
                        })?;
                    // Also left for a service that reads its own arguments.
                    extra.extend([arg, value]);
                }
                _ => extra.push(arg),
            }
        }
        Ok(Self {
            station_file: station_file.ok_or_else(|| usage("--station is missing"))?,
            service: service.ok_or_else(|| usage("--service is missing"))?,
            instance,
            extra,
        })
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

/// Loads a station file, looking up bare binary names beside the running program.
pub fn load_station(path: &std::path::Path) -> Result<Station, station_config::ConfigError> {
    Station::load(path, &own_binary_dirs())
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

/// Steps 1 of the lifecycle (see the crate docs). Errors name the file, service or topic.
pub fn start() -> Result<ServiceContext, ServiceError> {
    start_with(ServiceArgs::parse(std::env::args())?)
}

pub fn start_with(args: ServiceArgs) -> Result<ServiceContext, ServiceError> {
    station_ipc::shutdown::install().map_err(|e| ServiceError::Setup {
        service: args.service.clone(),
        message: format!("cannot install signal handlers: {e}"),
    })?;
    let station = Station::load(&args.station_file, &own_binary_dirs())?;
    let spec =
        station
            .service(&args.service)
            .cloned()
            .ok_or_else(|| ServiceError::UnknownService {
                file: args.station_file.clone(),
                service: args.service.clone(),
            })?;
    // Memory is locked, and the CPUs kept out of slow-waking idle states, only for real-time
    // services: a camera buys nothing with either.
    let rt = station_rt::apply(
        &spec.name,
        &RtSettings {
            cpu_affinity: spec.cpu_affinity.clone(),
            rt_priority: spec.rt_priority,
            lock_memory: spec.rt_priority > 0,
            max_cpu_wakeup_latency_us: (spec.rt_priority > 0).then_some(0),
        },
    );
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
        ServiceArgs::parse(list.iter().map(|s| s.to_string()))
    }

    #[test]
    fn parses_station_service_and_extra_args() {
        let a = args(&[
            "camera",
            "--station",
            "s.toml",
            "--verbose",
            "--service",
            "cam",
        ])
        .unwrap();
        assert_eq!(a.station_file, PathBuf::from("s.toml"));
        assert_eq!(a.service, "cam");
        assert_eq!(a.extra, vec!["--verbose".to_string()]);
        assert_eq!(a.instance, 1);
    }

    #[test]
    fn instance_is_parsed_and_names_the_process() {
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
        assert_eq!(a.extra, ["--checkpoint", "/c", "--instance", "3"]);
        for bad in ["0", "x", "-1"] {
            let e = args(&["p", "--station", "s", "--service", "p", "--instance", bad])
                .unwrap_err()
                .to_string();
            assert!(e.contains("--instance must be a number >= 1"), "{e}");
        }
        assert_eq!(process_name("policy", 1), "policy");
        assert_eq!(process_name("policy", 2), "policy#2");
        assert_eq!(split_process_name("policy#2"), Some(("policy", 2)));
        assert_eq!(split_process_name("arm"), Some(("arm", 1)));
        assert_eq!(split_process_name("arm#1"), None);
        assert_eq!(split_process_name("arm#x"), None);
    }

    #[test]
    fn missing_arguments_are_named() {
        let e = args(&["camera", "--station", "s.toml"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--service is missing"), "{e}");
        let e = args(&["camera", "--service"]).unwrap_err().to_string();
        assert!(e.contains("--service needs a value"), "{e}");
    }
}
