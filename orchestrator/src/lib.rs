//! The orchestrator: starts every service of a station file as its own process, watches each
//! (process exit, iceoryx2 node liveness, heartbeat), restarts by policy, cleans what dead
//! processes leave in shared memory, stops everything in reverse order, and hot-swaps the policy
//! (`swap`).

mod cleanup;
pub mod down;
pub mod graph;
mod process;
mod report;
pub mod status;
pub mod supervisor;
pub mod swap;

use anyhow::Context;
use station_config::Station;
use station_ipc::Ipc;

/// The iceoryx2 node name of the running orchestrator of a station.
pub const ORCHESTRATOR_NODE: &str = "orchestrator";

pub use station_service::{ipc_settings, load_station};

/// A command-line tool's node (`orchestrator_<what>_<pid>`); see [`station_service::with_tool_node`].
pub fn with_cli_node<T>(
    station: &Station,
    what: &str,
    f: impl FnOnce(&Ipc) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    station_service::with_tool_node(station, &format!("orchestrator_{what}"), f)
        .with_context(|| format!("station {}", station.path.display()))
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
