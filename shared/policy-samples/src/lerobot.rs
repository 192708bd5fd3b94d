//! Episodes from a LeRobot v3.0 dataset of this station's layout (what `dataset export` writes):
//! `observation.state` and `action` rows of `[x, y, z, qx, qy, qz, qw, 16 hand joints]`, absolute,
//! and one video per camera. Relative rows are made per sample ([`crate::Episode::sample`]).

use crate::{CameraFrames, Episode, PoseHand};
use lerobot_dataset::LeRobotError;
use lerobot_dataset::read::Dataset;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use station_msgs::HAND_ACTUATED;
use std::path::{Path, PathBuf};

/// The state feature (the observed end-effector pose and hand).
pub const STATE: &str = "observation.state";
/// The action feature (the commanded target pose and hand).
pub const ACTION: &str = "action";
/// Numbers of a state or action row: position, quaternion (x y z w), hand.
pub const POSE_HAND_WIDTH: usize = 7 + HAND_ACTUATED;
/// How far from 1 a recorded quaternion's norm may be (f32 storage).
const UNIT_TOLERANCE: f64 = 1e-3;

#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    #[error(transparent)]
    Dataset(#[from] LeRobotError),
    #[error("{root}: no feature `{feature}` ({what})")]
    MissingFeature {
        root: PathBuf,
        feature: String,
        what: &'static str,
    },
    #[error(
        "{root}: feature `{feature}` has {width} numbers a row, this station's layout has {expected}"
    )]
    Width {
        root: PathBuf,
        feature: String,
        width: usize,
        expected: usize,
    },
    #[error("{root}: episode {episode} frame {frame}: `{feature}` {what}")]
    Row {
        root: PathBuf,
        episode: usize,
        frame: usize,
        feature: String,
        what: String,
    },
    #[error(transparent)]
    Episode(#[from] crate::SampleError),
}

/// Every episode of the dataset at `root`, with the cameras `camera_keys` (feature keys, in the
/// policy's camera order) decoded to RGB8.
pub fn load(root: &Path, camera_keys: &[String]) -> Result<Vec<Episode>, LoadError> {
    let dataset = Dataset::open(root)?;
    for (feature, what) in [
        (STATE, "the observed pose and hand"),
        (ACTION, "the target pose and hand"),
    ] {
        let f = dataset
            .info
            .features
            .get(feature)
            .ok_or_else(|| LoadError::MissingFeature {
                root: root.to_path_buf(),
                feature: feature.into(),
                what,
            })?;
        if f.width() != POSE_HAND_WIDTH {
            return Err(LoadError::Width {
                root: root.to_path_buf(),
                feature: feature.into(),
                width: f.width(),
                expected: POSE_HAND_WIDTH,
            });
        }
    }
    for key in camera_keys {
        if !dataset.info.features.get(key).is_some_and(|f| f.is_video()) {
            return Err(LoadError::MissingFeature {
                root: root.to_path_buf(),
                feature: key.clone(),
                what: "a camera the policy takes",
            });
        }
    }
    let frames = dataset.frames()?;
    let mut episodes = Vec::with_capacity(dataset.episodes.len());
    for (i, entry) in dataset.episodes.iter().enumerate() {
        let rows = entry.dataset_from_index as usize..entry.dataset_to_index as usize;
        let row = |feature: &str, r: usize| -> Result<PoseHand, LoadError> {
            let bad = |what: String| LoadError::Row {
                root: root.to_path_buf(),
                episode: i,
                frame: r - rows.start,
                feature: feature.into(),
                what,
            };
            let v = frames
                .row(feature, r)
                .ok_or_else(|| bad("is missing".into()))?;
            pose_hand(v).map_err(bad)
        };
        let observed = rows
            .clone()
            .map(|r| row(STATE, r))
            .collect::<Result<_, _>>()?;
        let commanded = rows
            .clone()
            .map(|r| row(ACTION, r))
            .collect::<Result<_, _>>()?;
        let mut cameras = Vec::with_capacity(camera_keys.len());
        for key in camera_keys {
            let shape = &dataset.info.features[key].shape;
            let (height, width) = (shape[0], shape[1]);
            cameras.push(CameraFrames {
                key: key.clone(),
                width,
                height,
                frames: dataset.video_frames(i, key)?,
            });
        }
        let episode = Episode {
            index: entry.episode_index as usize,
            observed,
            commanded,
            cameras,
        };
        episode.check()?;
        episodes.push(episode);
    }
    Ok(episodes)
}

/// A row `[x, y, z, qx, qy, qz, qw, hand...]`: finite, its quaternion a unit one.
fn pose_hand(v: &[f32]) -> Result<PoseHand, String> {
    if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
        return Err(format!("entry {i} is {x}"));
    }
    let w: Vec<f64> = v.iter().map(|&x| x as f64).collect();
    let q = Quaternion::new(w[6], w[3], w[4], w[5]);
    if (q.norm() - 1.0).abs() > UNIT_TOLERANCE {
        return Err(format!("quaternion norm {:.4}, not a rotation", q.norm()));
    }
    let mut hand_rad = [0.0; HAND_ACTUATED];
    hand_rad.copy_from_slice(&w[7..7 + HAND_ACTUATED]);
    Ok(PoseHand {
        pose: Isometry3::from_parts(
            Translation3::new(w[0], w[1], w[2]),
            UnitQuaternion::from_quaternion(q),
        ),
        hand_rad,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_row_is_a_pose_and_a_hand_and_a_broken_one_says_why() {
        let mut v = vec![0.1f32, 0.2, 0.3, 0.0, 0.0, 0.0, 1.0];
        v.extend((0..HAND_ACTUATED).map(|i| i as f32 * 0.1));
        let p = pose_hand(&v).unwrap();
        assert_eq!(p.pose.translation.vector.y, 0.2f32 as f64);
        assert_eq!(p.hand_rad[3], 0.3f32 as f64);
        let mut bad = v.clone();
        bad[6] = 0.5;
        assert!(pose_hand(&bad).unwrap_err().contains("quaternion norm"));
        bad = v.clone();
        bad[9] = f32::NAN;
        assert!(pose_hand(&bad).unwrap_err().contains("entry 9"));
    }
}
