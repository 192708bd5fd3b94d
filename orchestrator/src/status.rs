//! `orchestrator status`: the running orchestrator's table, and `--topics`: every topic's rate,
//! age and drops, read in place.

use crate::{human_bytes, human_ns, load_station, with_cli_node};
use anyhow::bail;
use station_config::Station;
use station_ipc::Ipc;
use station_msgs::{
    OrchestratorStatus, ServiceState, ServiceStatus, Stamped, SupervisedState, SwapPhase,
    monotonic_ns,
};
use station_service::process_name;
use std::path::Path;
use std::time::{Duration, Instant};

/// Waits for the orchestrator's latest status (it publishes with history, so a new reader gets
/// the last table at once, or with its next publication).
pub fn fetch_status(
    ipc: &Ipc,
    station: &Station,
    timeout: Duration,
) -> anyhow::Result<OrchestratorStatus> {
    let sub = ipc.subscriber(&station_msgs::orchestrator_status())?;
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if let Some(sample) = sub.latest()? {
            return Ok(*sample);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    bail!(
        "no orchestrator is running station {} (no status within {} ms)",
        station.path.display(),
        timeout.as_millis()
    )
}

pub fn print_status(station_path: &Path, overlay: Option<&Path>) -> anyhow::Result<()> {
    let station = load_station(station_path, overlay)?;
    let status = with_cli_node(&station, "status", |ipc| {
        fetch_status(ipc, &station, Duration::from_secs(2))
    })?;
    print!("{}", format_status(&status, monotonic_ns()));
    Ok(())
}

/// The last error with how long ago it happened, so a start-up hiccup does not read as news.
fn last_error(s: &ServiceStatus) -> String {
    if s.last_error.as_str().is_empty() {
        String::new()
    } else if s.last_error_age_ns > 0 {
        format!("{} ago: {}", human_ns(s.last_error_age_ns), s.last_error)
    } else {
        s.last_error.as_str().to_string()
    }
}

pub fn format_status(status: &OrchestratorStatus, now_ns: u64) -> String {
    let mut out = format!(
        "station {}  orchestrator pid {}  up {}  shared memory {}\n",
        status.station,
        status.orchestrator_pid,
        human_ns(now_ns.saturating_sub(status.started_ns)),
        human_bytes(status.shm_total_bytes)
    );
    out += &format!(
        "{:<24} {:>7} {:<12} {:<12} {:>9} {:>8} {:>9} {:>10} {:>10} {:>8} {:>8} {:>9}  {}\n",
        "SERVICE",
        "PID",
        "STATE",
        "LIFECYCLE",
        "UPTIME",
        "RESTARTS",
        "RATE Hz",
        "LAT p50",
        "LAT p99",
        "MISSES",
        "LOST",
        "SHM",
        "LAST ERROR"
    );
    for s in status.services() {
        let state = SupervisedState::from_code(s.state).map_or("?", |s| s.label());
        // The process's own lifecycle state, from its heartbeat; none without a process.
        let lifecycle = if s.pid > 0 {
            ServiceState::from_code(s.lifecycle).map_or("?", |s| s.label())
        } else {
            "-"
        };
        let uptime = if s.started_ns > 0 {
            human_ns(now_ns.saturating_sub(s.started_ns))
        } else {
            "-".into()
        };
        let critical = if s.critical != 0 { "*" } else { "" };
        out += &format!(
            "{:<24} {:>7} {:<12} {:<12} {:>9} {:>8} {:>9.1} {:>10} {:>10} {:>8} {:>8} {:>9}  {}\n",
            format!("{}{critical}", s.name),
            if s.pid > 0 {
                s.pid.to_string()
            } else {
                "-".into()
            },
            state,
            lifecycle,
            uptime,
            s.restarts,
            s.loop_rate_hz,
            human_ns(s.latency_p50_ns),
            human_ns(s.latency_p99_ns),
            s.deadline_misses,
            s.samples_lost,
            human_bytes(s.shm_mapped_bytes),
            last_error(s)
        );
    }
    let p = &status.policy;
    if !p.service.as_str().is_empty() {
        out += &format!(
            "live policy: {} instance {} (pid {}) checkpoint {}\n",
            p.service,
            p.live_instance,
            if p.live_pid > 0 {
                p.live_pid.to_string()
            } else {
                "-".into()
            },
            p.checkpoint
        );
        if let Some(phase) = SwapPhase::from_code(p.swap_phase).filter(|&s| s != SwapPhase::Idle) {
            out += &format!(
                "swap in progress: {} instance {} (pid {}) checkpoint {}: {}\n",
                p.service,
                p.swap_instance,
                p.swap_pid,
                p.swap_checkpoint,
                phase.label()
            );
        }
    }
    out
}

/// What the monitor saw of one topic over its window.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct TopicReport {
    pub topic: String,
    pub samples: u64,
    pub rate_hz: f64,
    /// Age of the newest sample's own time stamp when the window ended.
    pub last_age_ns: Option<u64>,
    /// Sequence numbers skipped between consecutive samples: dropped on the way to this reader
    /// (its queue overflowed) or never sent.
    pub gaps: u64,
    /// Times the sequence went backwards: the publisher restarted.
    pub restarts: u64,
    pub payload_bytes: usize,
}

