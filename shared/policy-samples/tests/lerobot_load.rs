//! Episodes read back from a LeRobot v3.0 dataset of the station's layout (as `dataset export`
//! writes one), and their samples.

use lerobot_dataset::{DatasetWriter, VectorFeature, VideoCodec, VideoFeature};
use policy_samples::lerobot::{ACTION, LoadError, STATE, load};
use policy_samples::{Horizons, Stats, sample_refs};
use std::path::{Path, PathBuf};

const CAMERA: &str = "observation.images.wrist_top";
const SIZE: u32 = 16;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("policy-samples-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Episodes of `lengths` frames: the end effector 1 cm further along x each frame, its target
/// 2 cm ahead, hand joints at frame / 10, a grey camera image as bright as 10 x frame.
fn write(root: &Path, lengths: &[usize], with_camera: bool) {
    let names = |p: &str| (0..23).map(|i| format!("{p}{i}")).collect();
    let videos = if with_camera {
        vec![VideoFeature {
            key: CAMERA.into(),
            width: SIZE,
            height: SIZE,
        }]
    } else {
        vec![]
    };
    let mut w = DatasetWriter::create(
        root,
        15,
        Some("panda_tendon_hand"),
        vec![
            VectorFeature {
                key: STATE.into(),
                names: names("s"),
            },
            VectorFeature {
                key: ACTION.into(),
                names: names("a"),
            },
        ],
        videos,
        VideoCodec::H264,
    )
    .unwrap();
    for &n in lengths {
        w.begin_episode("bread").unwrap();
        for k in 0..n {
            let row = |x: f32, hand: f32| {
                let mut r = vec![x, 0.0, 0.3, 0.0, 0.0, 0.0, 1.0];
                r.extend([hand; 16]);
                r
            };
            let (s, a) = (
                row(0.01 * k as f32, k as f32 / 10.0),
                row(0.01 * k as f32 + 0.02, 0.5),
            );
            w.push_row(&[&s, &a]).unwrap();
            if with_camera {
                w.push_image(0, &vec![(10 * k) as u8; (SIZE * SIZE * 3) as usize])
                    .unwrap();
            }
        }
        w.end_episode().unwrap();
    }
    w.finish().unwrap();
}

#[test]
fn a_dataset_loads_as_episodes_whose_samples_are_relative() {
    let root = temp_dir("ok");
    write(&root, &[6, 9], true);
    let episodes = load(&root, &[CAMERA.to_string()]).unwrap();
    assert_eq!(
        episodes.iter().map(|e| e.len()).collect::<Vec<_>>(),
        vec![6, 9]
    );
    let e = &episodes[1];
    assert_eq!(e.index, 1);
    assert_eq!((e.cameras[0].width, e.cameras[0].height), (16, 16));
    // H.264 at crf 18 is near-lossless on a flat grey image.
    let mean = |f: &[u8]| f.iter().map(|&v| v as f64).sum::<f64>() / f.len() as f64;
    for (k, frame) in e.cameras[0].frames.iter().enumerate() {
        assert!(
            (mean(frame) - (10 * k) as f64).abs() < 2.0,
            "frame {k}: {}",
            mean(frame)
        );
    }
    let s = e.sample(4, Horizons::MIMIC_ONE);
    // One frame back is 1 cm behind along x; the first target 2 cm ahead.
    assert!((s.state[0][0] + 0.01).abs() < 1e-6, "{:?}", s.state[0]);
    assert!((s.action[0][0] - 0.02).abs() < 1e-6, "{:?}", s.action[0]);
    assert!((s.state[1][9] - 0.4).abs() < 1e-6);
    assert_eq!(s.action_is_pad.iter().filter(|p| !**p).count(), 5);
    assert!((mean(s.images[1][0]) - 40.0).abs() < 2.0);
    let refs = sample_refs(&episodes);
    assert_eq!(refs.len(), 15);
    let stats = Stats::over(&episodes, &refs, Horizons::MIMIC_ONE).unwrap();
    assert!(
        (stats.action.min[0] - 0.02).abs() < 1e-6 && (stats.action.max[0] - 0.10).abs() < 1e-6,
        "{stats:?}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

#[test]
fn a_missing_camera_or_feature_is_named() {
    let root = temp_dir("missing");
    write(&root, &[3], false);
    let e = load(&root, &[CAMERA.to_string()]).unwrap_err();
    assert!(matches!(e, LoadError::MissingFeature { .. }), "{e}");
    assert!(e.to_string().contains(CAMERA), "{e}");
    // Without cameras it loads (a state-only policy's data).
    assert_eq!(load(&root, &[]).unwrap()[0].len(), 3);
    let _ = std::fs::remove_dir_all(&root);
}
