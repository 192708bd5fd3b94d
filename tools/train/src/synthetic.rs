//! A small generated LeRobot dataset of this station's layout, for the trainer's tests and for
//! trying the trainer without recordings: in each episode the end effector reaches from a random
//! start to a goal while the hand closes; the overhead camera shows the goal as a bright square,
//! the wrist cameras a square that follows the end effector. The action depends on what the
//! images show, so a policy can learn it.

use std::path::Path;

use lerobot_dataset::{DatasetWriter, LeRobotError, VectorFeature, VideoCodec, VideoFeature};
use policy_samples::augment::uniform;
use rand_core::SeedableRng;
use rand_xoshiro::SplitMix64;
use station_msgs::HAND_ACTUATED;

#[derive(Debug, Clone)]
pub struct SyntheticSpec {
    pub episodes: usize,
    pub frames: usize,
    /// Square images of this side.
    pub side: u32,
    /// The policy's camera names; the first shows the goal, the others the end effector.
    pub cameras: Vec<String>,
    pub seed: u64,
}

fn pose_names(prefix: &str) -> Vec<String> {
    ["x", "y", "z", "qx", "qy", "qz", "qw"]
        .iter()
        .map(|n| format!("{prefix}.{n}"))
        .chain((0..HAND_ACTUATED).map(|i| format!("{prefix}.hand{i}")))
        .collect()
}

/// A square of `level` around `(u, v)` (in [0, 1]) on a grey image.
fn square(side: u32, u: f64, v: f64, level: u8) -> Vec<u8> {
    let s = side as i64;
    let (cx, cy) = ((u * s as f64) as i64, (v * s as f64) as i64);
    let r = (s / 8).max(1);
    let mut img = vec![60u8; (s * s * 3) as usize];
    for y in (cy - r).max(0)..(cy + r).min(s) {
        for x in (cx - r).max(0)..(cx + r).min(s) {
            let i = ((y * s + x) * 3) as usize;
            img[i..i + 3].copy_from_slice(&[level, 255 - level / 2, level / 3]);
        }
    }
    img
}

/// Writes the dataset at `root` (which must not hold one yet); H.264 through ffmpeg.
pub fn write_dataset(root: &Path, spec: &SyntheticSpec) -> Result<(), LeRobotError> {
    let videos = spec
        .cameras
        .iter()
        .map(|c| VideoFeature {
            key: format!("observation.images.{c}"),
            width: spec.side,
            height: spec.side,
        })
        .collect();
    let vectors = vec![
        VectorFeature {
            key: policy_samples::lerobot::STATE.into(),
            names: pose_names("ee"),
        },
        VectorFeature {
            key: policy_samples::lerobot::ACTION.into(),
            names: pose_names("ee_target"),
        },
    ];
    let mut w = DatasetWriter::create(root, 15, Some("panda_tendon_hand"), vectors, videos, VideoCodec::H264)?;
    let mut rng = SplitMix64::seed_from_u64(spec.seed);
    for _ in 0..spec.episodes {
        w.begin_episode("Reach the goal")?;
        let start = [0.35 + 0.1 * uniform(&mut rng), -0.1 + 0.2 * uniform(&mut rng), 0.3];
        let goal = [0.35 + 0.2 * uniform(&mut rng), -0.15 + 0.3 * uniform(&mut rng), 0.15];
        let yaw: f64 = -0.3 + 0.6 * uniform(&mut rng);
        let n = spec.frames.max(2);
        let mut observed = start;
        for k in 0..n {
            let a = (k as f64 / (0.7 * n as f64)).min(1.0);
            let target: Vec<f64> = (0..3).map(|i| start[i] + (goal[i] - start[i]) * a).collect();
            // The arm follows its target with a lag, as an impedance controller does.
            for i in 0..3 {
                observed[i] += 0.5 * (target[i] - observed[i]);
            }
            let q = [0.0, 0.0, (yaw * a / 2.0).sin(), (yaw * a / 2.0).cos()];
            let hand = |close: f64| (0..HAND_ACTUATED).map(move |j| (close * (0.4 + 0.05 * j as f64)) as f32);
            let mut state: Vec<f32> = observed.iter().chain(&q).map(|&v| v as f32).collect();
            state.extend(hand(a * 0.9));
            let mut action: Vec<f32> = target.iter().chain(&q).map(|&v| v as f32).collect();
            action.extend(hand(a));
            w.push_row(&[&state, &action])?;
            for (c, _) in spec.cameras.iter().enumerate() {
                let img = if c == 0 {
                    square(spec.side, (goal[1] + 0.2) / 0.4, (goal[0] - 0.3) / 0.3, 230)
                } else {
                    square(spec.side, (observed[1] + 0.2) / 0.4, (observed[0] - 0.3) / 0.3, 150 + 40 * c as u8)
                };
                w.push_image(c, &img)?;
            }
        }
        w.end_episode()?;
    }
    w.finish()?;
    Ok(())
}
