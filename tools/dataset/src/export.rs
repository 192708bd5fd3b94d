//! Recorded episodes to a LeRobot v3.0 dataset (docs/architecture.md section 10).
//!
//! A recording holds every stream at its own rate and phase: the arm and hand at 1 kHz, targets
//! at the policy or teleop rate, each camera at its own 15 Hz. A LeRobot dataset is one row per
//! frame at a fixed fps, frame k at k / fps. So each episode is resampled onto that grid, with
//! the true stamps (not the order samples arrived in): frame k is at `t0 + k / fps`, where `t0`
//! is the first instant every state and camera stream has data (and a target is in force), and
//!
//! - a camera's image is its frame exposed nearest to that instant (a camera that drifts from
//!   the nominal rate repeats or skips a frame now and then; both are counted and reported; a
//!   camera with no frame within 1.5 periods of an instant ([`STOPPED_PERIODS`]: two or more
//!   frames in a row missing; one dropped frame is a repeat), or missing more than [`EDGE_S`] of
//!   the episode's start or end, fails the episode: it stopped);
//! - `observation.*` is the arm's and hand's state nearest to it (1 ms apart);
//! - `action` is the target in force over the frame's interval: the newest target stamped at or
//!   before the next frame's instant, `t0 + (k + 1) / fps`.
//!
//! What was recorded goes out as recorded, absolute: end-effector poses as position and
//! quaternion, joint angles. Relative actions are the trainer's business.

use episode_mcap::read::{self as recording, Recording};
use anyhow::{Context, bail};
use episode_store::{EpisodeMeta, Store};
use lerobot_dataset::{DatasetWriter, VectorFeature, VideoCodec, VideoFeature};
use serde::Serialize;
use station_msgs::{HAND_ACTUATED_NAMES, HAND_JOINT_NAMES};
use std::collections::BTreeMap;
use std::path::Path;

pub const STATE: &str = "observation.state";
pub const ARM_JOINTS: &str = "observation.arm_joints";
pub const HAND_JOINTS: &str = "observation.hand_joints";
pub const ACTION: &str = "action";
pub const ROBOT_TYPE: &str = "panda_tendon_hand";

/// How much of an episode's start or end a camera may miss (s): as much as a crash may lose.
pub const EDGE_S: f64 = 1.0;

/// A grid instant with no frame within this many periods means the camera stopped. One dropped
/// frame leaves the nearest frame up to one period (plus jitter) away: the neighbour is used
/// twice and counted as repeated. Two or more in a row missing fail the episode.
pub const STOPPED_PERIODS: f64 = 1.5;

pub fn image_key(camera: &str) -> String {
    format!("observation.images.{camera}")
}

/// Our export's side file, beside lerobot's: where each exported episode came from and how its
/// resampling went.
pub const EXPORT_NOTE_PATH: &str = "meta/station_export.json";

fn pose_names(prefix: &str) -> Vec<String> {
    ["x", "y", "z", "qx", "qy", "qz", "qw"]
        .iter()
        .map(|n| format!("{prefix}.{n}"))
        .collect()
}

/// The vector features, in the order `push_row` takes them.
pub fn vector_features() -> Vec<VectorFeature> {
    let hand = |prefix: &'static str| HAND_ACTUATED_NAMES.iter().map(move |n| format!("{prefix}.{n}"));
    vec![
        VectorFeature {
            key: STATE.into(),
            names: pose_names("ee").into_iter().chain(hand("hand")).collect(),
        },
        VectorFeature {
            key: ARM_JOINTS.into(),
            names: (1..=7).map(|i| format!("panda_joint{i}")).collect(),
        },
        VectorFeature {
            key: HAND_JOINTS.into(),
            names: HAND_JOINT_NAMES.iter().map(|n| n.to_string()).collect(),
        },
        VectorFeature {
            key: ACTION.into(),
            names: pose_names("ee_target").into_iter().chain(hand("hand_target")).collect(),
        },
    ]
}

#[derive(Debug, Clone, Serialize)]
pub struct CameraReport {
    pub camera: String,
    /// The largest |exposure - grid instant| of a frame used (ms).
    pub max_offset_ms: f64,
    /// Frames used twice or more (the camera ran slow or dropped one).
    pub repeated: u64,
    /// Frames never used between the first and last used (the camera ran fast).
    pub skipped: u64,
}

#[derive(Debug, Clone, Serialize)]
pub struct EpisodeReport {
    /// The episode in our store.
    pub source_episode: u32,
    pub source_file: String,
    /// Its index in the LeRobot dataset.
    pub episode_index: u64,
    pub task: String,
    pub frames: u64,
    /// Unix ns of frame 0.
    pub t0_unix_ns: u64,
    pub fps: u32,
    /// Largest |state stamp - grid instant| (ms).
    pub max_state_offset_ms: f64,
    pub cameras: Vec<CameraReport>,
    /// Set when the file was cut short (an interrupted recording): what stopped the read.
    pub cut_short: Option<String>,
}

