//! `dataset export`: an episode written by the recorder's own file writer (streams at their own
//! rates and phases, one camera running fast, one recorded as JPEG) comes out as a LeRobot
//! v3.0 dataset whose every row and frame is the recorded sample nearest its instant.

use episode_store::{EpisodeMeta, FileStatus, Label, Store};
use episode_mcap::{ClockAnchor, EpisodeFile};
use station_config::RecorderCompression;
use station_msgs::{ArmState, ArmTarget, CameraFrameHeader, HandState, HandTarget, PixelFormat, Pose};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dataset-export-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

const W: u32 = 64;
const H: u32 = 48;
/// Monotonic ns of the episode's start.
const START: u64 = 5_000_000_000;
const MS: u64 = 1_000_000;

/// The grey level that identifies a camera frame: far enough apart that a codec's error cannot
/// turn one frame into its neighbour.
fn level(camera: usize, seq: u64) -> u8 {
    (20 + (seq * 23 + camera as u64 * 61) % 200) as u8
}

fn image(camera: usize, seq: u64) -> Vec<u8> {
    let v = level(camera, seq);
    (0..W * H).flat_map(|_| [v, 255 - v, v / 2]).collect()
}

fn arm_at(i: u64) -> ArmState {
    let t = i as f64 * 1e-3;
    let mut q = [0.0; 7];
    for (j, x) in q.iter_mut().enumerate() {
        *x = 0.1 * j as f64 + 0.2 * (t + j as f64).sin();
    }
    ArmState {
        seq: i,
        stamp_ns: START + i * MS,
        q_rad: q,
        ee_in_base: Pose {
            position_m: [0.4 + 0.05 * t, -0.1 + 0.01 * (3.0 * t).sin(), 0.3],
            orientation_xyzw: [0.0, (0.1 * t).sin(), 0.0, (0.1 * t).cos()],
        },
        ..Default::default()
    }
}

fn hand_at(i: u64) -> HandState {
    let t = i as f64 * 1e-3;
    let mut s = HandState {
        seq: i,
        stamp_ns: START + i * MS,
        ..Default::default()
    };
    for (j, x) in s.actuated_rad.iter_mut().enumerate() {
        *x = 0.5 + 0.3 * (t + 0.1 * j as f64).sin();
    }
    for (j, x) in s.joints_rad.iter_mut().enumerate() {
        *x = 0.4 + 0.2 * (t - 0.1 * j as f64).cos();
    }
    s
}

/// Targets at 15 Hz, 10 ms after each frame grid instant of the executor's own clock.
fn target_time(n: u64) -> u64 {
    START + 10 * MS + n * 1_000_000_000 / 15
}

fn arm_target(n: u64) -> ArmTarget {
    ArmTarget {
        seq: n,
        stamp_ns: target_time(n),
        ee_target_in_base: Pose {
            position_m: [0.4 + 0.001 * n as f64, 0.0, 0.3 - 0.0005 * n as f64],
            orientation_xyzw: [0.0, 0.0, (0.01 * n as f64).sin(), (0.01 * n as f64).cos()],
        },
        ..Default::default()
    }
}

fn hand_target(n: u64) -> HandTarget {
    let mut t = HandTarget {
        seq: n,
        stamp_ns: target_time(n),
        ..Default::default()
    };
    for (j, x) in t.actuated_rad.iter_mut().enumerate() {
        *x = 0.01 * (n + j as u64) as f64;
    }
    t
}

/// Camera exposure times: (phase, period) per camera; `overhead` runs 2 % fast.
const CAMERAS: [(&str, u64, u64); 3] = [
    ("overhead", 7 * MS, 65_359_477),
    ("wrist_bottom", 31 * MS, 66_666_667),
    ("wrist_top", 3 * MS, 66_666_667),
];

fn exposure(camera: usize, seq: u64) -> u64 {
    let (_, phase, period) = CAMERAS[camera];
    // A little jitter, as a grabber has.
    START + phase + seq * period + (seq * 7919 % 5) * MS / 2
}

const SECONDS: u64 = 3;

