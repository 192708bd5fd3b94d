//! A LeRobot v3.0 dataset of this station's layout (what `dataset export` writes: the
//! `observation.state` and `action` of [`crate::export`], optionally the joints, one video per
//! camera) into the episode folder: one MCAP episode per LeRobot episode, written by the
//! recorder's own file writer, so every dataset tool (label, curate, stats, split, export) takes
//! it as it takes a recorded one.
//!
//! Each row k becomes the arm's and hand's state and a camera frame per camera at k / fps, and
//! the row's action becomes the targets 1 ms later (the command that followed the observation),
//! so exporting an imported episode gives back its rows.

use crate::export::{ACTION, ARM_JOINTS, HAND_JOINTS, STATE};
use anyhow::{Context, bail};
use episode_store::{EpisodeMeta, Label, Store};
use lerobot_dataset::Dataset;
use episode_mcap::{ClockAnchor, EpisodeFile};
use station_config::RecorderCompression;
use station_msgs::{ArmState, ArmTarget, CameraFrameHeader, HandState, HandTarget, PixelFormat, Pose};
use std::path::Path;
use std::time::Duration;

/// The episodes made: (LeRobot episode, our index).
pub fn import(
    root: &Path,
    store: &Store,
    station: &str,
    label: Label,
    mut progress: impl FnMut(usize, usize),
) -> anyhow::Result<Vec<(u64, u32)>> {
    let ds = Dataset::open(root)?;
    let info_path = root.join("meta/info.json");
    let need = |key: &str, width: usize| -> anyhow::Result<()> {
        match ds.info.features.get(key) {
            Some(f) if f.width() == width && !f.is_video() => Ok(()),
            Some(f) => bail!("{}: feature `{key}` has shape {:?}; this station's layout has [{width}]", info_path.display(), f.shape),
            None => bail!(
                "{}: no feature `{key}`: import takes datasets of this station's layout (observation.state [23]: end-effector position, quaternion x y z w, 16 hand joints; action [23] likewise)",
                info_path.display()
            ),
        }
    };
    need(STATE, 23)?;
    need(ACTION, 23)?;
    let has_arm_joints = ds.info.features.get(ARM_JOINTS).is_some_and(|f| f.width() == 7);
    let has_hand_joints = ds.info.features.get(HAND_JOINTS).is_some_and(|f| f.width() == 20);
    let cameras: Vec<(String, String)> = ds
        .info
        .video_keys()
        .into_iter()
        .map(|k| (k.strip_prefix("observation.images.").unwrap_or(&k).replace('.', "_"), k))
        .collect();
    let frames = ds.frames()?;
    let period_ns = 1e9 / ds.info.fps as f64;
    let mut made = Vec::new();
    for (n, ep) in ds.episodes.iter().enumerate() {
        progress(n, ds.episodes.len());
        // Every camera's frames first: a bad video fails before the episode exists.
        let mut videos = Vec::new();
        for (_, key) in &cameras {
            let f = &ds.info.features[key];
            videos.push((f.shape[1] as u32, f.shape[0] as u32, ds.video_frames(n, key)?));
        }
        let index = store.next_index()?;
        let anchor = ClockAnchor::now();
        // Monotonic stamps from 1 s, so none is zero.
        let t = |k: u64| 1_000_000_000 + (k as f64 * period_ns).round() as u64;
        let meta = EpisodeMeta {
            task_note: format!("imported from {} episode {}", root.display(), ep.episode_index),
            operator: "lerobot-import".into(),
            ..EpisodeMeta::recording(
                index,
                station,
                ep.tasks.first().map_or("", String::as_str),
                anchor.to_unix(t(0)),
                t(0),
            )
        };
        let mut file = EpisodeFile::create(store, meta, RecorderCompression::Zstd, Duration::from_secs(1), anchor)?;
        let f64s = |v: &[f32]| -> Vec<f64> { v.iter().map(|&x| x as f64).collect() };
        let pose = |v: &[f64]| Pose {
            position_m: [v[0], v[1], v[2]],
            orientation_xyzw: [v[3], v[4], v[5], v[6]],
        };
        for k in 0..ep.length {
            let row = (ep.dataset_from_index + k) as usize;
            let ts = t(k);
            let state = f64s(frames.row(STATE, row).context("state row")?);
            let action = f64s(frames.row(ACTION, row).context("action row")?);
            let mut arm = ArmState {
                seq: k,
                stamp_ns: ts,
                ee_in_base: pose(&state[..7]),
                ..Default::default()
            };
            if has_arm_joints {
                arm.q_rad.copy_from_slice(&f64s(frames.row(ARM_JOINTS, row).unwrap()));
            }
            let mut hand = HandState {
                seq: k,
                stamp_ns: ts,
                ..Default::default()
            };
            hand.actuated_rad.copy_from_slice(&state[7..]);
            if has_hand_joints {
                hand.joints_rad.copy_from_slice(&f64s(frames.row(HAND_JOINTS, row).unwrap()));
            }
            file.write_json(station_msgs::names::ARM_STATE, k, ts, ts, &arm)?;
            file.write_json(station_msgs::names::HAND_STATE, k, ts, ts, &hand)?;
            for ((cam, _), (w, h, v)) in cameras.iter().zip(&videos) {
                let header = CameraFrameHeader {
                    seq: k,
                    exposure_ns: ts,
                    publish_ns: ts,
                    source_start_ns: 1,
                    width: *w,
                    height: *h,
                    stride: w * 3,
                    pixel_format: PixelFormat::Rgb8 as u32,
                };
                file.write_frame(&format!("camera/{cam}/frame/v1"), &header, &v[k as usize], ts, cam)?;
            }
            let tt = ts + 1_000_000;
            let target = ArmTarget {
                seq: k,
                stamp_ns: tt,
                ee_target_in_base: pose(&action[..7]),
                ..Default::default()
            };
            let mut hand_target = HandTarget {
                seq: k,
                stamp_ns: tt,
                ..Default::default()
            };
            hand_target.actuated_rad.copy_from_slice(&action[7..]);
            file.write_json(station_msgs::names::ARM_TARGET, k, tt, tt, &target)?;
            file.write_json(station_msgs::names::HAND_TARGET, k, tt, tt, &hand_target)?;
        }
        let mut meta = file.finish(store, None)?;
        if label != Label::Unlabelled {
            meta.label = label;
            meta.label_note = "as imported".into();
            store.save(&meta)?;
        }
        made.push((ep.episode_index, index));
    }
    Ok(made)
}