/// Where each grid slot's image comes from: per camera, how many slots each frame (file order)
/// fills.
struct Plan {
    t0: u64,
    period_ns: f64,
    frames: usize,
    uses: Vec<Vec<u32>>,
}

impl Plan {
    fn instant(&self, k: usize) -> u64 {
        self.t0 + (k as f64 * self.period_ns).round() as u64
    }
}

fn plan(rec: &Recording, fps: u32, episode: u32) -> anyhow::Result<(Plan, Vec<CameraReport>)> {
    let path = rec.path.display();
    let need = |name: &str, first: Option<u64>, last: Option<u64>| {
        first.zip(last).with_context(|| format!("{path}: episode {episode}: no {name} recorded"))
    };
    let mut spans = vec![
        need("arm state", rec.arm.first(), rec.arm.last())?,
        need("hand state", rec.hand.first(), rec.hand.last())?,
    ];
    let targets = [
        need("arm target", rec.arm_target.first(), rec.arm_target.last())?,
        need("hand target", rec.hand_target.first(), rec.hand_target.last())?,
    ];
    if rec.cameras.is_empty() {
        bail!("{path}: episode {episode}: no camera frames recorded");
    }
    let period_ns = 1e9 / fps as f64;
    let (arm_first, arm_last) = spans[0];
    for (name, c) in &rec.cameras {
        let span = need(&format!("frame of camera {name}"), c.times.first().copied(), c.times.last().copied())?;
        // The episode is cut to the time every camera covers. A renderer or grabber behind the
        // states by a moment at the ends is normal (its last frames were still on their way at
        // the stop); one missing more than EDGE_S stopped, and would shorten the episode.
        let edge = (EDGE_S * 1e9).max(2.0 * period_ns);
        if span.0 as f64 > arm_first as f64 + edge || (span.1 as f64) < arm_last as f64 - edge {
            let s = |t: u64| (t as f64 - arm_first as f64) / 1e9;
            bail!(
                "{path}: episode {episode}: camera {name} has frames only from {:.3} s to {:.3} s of the {:.3} s episode: its stream stopped",
                s(span.0),
                s(span.1),
                s(arm_last)
            );
        }
        spans.push(span);
    }
    // Every state and camera stream has data from t0 on, and frame 0 has a target in force
    // (one stamped by the next frame's instant).
    let t0 = spans
        .iter()
        .map(|s| s.0)
        .chain(targets.iter().map(|s| s.0.saturating_sub(period_ns as u64)))
        .max()
        .unwrap_or(0);
    let t_end = spans.iter().map(|s| s.1).min().unwrap_or(0);
    if t_end < t0 {
        bail!("{path}: episode {episode}: its streams never overlap in time");
    }
    let frames = ((t_end - t0) as f64 / period_ns).floor() as usize + 1;
    let mut plan = Plan {
        t0,
        period_ns,
        frames,
        uses: Vec::new(),
    };
    let mut reports = Vec::new();
    for (name, c) in &rec.cameras {
        let mut count = vec![0u32; c.times.len()];
        let mut j = 0;
        let mut max_offset = 0u64;
        for k in 0..frames {
            let t = plan.instant(k);
            while j + 1 < c.times.len() && c.times[j + 1].abs_diff(t) <= c.times[j].abs_diff(t) {
                j += 1;
            }
            let off = c.times[j].abs_diff(t);
            if off as f64 > STOPPED_PERIODS * period_ns {
                bail!(
                    "{path}: episode {episode}: camera {name} has no frame within {:.0} ms of {:.3} s into the episode (nearest {:.0} ms away): its stream stopped",
                    STOPPED_PERIODS * period_ns / 1e6,
                    (t - t0) as f64 / 1e9,
                    off as f64 / 1e6
                );
            }
            max_offset = max_offset.max(off);
            count[j] += 1;
        }
        let first = count.iter().position(|&n| n > 0).unwrap_or(0);
        let last = count.iter().rposition(|&n| n > 0).unwrap_or(0);
        reports.push(CameraReport {
            camera: name.clone(),
            max_offset_ms: max_offset as f64 / 1e6,
            repeated: count.iter().map(|&n| n.saturating_sub(1) as u64).sum(),
            skipped: count[first..=last].iter().filter(|&&n| n == 0).count() as u64,
        });
        plan.uses.push(count);
    }
    Ok((plan, reports))
}

fn f32s(v: &[f64]) -> Vec<f32> {
    v.iter().map(|&x| x as f32).collect()
}