/// Counts samples, sequence gaps and age, reading every sample in place.
#[derive(Default)]
struct TopicTally {
    report: TopicReport,
    last_seq: Option<u64>,
    last_stamp_ns: u64,
}

impl TopicTally {
    fn see(&mut self, seq: u64, stamp_ns: u64, bytes: usize) {
        let r = &mut self.report;
        r.samples += 1;
        r.payload_bytes = bytes;
        match self.last_seq {
            Some(prev) if seq > prev + 1 => r.gaps += seq - prev - 1,
            // The orchestrator re-sends the latest executor control unchanged (same seq).
            Some(prev) if seq == prev => {}
            Some(prev) if seq < prev => r.restarts += 1,
            _ => {}
        }
        self.last_seq = Some(seq);
        self.last_stamp_ns = self.last_stamp_ns.max(stamp_ns);
    }
}

/// Drains one topic's subscriber (captured inside) into its tally.
type Poll = Box<dyn FnMut(&mut TopicTally) -> anyhow::Result<()>>;

/// One fixed-size topic being watched: its subscriber lives in `poll`.
struct Flow {
    topic: String,
    tally: TopicTally,
    poll: Poll,
}

fn flow<T>(ipc: &Ipc, topic: &station_msgs::Topic<T>) -> anyhow::Result<Flow>
where
    T: Stamped + core::fmt::Debug + station_ipc::iceoryx2::prelude::ZeroCopySend + 'static,
{
    let sub = ipc.subscriber(topic)?;
    Ok(Flow {
        topic: topic.name().to_string(),
        tally: TopicTally::default(),
        poll: Box::new(move |tally| {
            while let Some(s) = sub.receive()? {
                tally.see(s.seq(), s.stamp_ns(), size_of_val(&*s));
            }
            Ok(())
        }),
    })
}

