//! What `control-bench` and `station-cmd` share: loading a station file, a short-lived iceoryx2
//! node of their own with the station's settings, and small pose helpers.

use anyhow::Context;
use station_config::Station;
use station_ipc::Ipc;
use station_msgs::{EpisodeEvent, EpisodeEventKind, EpisodeEventOutcome, Pose, RecorderStatus};
use std::path::Path;
use std::time::{Duration, Instant};

/// Service binaries (and the orchestrator) are looked up beside this tool's own executable
/// first, as the orchestrator does: the tool drives the build it belongs to.
pub fn load_station(path: &Path) -> anyhow::Result<Station> {
    Ok(station_service::load_station(path, None)?)
}

/// [`load_station`] with an overlay laid over the file (the orchestrator's `--overlay`).
pub fn load_station_with(path: &Path, overlay: Option<&Path>) -> anyhow::Result<Station> {
    Ok(station_service::load_station(path, overlay)?)
}

/// This tool's node (`<what>_<pid>`); see [`station_service::with_tool_node`].
pub fn with_node<T>(
    station: &Station,
    what: &str,
    f: impl FnOnce(&Ipc) -> anyhow::Result<T>,
) -> anyhow::Result<T> {
    station_service::with_tool_node(station, what, f)
        .with_context(|| format!("station {}", station.path.display()))
}

/// Polls `sub` for its newest sample until `timeout`.
pub fn wait_latest<T: Copy + core::fmt::Debug + station_ipc::iceoryx2::prelude::ZeroCopySend>(
    sub: &station_ipc::Subscriber<T>,
    timeout: Duration,
) -> anyhow::Result<Option<T>> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = sub.latest()? {
            return Ok(Some(*s));
        }
        if Instant::now() >= deadline || station_ipc::shutdown::requested() {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// How long a client resends an episode event until the recorder's status answers it.
pub const EPISODE_EVENT_CONFIRM: Duration = Duration::from_secs(3);
const EPISODE_EVENT_RESEND: Duration = Duration::from_millis(250);

/// Sends `event` (stamped and numbered here) to the recorder, resending the same event until
/// `recorder/status` answers it; the recorder's status with a `Taken` outcome, or why not.
pub fn send_episode_event(ipc: &Ipc, mut event: EpisodeEvent) -> anyhow::Result<RecorderStatus> {
    let publisher = ipc.publisher(&station_msgs::episode_event())?;
    let statuses = ipc.subscriber(&station_msgs::recorder_status())?;
    event.stamp_ns = station_msgs::monotonic_ns();
    event.seq = u64::from(std::process::id());
    let kind = EpisodeEventKind::from_code(event.kind).map_or("?", |k| k.label());
    let start = Instant::now();
    let mut next_send = start;
    while start.elapsed() < EPISODE_EVENT_CONFIRM && !station_ipc::shutdown::requested() {
        if Instant::now() >= next_send {
            // The same event each time: the recorder handles each (stamp, seq) once.
            if let Err(e) = publisher.send(&event) {
                eprintln!("episode event not sent: {e}");
            }
            next_send += EPISODE_EVENT_RESEND;
        }
        while let Some(s) = statuses.receive()? {
            if (s.event_stamp_ns, s.event_seq) != (event.stamp_ns, event.seq) {
                continue;
            }
            let outcome = EpisodeEventOutcome::from_code(s.event_outcome);
            if outcome != Some(EpisodeEventOutcome::Taken) {
                anyhow::bail!(
                    "the recorder refused `episode {kind}`: {}",
                    outcome.map_or("unknown outcome", |o| o.label())
                );
            }
            return Ok(*s);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    anyhow::bail!(
        "no recorder/status/v1 answered `episode {kind}` within {} s: is a recorder running (a \
         [[service]] with a [service.recorder] table, `orchestrator status`)?",
        EPISODE_EVENT_CONFIRM.as_secs()
    )
}

/// Roll (about x), pitch (about y), yaw (about z), applied in that order (extrinsic x-y-z,
/// i.e. `q = qz(yaw) * qy(pitch) * qx(roll)`), to a unit quaternion (x, y, z, w).
pub fn rpy_to_quat(roll: f64, pitch: f64, yaw: f64) -> [f64; 4] {
    let (sr, cr) = (roll / 2.0).sin_cos();
    let (sp, cp) = (pitch / 2.0).sin_cos();
    let (sy, cy) = (yaw / 2.0).sin_cos();
    [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]
}

/// The inverse of [`rpy_to_quat`] (pitch in [-pi/2, pi/2]).
pub fn quat_to_rpy(q: [f64; 4]) -> [f64; 3] {
    let [x, y, z, w] = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

pub fn format_pose(p: &Pose) -> String {
    let [r, pi, y] = quat_to_rpy(p.orientation_xyzw);
    format!(
        "xyz [{:+.4} {:+.4} {:+.4}] m  rpy [{:+.3} {:+.3} {:+.3}] rad",
        p.position_m[0], p.position_m[1], p.position_m[2], r, pi, y
    )
}

/// "850 ns", "12.3 us", "4.56 ms", "1.20 s" (as `orchestrator status` prints them).
pub fn human_ns(ns: u64) -> String {
    match ns {
        0 => "0".into(),
        n if n < 1_000 => format!("{n} ns"),
        n if n < 1_000_000 => format!("{:.1} us", n as f64 / 1e3),
        n if n < 1_000_000_000 => format!("{:.2} ms", n as f64 / 1e6),
        n => format!("{:.2} s", n as f64 / 1e9),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpy_round_trips() {
        for rpy in [[0.0, 0.0, 0.0], [3.0, 0.2, -1.0], [-0.5, 1.2, 2.5]] {
            let q = rpy_to_quat(rpy[0], rpy[1], rpy[2]);
            let n: f64 = q.iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-12);
            let back = quat_to_rpy(q);
            for (a, b) in rpy.iter().zip(back) {
                assert!((a - b).abs() < 1e-9, "{rpy:?} -> {back:?}");
            }
        }
        // Pointing down (the Panda's usual grasp): roll pi.
        let q = rpy_to_quat(std::f64::consts::PI, 0.0, 0.0);
        assert!((q[0].abs() - 1.0).abs() < 1e-12);
    }
}