/// Exports `episodes` of `store` into a new LeRobot dataset at `out`. `progress` is told each
/// frame written (for a bar) as (episode ordinal, frames of it done, frames of it in all).
pub fn export(
    store: &Store,
    episodes: &[EpisodeMeta],
    out: &Path,
    fps: u32,
    codec: VideoCodec,
    mut progress: impl FnMut(usize, u64, u64),
) -> anyhow::Result<Vec<EpisodeReport>> {
    if episodes.is_empty() {
        bail!("no episodes to export");
    }
    // Pass one of every episode first: a bad one fails before anything is written.
    let mut recordings = Vec::new();
    let mut cameras: Option<BTreeMap<String, (u32, u32)>> = None;
    for m in episodes {
        let rec = Recording::read(&store.dir().join(&m.file))
            .with_context(|| format!("episode {}", m.index))?;
        let these: BTreeMap<String, (u32, u32)> = rec
            .cameras
            .iter()
            .map(|(n, c)| (n.clone(), (c.width, c.height)))
            .collect();
        match &cameras {
            None => cameras = Some(these),
            Some(c) if *c == these => {}
            Some(c) => bail!(
                "episode {}: cameras {these:?}, the episodes before have {c:?}: one dataset needs the same cameras at the same size",
                m.index
            ),
        }
        let (plan, reports) = plan(&rec, fps, m.index)?;
        recordings.push((rec, plan, reports));
    }
    let cameras = cameras.unwrap_or_default();
    let videos: Vec<VideoFeature> = cameras
        .iter()
        .map(|(n, (w, h))| VideoFeature {
            key: image_key(n),
            width: *w,
            height: *h,
        })
        .collect();
    let mut writer = DatasetWriter::create(out, fps, Some(ROBOT_TYPE), vector_features(), videos, codec)?;
    let mut reports = Vec::new();
    for (ordinal, (m, (rec, plan, cams))) in episodes.iter().zip(recordings).enumerate() {
        writer.begin_episode(&m.task)?;
        let mut max_state = 0u64;
        let total = plan.frames as u64;
        for k in 0..plan.frames {
            let t = plan.instant(k);
            let next = plan.instant(k + 1);
            let (ta, arm) = rec.arm.nearest(t).context("arm state")?;
            let (th, hand) = rec.hand.nearest(t).context("hand state")?;
            max_state = max_state.max(ta.abs_diff(t)).max(th.abs_diff(t));
            let (_, arm_target) = rec.arm_target.at_or_before(next).context("arm target")?;
            let (_, hand_target) = rec.hand_target.at_or_before(next).context("hand target")?;
            let state: Vec<f32> = f32s(&arm.ee).into_iter().chain(f32s(&hand.actuated)).collect();
            let action: Vec<f32> = f32s(&arm_target).into_iter().chain(f32s(&hand_target)).collect();
            writer.push_row(&[&state, &f32s(&arm.q), &f32s(&hand.joints), &action])?;
        }
        // Pass two: the frames, decoded as met, each written for the slots it fills.
        let bytes = recording::map(&rec.path)?;
        let index_of: BTreeMap<&str, usize> = rec
            .cameras
            .values()
            .enumerate()
            .map(|(i, c)| (c.topic.as_str(), i))
            .collect();
        let mut seen = vec![0usize; rec.cameras.len()];
        let mut written = 0u64;
        let mut failure: Option<anyhow::Error> = None;
        recording::for_each_message(&rec.path, &bytes, |topic, schema, _t, data| -> anyhow::Result<()> {
            let Some(&cam) = index_of.get(topic) else {
                return Ok(());
            };
            let n = seen[cam];
            seen[cam] += 1;
            let uses = plan.uses[cam].get(n).copied().unwrap_or(0);
            if uses == 0 {
                return Ok(());
            }
            let img = recording::decode_image(schema, data).with_context(|| format!("{}: {topic}", rec.path.display()))?;
            for _ in 0..uses {
                if let Err(e) = writer.push_image(cam, &img.rgb) {
                    failure.get_or_insert(e.into());
                    return Ok(());
                }
                written += 1;
                progress(ordinal, written / rec.cameras.len() as u64, total);
            }
            Ok(())
        })?;
        if let Some(e) = failure {
            writer.abort_episode();
            return Err(e.context(format!("episode {}", m.index)));
        }
        let summary = writer.end_episode().with_context(|| format!("episode {}", m.index))?;
        reports.push(EpisodeReport {
            source_episode: m.index,
            source_file: m.file.clone(),
            episode_index: summary.episode_index,
            task: m.task.clone(),
            frames: summary.frames,
            t0_unix_ns: plan.t0,
            fps,
            max_state_offset_ms: max_state as f64 / 1e6,
            cameras: cams,
            cut_short: rec.cut_short.clone(),
        });
    }
    writer.finish()?;
    let note = serde_json::json!({ "source": store.dir(), "episodes": reports });
    std::fs::write(out.join(EXPORT_NOTE_PATH), serde_json::to_string_pretty(&note)?)
        .with_context(|| format!("{}", out.join(EXPORT_NOTE_PATH).display()))?;
    Ok(reports)
}
