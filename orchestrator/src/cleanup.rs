//! What dead processes leave behind: the nodes, ports and shared memory of a station's earlier
//! run before `up` starts, of a killed service while it runs, and everything at the end.

use crate::ORCHESTRATOR_NODE;
use crate::process::process_alive;
use crate::supervisor::Supervisor;
use anyhow::bail;
use nix::sys::signal::{Signal, kill};
use nix::unistd::Pid;
use station_config::Station;
use station_ipc::resources::{self, list_nodes, remove_dead_nodes};
use station_msgs::SupervisedState;
use station_service::{process_name, split_process_name};
use std::time::{Duration, Instant};

/// Refuses to start beside a live orchestrator, stops services a dead one left running, and
/// removes the nodes and shared memory that dead processes left.
pub(crate) fn prepare_clean_slate(
    station: &Station,
    config: &station_ipc::iceoryx2::config::Config,
) -> anyhow::Result<()> {
    let nodes = list_nodes(config)?;
    if let Some(live) = nodes
        .iter()
        .find(|n| n.alive && n.name == ORCHESTRATOR_NODE)
    {
        bail!(
            "station {} is already run by orchestrator pid {}",
            station.path.display(),
            live.pid.unwrap_or(0)
        );
    }
    // Services of a killed orchestrator get SIGTERM from the kernel (parent-death signal); give
    // them the stop timeout to go, then make sure.
    let leftovers: Vec<i32> = nodes
        .iter()
        .filter(|n| {
            n.alive
                && split_process_name(&n.name).is_some_and(|(s, _)| station.service(s).is_some())
        })
        .filter_map(|n| n.pid)
        .collect();
    if !leftovers.is_empty() {
        println!(
            "orchestrator: stopping {} service process(es) left by an earlier run",
            leftovers.len()
        );
        for &pid in &leftovers {
            let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
        }
        let deadline = Instant::now() + station.stop_timeout;
        while Instant::now() < deadline && leftovers.iter().any(|&p| process_alive(p)) {
            std::thread::sleep(Duration::from_millis(20));
        }
        for &pid in &leftovers {
            if process_alive(pid) {
                let _ = kill(Pid::from_raw(pid), Signal::SIGKILL);
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let cleanup = remove_dead_nodes(config, None)?;
    if !cleanup.removed.is_empty() {
        println!(
            "orchestrator: removed stale resources of dead node(s): {}",
            cleanup.removed.join(", ")
        );
    }
    for failure in &cleanup.failed {
        eprintln!("orchestrator: warning: could not clean dead node {failure}");
    }
    Ok(())
}

/// After every process is gone: remove what is left and say so if anything still is.
pub(crate) fn finish_clean(station: &Station, config: &station_ipc::iceoryx2::config::Config) {
    if let Ok(cleanup) = remove_dead_nodes(config, None) {
        for failure in cleanup.failed {
            eprintln!("orchestrator: warning: could not clean dead node {failure}");
        }
    }
    if let Err(e) = resources::remove_domain_if_unused(config) {
        eprintln!("orchestrator: warning: {e}");
    }
    resources::remove_empty_dirs(&station.ipc_root);
    let shm = resources::shm_files(&station.ipc_prefix);
    let files = resources::root_files(&station.ipc_root, &station.ipc_prefix);
    if !shm.is_empty() || !files.is_empty() {
        eprintln!(
            "orchestrator: warning: {} shared-memory and {} iceoryx2 file(s) remain (another process of this station still runs?)",
            shm.len(),
            files.len()
        );
    } else {
        println!(
            "orchestrator: station {} stopped, no iceoryx2 file left",
            station.name
        );
    }
}

impl Supervisor<'_> {
    /// Node liveness, dead-node cleanup and memory accounting, a few times a second.
    pub(crate) fn check_resources(&mut self) {
        let prefix = self.station.ipc_prefix.clone();
        match list_nodes(&self.config) {
            Ok(nodes) => {
                for svc in &mut self.services {
                    if svc.state != SupervisedState::Ready || svc.pid == 0 {
                        continue;
                    }
                    let node = process_name(&svc.spec.name, svc.instance);
                    let alive = nodes
                        .iter()
                        .any(|n| n.alive && n.name == node && n.pid == Some(svc.pid as i32));
                    if !alive {
                        svc.set_error(
                            "process runs but its iceoryx2 node is gone".into(),
                            Instant::now(),
                        );
                    }
                }
                if nodes.iter().any(|n| !n.alive)
                    && let Ok(cleanup) = remove_dead_nodes(&self.config, None)
                    && !cleanup.removed.is_empty()
                {
                    println!(
                        "orchestrator: cleaned dead node(s): {}",
                        cleanup.removed.join(", ")
                    );
                }
            }
            Err(e) => eprintln!("orchestrator: warning: {e}"),
        }
        for svc in &mut self.services {
            svc.shm_mapped_bytes = if svc.pid > 0 {
                resources::mapped_shm_bytes(svc.pid as i32, &prefix)
            } else {
                0
            };
        }
        self.shm_total = resources::shm_files(&prefix)
            .iter()
            .map(|(_, size)| size)
            .sum();
    }
}