/// Watches every topic of the station for `window`.
pub fn watch_topics(
    ipc: &Ipc,
    station: &Station,
    window: Duration,
) -> anyhow::Result<Vec<TopicReport>> {
    let mut frames = Vec::new();
    for (_, cam) in station.cameras() {
        frames.push((
            ipc.slice_subscriber(&station_msgs::camera_frame(&cam.name, cam.max_readers))?,
            TopicTally::default(),
        ));
    }
    // A swapped policy beats under its instance's name (`policy#3`).
    let live = fetch_status(ipc, station, Duration::from_millis(500))
        .ok()
        .map(|s| s.policy)
        .filter(|p| !p.service.as_str().is_empty());
    let mut beats = Vec::new();
    for svc in &station.services {
        let instance = live
            .filter(|p| p.service.as_str() == svc.name)
            .map_or(1, |p| p.live_instance);
        beats.push((
            ipc.subscriber(&station_msgs::heartbeat(&process_name(&svc.name, instance)))?,
            TopicTally::default(),
        ));
    }
    let status = ipc.subscriber(&station_msgs::orchestrator_status())?;
    let mut status_tally = TopicTally::default();
    // The fixed-size topics of the data flow (docs/architecture.md section 2), read in place like
    // the rest.
    let mut flows = vec![
        flow(ipc, &station_msgs::arm_state())?,
        flow(ipc, &station_msgs::arm_target())?,
        flow(ipc, &station_msgs::hand_state())?,
        flow(ipc, &station_msgs::hand_target())?,
        flow(ipc, &station_msgs::teleop_command())?,
        flow(ipc, &station_msgs::policy_request())?,
        flow(ipc, &station_msgs::policy_chunk())?,
        flow(ipc, &station_msgs::executor_control())?,
        flow(ipc, &station_msgs::executor_status())?,
        flow(ipc, &station_msgs::recorder_status())?,
    ];

    // The first receive may deliver history from before the window: skip it in the rate.
    let start = Instant::now();
    while start.elapsed() < window {
        for (sub, tally) in &mut frames {
            while let Some(frame) = sub.receive()? {
                let header = frame.user_header();
                tally.see(header.seq, header.stamp_ns(), frame.payload().len());
            }
        }
        for (sub, tally) in &mut beats {
            while let Some(beat) = sub.receive()? {
                tally.see(beat.seq(), beat.stamp_ns(), size_of_val(&*beat));
            }
        }
        while let Some(s) = status.receive()? {
            status_tally.see(s.seq(), s.stamp_ns(), size_of_val(&*s));
        }
        for f in &mut flows {
            (f.poll)(&mut f.tally)?;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let elapsed = start.elapsed().as_secs_f64();
    let now = monotonic_ns();
    let mut reports = Vec::new();
    let names = frames
        .iter()
        .map(|(s, t)| (s.topic().to_string(), t))
        .chain(beats.iter().map(|(s, t)| (s.topic().to_string(), t)))
        .chain(flows.iter().map(|f| (f.topic.clone(), &f.tally)))
        .chain(std::iter::once((status.topic().to_string(), &status_tally)));
    for (topic, tally) in names {
        let mut r = tally.report.clone();
        r.topic = topic;
        // Rate from the samples after the first (which may be history from before the window).
        r.rate_hz = r.samples.saturating_sub(1) as f64 / elapsed;
        r.last_age_ns = (tally.last_stamp_ns > 0).then(|| now.saturating_sub(tally.last_stamp_ns));
        reports.push(r);
    }
    Ok(reports)
}

pub fn print_topics(
    station_path: &Path,
    overlay: Option<&Path>,
    window_s: f64,
) -> anyhow::Result<()> {
    let station = load_station(station_path, overlay)?;
    let window = Duration::from_secs_f64(window_s.max(0.1));
    let reports = with_cli_node(&station, "topics", |ipc| {
        watch_topics(ipc, &station, window)
    })?;
    println!(
        "{:<36} {:>8} {:>9} {:>10} {:>6} {:>9} {:>10}",
        "TOPIC", "SAMPLES", "RATE Hz", "AGE", "GAPS", "RESTARTS", "PAYLOAD"
    );
    for r in reports {
        println!(
            "{:<36} {:>8} {:>9.1} {:>10} {:>6} {:>9} {:>10}",
            r.topic,
            r.samples,
            r.rate_hz,
            r.last_age_ns.map_or("-".into(), human_ns),
            r.gaps,
            r.restarts,
            human_bytes(r.payload_bytes as u64)
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tally_counts_gaps_and_restarts() {
        let mut t = TopicTally::default();
        for seq in [1, 2, 5, 6, 6, 0, 1] {
            t.see(seq, 10 + seq, 4);
        }
        assert_eq!(t.report.samples, 7);
        assert_eq!(t.report.gaps, 2);
        assert_eq!(t.report.restarts, 1);
    }

    #[test]
    fn the_table_says_how_old_the_last_error_is_and_how_many_misses() {
        let mut status = OrchestratorStatus {
            service_count: 2,
            ..Default::default()
        };
        status.services[0].name.set("camera_left");
        status.services[0].last_error.set("no frame for 200 ms");
        status.services[0].last_error_age_ns = 2_500_000_000;
        status.services[0].deadline_misses = 7;
        status.services[1].name.set("arm");
        let table = format_status(&status, monotonic_ns());
        let line = |name: &str| {
            table
                .lines()
                .find(|l| l.starts_with(name))
                .unwrap_or_else(|| panic!("{table}"))
                .to_string()
        };
        let cam = line("camera_left");
        assert!(cam.ends_with("2.50 s ago: no frame for 200 ms"), "{cam}");
        assert!(cam.contains(" 7 "), "{cam}");
        let arm = line("arm");
        assert!(!arm.contains("ago"), "no error, no age: {arm}");
        assert!(table.contains(" LIFECYCLE "), "{table}");
        assert!(
            !arm.contains("active"),
            "no process, no lifecycle state: {arm}"
        );
        status.services[1].pid = 42;
        status.services[1].lifecycle = ServiceState::Active as u32;
        let table = format_status(&status, monotonic_ns());
        let arm = table.lines().find(|l| l.starts_with("arm")).unwrap();
        assert!(arm.contains(" active "), "{arm}");
    }
}