fn record(store: &Store, index: u32, stop_camera_at: Option<u64>) -> EpisodeMeta {
    let meta = EpisodeMeta {
        scene: Some("bread".into()),
        sim_seed: Some(3),
        operator: "ana".into(),
        ..EpisodeMeta::recording(index, "test", "Pick up the bread and place it in the container", 0, START)
    };
    let anchor = ClockAnchor {
        monotonic_ns: 0,
        unix_ns: 1_700_000_000_000_000_000,
    };
    let mut f = EpisodeFile::create(store, meta, RecorderCompression::Zstd, Duration::from_secs(1), anchor)
        .expect("episode file");
    // Every stream in time order, as the recorder would have met them.
    let mut events: Vec<(u64, u8, u64)> = Vec::new();
    for i in 0..SECONDS * 1000 {
        events.push((START + i * MS, 0, i));
    }
    let mut n = 0;
    while target_time(n) < START + SECONDS * 1_000_000_000 {
        events.push((target_time(n), 1, n));
        n += 1;
    }
    for cam in 0..3 {
        let mut seq = 0;
        while exposure(cam, seq) < START + SECONDS * 1_000_000_000 {
            if stop_camera_at.is_none_or(|s| cam != 2 || exposure(cam, seq) < START + s * MS) {
                events.push((exposure(cam, seq), 2 + cam as u8, seq));
            }
            seq += 1;
        }
    }
    events.sort();
    for (t, kind, i) in events {
        let rx = t + MS / 10;
        match kind {
            0 => {
                f.write_json("arm/state/v1", i, rx, t, &arm_at(i)).unwrap();
                f.write_json("hand/state/v1", i, rx, t, &hand_at(i)).unwrap();
            }
            1 => {
                f.write_json("arm/target/v1", i, rx, t, &arm_target(i)).unwrap();
                f.write_json("hand/target/v1", i, rx, t, &hand_target(i)).unwrap();
            }
            _ => {
                let cam = (kind - 2) as usize;
                let name = CAMERAS[cam].0;
                let header = CameraFrameHeader {
                    seq: i,
                    exposure_ns: t,
                    publish_ns: t + MS,
                    source_start_ns: 1,
                    width: W,
                    height: H,
                    stride: W * 3,
                    pixel_format: PixelFormat::Rgb8 as u32,
                };
                let topic = format!("camera/{name}/frame/v1");
                let px = image(cam, i);
                if name == "overhead" {
                    let mut jpeg = Vec::new();
                    jpeg_encoder::Encoder::new(&mut jpeg, 95)
                        .encode(&px, W as u16, H as u16, jpeg_encoder::ColorType::Rgb)
                        .unwrap();
                    f.write_jpeg(&topic, &header, &jpeg, rx, name).unwrap();
                } else {
                    f.write_frame(&topic, &header, &px, rx, name).unwrap();
                }
            }
        }
    }
    let mut meta = f.finish(store, None).expect("finish");
    meta.label = Label::Success;
    store.save(&meta).unwrap();
    meta
}

fn dataset_bin() -> &'static str {
    env!("CARGO_BIN_EXE_dataset")
}

fn run(args: &[&str]) -> (bool, String) {
    let out = Command::new(dataset_bin()).args(args).output().expect("dataset runs");
    let text = String::from_utf8_lossy(&out.stdout).to_string() + &String::from_utf8_lossy(&out.stderr);
    (out.status.success(), text)
}

fn nearest_ms(t_mono: u64) -> u64 {
    ((t_mono - START) as f64 / MS as f64).round() as u64
}

