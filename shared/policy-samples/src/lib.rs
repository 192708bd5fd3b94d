//! Training samples of the mimic-one policy from recorded episodes (docs/architecture.md and the
//! recipe's facts: observation horizon 2, action chunk 48, 15 Hz).
//!
//! An [`Episode`] holds what a dataset row holds, absolute: the observed end-effector pose and
//! hand joints, the commanded target pose and hand joints, and each camera's frame, all on the
//! dataset's 15 Hz grid. The sample at frame `t` is what the policy server sees and must answer
//! at that instant:
//!
//! - state rows of frames `t - Ho + 1 ..= t` (before the episode's first frame: the first frame,
//!   as lerobot pads), each the observed pose relative to the **last observed** pose (frame `t`)
//!   and the absolute hand joints ([`action_repr::encode_state_row`]);
//! - action rows of frames `t .. t + Ha`, the targets relative to the same base (the policy
//!   server's base); after the episode's last frame the last target repeats and the row is marked
//!   padding (`action_is_pad`, as lerobot's), so a loss can leave it out;
//! - the camera frames of the same `Ho` frames.
//!
//! Frame `t`'s action is the target in force from the instant after frame `t` (the dataset
//! export's definition, `tools/dataset`), which is what the executor plays as a chunk's first
//! action: one period after the observation it asked with.
//!
//! [`Stats::over`] gives the per-dimension min and max of the state and action rows of a set of
//! samples (padding left out): the normalisation to [-1, 1] the checkpoint carries.

pub mod augment;
pub mod lerobot;

use action_repr::{ActionBase, ROW_DIM, encode_action_row, encode_state_row};
use nalgebra::Isometry3;
use station_msgs::HAND_ACTUATED;

/// The horizons of the policy (its config's `obs_horizon` and `action_horizon`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Horizons {
    pub obs: usize,
    pub action: usize,
}

impl Horizons {
    /// The recipe's: 2 observation steps, 48 actions.
    pub const MIMIC_ONE: Horizons = Horizons { obs: 2, action: 48 };
}

/// An end-effector pose and the 16 actuated hand joints of one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseHand {
    pub pose: Isometry3<f64>,
    pub hand_rad: [f64; HAND_ACTUATED],
}

/// One camera's frames of an episode, RGB8, tightly packed rows.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraFrames {
    /// The camera's feature key (`observation.images.<name>`).
    pub key: String,
    pub width: usize,
    pub height: usize,
    pub frames: Vec<Vec<u8>>,
}

/// One recorded episode on the dataset's grid.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Its index in the dataset.
    pub index: usize,
    /// The observed state of each frame.
    pub observed: Vec<PoseHand>,
    /// The target in force after each frame.
    pub commanded: Vec<PoseHand>,
    /// Every camera, in the policy's camera order.
    pub cameras: Vec<CameraFrames>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SampleError {
    #[error("episode {episode}: {observed} observed frames but {commanded} targets")]
    Lengths {
        episode: usize,
        observed: usize,
        commanded: usize,
    },
    #[error("episode {episode}: camera {key} has {frames} frames, the episode {len}")]
    CameraLength {
        episode: usize,
        key: String,
        frames: usize,
        len: usize,
    },
    #[error(
        "episode {episode}: camera {key}: frame {frame} has {bytes} bytes, {width}x{height} RGB8 needs {needed}"
    )]
    FrameSize {
        episode: usize,
        key: String,
        frame: usize,
        bytes: usize,
        width: usize,
        height: usize,
        needed: usize,
    },
    #[error("episode {episode} has no frames")]
    Empty { episode: usize },
    #[error("horizons must be at least 1 (obs {obs}, action {action})")]
    Horizons { obs: usize, action: usize },
}

impl Episode {
    pub fn len(&self) -> usize {
        self.observed.len()
    }

    pub fn is_empty(&self) -> bool {
        self.observed.is_empty()
    }

    /// Every stream as long as the episode, every frame its camera's size.
    pub fn check(&self) -> Result<(), SampleError> {
        let episode = self.index;
        if self.observed.is_empty() {
            return Err(SampleError::Empty { episode });
        }
        if self.observed.len() != self.commanded.len() {
            return Err(SampleError::Lengths {
                episode,
                observed: self.observed.len(),
                commanded: self.commanded.len(),
            });
        }
        for c in &self.cameras {
            if c.frames.len() != self.len() {
                return Err(SampleError::CameraLength {
                    episode,
                    key: c.key.clone(),
                    frames: c.frames.len(),
                    len: self.len(),
                });
            }
            let needed = c.width * c.height * 3;
            if let Some((frame, f)) = c.frames.iter().enumerate().find(|(_, f)| f.len() != needed) {
                return Err(SampleError::FrameSize {
                    episode,
                    key: c.key.clone(),
                    frame,
                    bytes: f.len(),
                    width: c.width,
                    height: c.height,
                    needed,
                });
            }
        }
        Ok(())
    }

