//! The orchestrator: starts every service of a station file as its own process, watches each
//! (process exit, iceoryx2 node liveness, heartbeat), restarts by policy, cleans what dead
//! processes leave in shared memory, and stops everything in reverse order.

pub mod down;
pub mod status;
pub mod supervisor;

use anyhow::Context;
use station_config::Station;
use station_ipc::{Ipc, IpcSettings};
use std::path::{Path, PathBuf};

/// The iceoryx2 node name of the running orchestrator of a station.
pub const ORCHESTRATOR_NODE: &str = "orchestrator";

pub fn load_station(path: &Path) -> anyhow::Result<Station> {
    Ok(Station::load(path, &binary_dirs())?)
}

/// Service binaries are looked up beside the orchestrator's own executable first: a station
/// runs the build it was started from.
pub fn binary_dirs() -> Vec<PathBuf> {
    std::env::current_exe()
        .ok()
        .and_then(|exe| exe.parent().map(PathBuf::from))
        .into_iter()
        .collect()
}

pub fn ipc_settings(station: &Station) -> IpcSettings {
    IpcSettings {
        config_file: station.iceoryx2_config.clone(),
        prefix: station.ipc_prefix.clone(),
        root: station.ipc_root.clone(),
    }
}

/// Runs a command-line tool (`status`, `down`) on a short-lived node of its own, and removes
/// the station's last iceoryx2 file afterwards if the tool was alone (no station running).
pub fn with_cli_node<T>(
    station: &Station,
    what: &str,
    f: impl FnOnce(&Ipc) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    let ipc = Ipc::new(
        &format!("orchestrator_{what}_{}", std::process::id()),
        &ipc_settings(station),
    )
    .with_context(|| format!("station {}", station.path.display()))?;
    let result = f(&ipc);
    let config = ipc.config().clone();
    drop(ipc);
    let _ = station_ipc::resources::remove_domain_if_unused(&config);
    station_ipc::resources::remove_empty_dirs(&station.ipc_root);
    result
}

/// Formats nanoseconds for a table: "850 ns", "12.3 us", "4.56 ms", "1.20 s".
pub fn human_ns(ns: u64) -> String {
    match ns {
        0 => "-".into(),
        n if n < 1_000 => format!("{n} ns"),
        n if n < 1_000_000 => format!("{:.1} us", n as f64 / 1e3),
        n if n < 1_000_000_000 => format!("{:.2} ms", n as f64 / 1e6),
        n => format!("{:.2} s", n as f64 / 1e9),
    }
}

pub fn human_bytes(bytes: u64) -> String {
    match bytes {
        0 => "-".into(),
        b if b < 1024 => format!("{b} B"),
        b if b < 1 << 20 => format!("{:.0} KiB", b as f64 / 1024.0),
        b => format!("{:.1} MiB", b as f64 / (1u64 << 20) as f64),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn human_units() {
        assert_eq!(human_ns(850), "850 ns");
        assert_eq!(human_ns(12_345), "12.3 us");
        assert_eq!(human_ns(4_560_000), "4.56 ms");
        assert_eq!(human_bytes(3 << 20), "3.0 MiB");
        assert_eq!(human_bytes(0), "-");
    }
}