#[test]
fn an_episode_exports_with_every_row_and_frame_nearest_its_instant() {
    let dir = temp_dir("ok");
    let store = Store::open(&dir).unwrap();
    record(&store, 1, None);
    let out = dir.join("lerobot");
    let (ok, text) = run(&["--dir", dir.to_str().unwrap(), "export", out.to_str().unwrap()]);
    assert!(ok, "{text}");
    assert!(text.contains("episode 1 -> 0"), "{text}");

    let ds = lerobot_dataset::Dataset::open(&out).expect("the export opens");
    assert_eq!(ds.info.codebase_version, "v3.0");
    assert_eq!(ds.info.fps, 15);
    assert_eq!(ds.tasks, vec!["Pick up the bread and place it in the container"]);
    let frames = ds.frames().expect("rows check out");
    let note: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/station_export.json")).unwrap()).unwrap();
    let t0_unix = note["episodes"][0]["t0_unix_ns"].as_u64().unwrap();
    let t0 = t0_unix - 1_700_000_000_000_000_000;
    // t0: the first instant every state and camera has data (here the last camera's first
    // frame; the first target, 10 ms in, is in force by the next instant).
    let first_frames = (0..3).map(|c| exposure(c, 0)).max().unwrap();
    assert_eq!(t0, first_frames);
    // Every instant up to the end of the shortest stream.
    let end = (0..3)
        .map(|c| {
            let mut s = 0;
            while exposure(c, s + 1) < START + SECONDS * 1_000_000_000 {
                s += 1;
            }
            exposure(c, s)
        })
        .min()
        .unwrap()
        .min(START + (SECONDS * 1000 - 1) * MS);
    let expected_frames = ((end - t0) as f64 / (1e9 / 15.0)).floor() as usize + 1;
    assert_eq!(frames.len, expected_frames);
    assert!(frames.len > 35, "{}", frames.len);

    let instant = |k: usize| t0 + (k as f64 * 1e9 / 15.0).round() as u64;
    for k in 0..frames.len {
        let t = instant(k);
        let arm = arm_at(nearest_ms(t));
        let hand = hand_at(nearest_ms(t));
        let state = frames.row("observation.state", k).unwrap();
        let mut want: Vec<f32> = arm.ee_in_base.position_m.iter().chain(&arm.ee_in_base.orientation_xyzw).map(|&x| x as f32).collect();
        want.extend(hand.actuated_rad.iter().map(|&x| x as f32));
        assert_eq!(state, &want[..], "state of frame {k}");
        let joints: Vec<f32> = arm.q_rad.iter().map(|&x| x as f32).collect();
        assert_eq!(frames.row("observation.arm_joints", k).unwrap(), &joints[..]);
        let hj: Vec<f32> = hand.joints_rad.iter().map(|&x| x as f32).collect();
        assert_eq!(frames.row("observation.hand_joints", k).unwrap(), &hj[..]);
        // The target in force over [t_k, t_k+1): the newest stamped at or before t_k+1.
        let next = instant(k + 1);
        let n = (0..).take_while(|&n| target_time(n) <= next).last().unwrap();
        let (at, ht) = (arm_target(n), hand_target(n));
        let mut want: Vec<f32> = at.ee_target_in_base.position_m.iter().chain(&at.ee_target_in_base.orientation_xyzw).map(|&x| x as f32).collect();
        want.extend(ht.actuated_rad.iter().map(|&x| x as f32));
        assert_eq!(frames.row("action", k).unwrap(), &want[..], "action of frame {k}");
        assert!((frames.timestamp[k] as f64 - k as f64 / 15.0).abs() < 1e-6);
    }

    // Each decoded video frame is the recorded frame exposed nearest its instant.
    let mut repeats = BTreeMap::new();
    for (cam, (name, _, _)) in CAMERAS.iter().enumerate() {
        let key = format!("observation.images.{name}");
        let video = ds.video_frames(0, &key).expect("video decodes");
        assert_eq!(video.len(), frames.len);
        let mut used = Vec::new();
        for (k, f) in video.iter().enumerate() {
            let t = instant(k);
            let seq = (0..200).min_by_key(|&s| exposure(cam, s).abs_diff(t)).unwrap();
            used.push(seq);
            let mean_r = f.chunks_exact(3).map(|p| p[0] as f64).sum::<f64>() / (W * H) as f64;
            let want = level(cam, seq) as f64;
            assert!((mean_r - want).abs() < 4.0, "{name} frame {k}: red {mean_r:.1}, recorded frame {seq} has {want}");
        }
        used.dedup();
        repeats.insert(*name, frames.len - used.len());
    }
    // The fast camera skipped a frame and the reports say so; the others are one to one.
    let cams = note["episodes"][0]["cameras"].as_array().unwrap();
    let overhead = cams.iter().find(|c| c["camera"] == "overhead").unwrap();
    assert!(overhead["skipped"].as_u64().unwrap() >= 1, "{overhead}");
    assert_eq!(repeats["wrist_top"], 0);

    // Statistics of every feature, with lerobot's keys.
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("meta/stats.json")).unwrap()).unwrap();
    for key in ["observation.state", "action", "observation.images.wrist_top", "timestamp", "index"] {
        for s in ["min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"] {
            assert!(stats[key][s].is_array(), "stats {key} {s}");
        }
    }
    assert_eq!(stats["observation.state"]["count"][0].as_u64().unwrap() as usize, frames.len);
    assert_eq!(stats["observation.images.wrist_top"]["mean"].as_array().unwrap().len(), 3);

    // The checker agrees, and nothing is ever written over.
    let (ok, text) = run(&["check", out.to_str().unwrap()]);
    assert!(ok && text.contains("ok"), "{text}");
    let (ok, text) = run(&["--dir", dir.to_str().unwrap(), "export", out.to_str().unwrap()]);
    assert!(!ok && text.contains("never written over"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_camera_that_stopped_fails_the_export_by_name_and_writes_nothing() {
    let dir = temp_dir("stopped");
    let store = Store::open(&dir).unwrap();
    record(&store, 1, Some(1500));
    let out = dir.join("lerobot");
    let (ok, text) = run(&["--dir", dir.to_str().unwrap(), "export", out.to_str().unwrap()]);
    assert!(!ok, "{text}");
    assert!(text.contains("camera wrist_top") && text.contains("stopped"), "{text}");
    assert!(!out.exists(), "nothing written");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn no_training_data_is_a_clear_error() {
    let dir = temp_dir("none");
    let store = Store::open(&dir).unwrap();
    let mut m = record(&store, 1, None);
    m.label = Label::Failure;
    store.save(&m).unwrap();
    let out = dir.join("lerobot");
    let (ok, text) = run(&["--dir", dir.to_str().unwrap(), "export", out.to_str().unwrap()]);
    assert!(!ok && text.contains("no training data"), "{text}");
    // Named explicitly, it exports all the same.
    let (ok, text) = run(&["--dir", dir.to_str().unwrap(), "export", out.to_str().unwrap(), "--episode", "1"]);
    assert!(ok, "{text}");
    let _ = std::fs::remove_dir_all(&dir);
    let _: &Path = &out;
}

#[test]
fn an_export_imports_back_into_episodes_that_export_to_the_same_rows() {
    let dir = temp_dir("roundtrip");
    let store = Store::open(&dir).unwrap();
    record(&store, 1, None);
    let first = dir.join("first");
    let (ok, text) = run(&["--dir", dir.to_str().unwrap(), "export", first.to_str().unwrap()]);
    assert!(ok, "{text}");

    let imported = dir.join("imported");
    let (ok, text) = run(&["--dir", imported.to_str().unwrap(), "import", first.to_str().unwrap(), "--label", "success"]);
    assert!(ok && text.contains("LeRobot episode 0 -> episode 1"), "{text}");
    let meta = Store::open(&imported).unwrap().load(1).unwrap();
    assert_eq!(meta.task, "Pick up the bread and place it in the container");
    assert_eq!((meta.status, meta.label), (FileStatus::Complete, Label::Success));

    let second = dir.join("second");
    let (ok, text) = run(&["--dir", imported.to_str().unwrap(), "export", second.to_str().unwrap()]);
    assert!(ok, "{text}");
    let (a, b) = (
        lerobot_dataset::Dataset::open(&first).unwrap(),
        lerobot_dataset::Dataset::open(&second).unwrap(),
    );
    let (fa, fb) = (a.frames().unwrap(), b.frames().unwrap());
    assert_eq!(fa.len, fb.len);
    for key in ["observation.state", "observation.arm_joints", "observation.hand_joints", "action"] {
        assert_eq!(fa.vectors[key], fb.vectors[key], "{key}");
    }
    assert_eq!(a.tasks, b.tasks);
    for key in a.info.video_keys() {
        let (va, vb) = (a.video_frames(0, &key).unwrap(), b.video_frames(0, &key).unwrap());
        for (k, (x, y)) in va.iter().zip(&vb).enumerate() {
            let mse = x.iter().zip(y).map(|(p, q)| (*p as f64 - *q as f64).powi(2)).sum::<f64>() / x.len() as f64;
            let psnr = 10.0 * (255.0f64.powi(2) / mse.max(1e-9)).log10();
            assert!(psnr > 35.0, "{key} frame {k}: PSNR {psnr:.1} dB after a second encode");
        }
    }

    // A dataset of another layout is refused by feature name, and nothing is imported.
    std::fs::write(
        first.join("meta/info.json"),
        std::fs::read_to_string(first.join("meta/info.json")).unwrap().replace("\"action\"", "\"action.joints\""),
    )
    .unwrap();
    let other = dir.join("other");
    let (ok, text) = run(&["--dir", other.to_str().unwrap(), "import", first.to_str().unwrap()]);
    assert!(!ok && text.contains("no feature `action`"), "{text}");
    assert!(Store::open(&other).unwrap().indexes().unwrap().is_empty());
    let _ = std::fs::remove_dir_all(&dir);
}