    /// The sample at frame `t` (see the crate docs).
    ///
    /// # Panics
    /// If `t` is not a frame of the episode (a caller's indexing error).
    pub fn sample(&self, t: usize, h: Horizons) -> Sample<'_> {
        self.sample_in(t, h, ActionBase::LastObserved)
    }

    /// [`Episode::sample`] with the arm's poses in `repr` (the ablation's representations).
    pub fn sample_in(&self, t: usize, h: Horizons, repr: ActionBase) -> Sample<'_> {
        assert!(t < self.len(), "frame {t} of an episode of {}", self.len());
        let base = repr.serving_base(&self.observed[t].pose);
        let action_base = match repr {
            ActionBase::FirstCommanded => self.commanded[t].pose,
            _ => base,
        };
        let obs_frames: Vec<usize> = (0..h.obs)
            .map(|k| (t + k + 1).saturating_sub(h.obs))
            .collect();
        let state = obs_frames
            .iter()
            .map(|&f| {
                let o = &self.observed[f];
                encode_state_row(&base, &o.pose, &o.hand_rad).map(|v| v as f32)
            })
            .collect();
        let last = self.len() - 1;
        let (action, action_is_pad) = (t..t + h.action)
            .map(|f| {
                let c = &self.commanded[f.min(last)];
                (
                    encode_action_row(&action_base, &c.pose, &c.hand_rad),
                    f > last,
                )
            })
            .unzip();
        let images = obs_frames
            .iter()
            .map(|&f| {
                self.cameras
                    .iter()
                    .map(|c| c.frames[f].as_slice())
                    .collect()
            })
            .collect();
        Sample {
            episode: self.index,
            frame: t,
            base,
            state,
            action,
            action_is_pad,
            images,
        }
    }
}

/// One training sample: what the policy sees at a frame, and the chunk it should answer.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample<'a> {
    pub episode: usize,
    pub frame: usize,
    /// The pose the state rows are in and a server decodes the actions with: the last observed
    /// pose (the identity for absolute poses).
    pub base: Isometry3<f64>,
    /// `Ho` state rows, oldest first.
    pub state: Vec<[f32; ROW_DIM]>,
    /// `Ha` action rows.
    pub action: Vec<[f32; ROW_DIM]>,
    /// Which action rows lie past the episode's end (a repeat of its last target).
    pub action_is_pad: Vec<bool>,
    /// `[obs step][camera]` RGB8 frames, oldest step first, cameras in the episode's order.
    pub images: Vec<Vec<&'a [u8]>>,
}

/// Where a sample is: episode (position in the slice) and frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub struct SampleRef {
    pub episode: usize,
    pub frame: usize,
}

/// Every frame of every episode is a sample (lerobot's and Diffusion Policy's choice: the chunk
/// of a frame near the end is padded, not dropped).
pub fn sample_refs(episodes: &[Episode]) -> Vec<SampleRef> {
    episodes
        .iter()
        .enumerate()
        .flat_map(|(episode, e)| (0..e.len()).map(move |frame| SampleRef { episode, frame }))
        .collect()
}

/// Per-dimension ranges of rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Range {
    pub min: [f32; ROW_DIM],
    pub max: [f32; ROW_DIM],
}

impl Range {
    fn empty() -> Self {
        Range {
            min: [f32::INFINITY; ROW_DIM],
            max: [f32::NEG_INFINITY; ROW_DIM],
        }
    }

    fn add(&mut self, row: &[f32; ROW_DIM]) {
        for i in 0..ROW_DIM {
            self.min[i] = self.min[i].min(row[i]);
            self.max[i] = self.max[i].max(row[i]);
        }
    }
}

/// The normalisation statistics of a training set: the ranges of its state and action rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Stats {
    pub state: Range,
    pub action: Range,
    /// Samples the ranges were taken over.
    pub samples: usize,
}

impl Stats {
    /// The ranges over the samples `refs` of `episodes` (padding rows left out: they repeat a
    /// real row). `None` for no samples.
    pub fn over(episodes: &[Episode], refs: &[SampleRef], h: Horizons) -> Option<Stats> {
        Self::over_in(episodes, refs, h, ActionBase::LastObserved)
    }

    /// [`Stats::over`] of the samples in `repr`.
    pub fn over_in(
        episodes: &[Episode],
        refs: &[SampleRef],
        h: Horizons,
        repr: ActionBase,
    ) -> Option<Stats> {
        if refs.is_empty() {
            return None;
        }
        let (mut state, mut action) = (Range::empty(), Range::empty());
        for r in refs {
            let s = episodes[r.episode].sample_in(r.frame, h, repr);
            s.state.iter().for_each(|row| state.add(row));
            s.action
                .iter()
                .zip(&s.action_is_pad)
                .filter(|(_, pad)| !**pad)
                .for_each(|(row, _)| action.add(row));
        }
        Some(Stats {
            state,
            action,
            samples: refs.len(),
        })
    }
}

/// Checks the horizons a trainer was given.
pub fn check_horizons(h: Horizons) -> Result<(), SampleError> {
    if h.obs == 0 || h.action == 0 {
        return Err(SampleError::Horizons {
            obs: h.obs,
            action: h.action,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests;
