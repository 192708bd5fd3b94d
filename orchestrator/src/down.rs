//! `orchestrator down`: asks the running orchestrator to stop the station and waits until it has.

use crate::{load_station, status::fetch_status, with_cli_node};
use anyhow::bail;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use std::path::Path;
use std::time::{Duration, Instant};

pub fn down(station_path: &Path, overlay: Option<&Path>) -> anyhow::Result<()> {
    let station = load_station(station_path, overlay)?;
    // The tool's node is gone before the orchestrator cleans up, so it leaves nothing behind.
    let pid = with_cli_node(&station, "down", |ipc| {
        Ok(fetch_status(ipc, &station, Duration::from_secs(2))?.orchestrator_pid as i32)
    })?;
    kill(Pid::from_raw(pid), Signal::SIGTERM)
        .map_err(|e| anyhow::anyhow!("cannot signal orchestrator pid {pid}: {e}"))?;
    // Every service may take the stop timeout, plus the orchestrator's own clean-up.
    let patience =
        station.stop_timeout * (station.services.len() as u32 + 1) + Duration::from_secs(5);
    let deadline = Instant::now() + patience;
    while process_running(pid) {
        if Instant::now() > deadline {
            bail!(
                "orchestrator pid {pid} still runs {} s after SIGTERM",
                patience.as_secs()
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    println!("station {} is down", station.name);
    Ok(())
}

/// True while `pid` exists and is not a zombie: an orchestrator that exited but was not yet
/// reaped by its parent has finished its work.
fn process_running(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        // The state is the first field after the parenthesised command name.
        Ok(stat) => stat
            .rsplit_once(')')
            .is_some_and(|(_, rest)| !rest.trim_start().starts_with('Z')),
        Err(_) => false,
    }
}
