//! The training set: episodes split into training and held-out ones, the normalisation statistics
//! of the training part, and batches in the layout of `policy_model::training::DiffusionBatch`.
//!
//! Every draw of a batch (which samples, crop offsets, jitter, noise, timesteps) comes from a
//! generator seeded by the run's seed and the step, so that a resumed run draws what the
//! uninterrupted run would have.

use action_repr::ActionBase;
use candle_core::{Device, Tensor};
use policy_model::preprocess::{FramePreprocessor, ImagePreprocess};
use policy_model::training::DiffusionBatch;
use policy_model::{NormalizationStats, Normalizer, PolicyConfig, normalize::MinMax};
use policy_samples::augment::{ColorJitter, JitterDraw, random_crop, uniform};
use policy_samples::{Episode, Horizons, SampleRef, Stats, sample_refs};
use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;
use station_msgs::PixelFormat;

/// What a draw is for: one generator per purpose and step, so that adding draws of one kind
/// never shifts another's.
#[derive(Clone, Copy)]
pub enum Stream {
    Order = 1,
    Augment = 2,
    Noise = 3,
    Split = 4,
    Validation = 5,
}

/// The generator of `stream` at `index` (an epoch, a step, ...).
pub fn rng(seed: u64, stream: Stream, index: u64) -> SplitMix64 {
    // Three rounds of SplitMix64 over the words keep nearby seeds and indices apart.
    let mut h = SplitMix64::seed_from_u64(seed);
    let a = h.next_u64() ^ (stream as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    let mut h = SplitMix64::seed_from_u64(a);
    SplitMix64::seed_from_u64(h.next_u64() ^ index)
}

fn below(rng: &mut impl RngCore, n: usize) -> usize {
    ((uniform(rng) * n as f64) as usize).min(n.saturating_sub(1))
}

/// A permutation of `0..n` (Fisher-Yates).
pub fn permutation(n: usize, rng: &mut impl RngCore) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        p.swap(i, below(rng, i + 1));
    }
    p
}

/// Standard-normal draws (Box-Muller, the policy's own warm-up noise generator).
pub fn normal(n: usize, rng: &mut SplitMix64) -> Vec<f32> {
    policy_model::checkpoint::normal_from(rng, n)
}

/// Which episodes (positions in the list) train and which are held out: a seeded shuffle,
/// `round(n * fraction)` held out, at least one when the fraction is positive and two or more
/// episodes exist, never all.
pub fn split_episodes(n: usize, fraction: f64, seed: u64) -> (Vec<usize>, Vec<usize>) {
    let mut order = permutation(n, &mut rng(seed, Stream::Split, 0));
    let mut held = (n as f64 * fraction).round() as usize;
    if fraction > 0.0 && n >= 2 {
        held = held.max(1);
    }
    held = held.min(n.saturating_sub(1));
    let val: Vec<usize> = order.drain(..held).collect();
    let (mut train, mut val) = (order, val);
    train.sort_unstable();
    val.sort_unstable();
    (train, val)
}

/// The statistics as the checkpoint's `normalization.json`.
pub fn normalization(stats: &Stats) -> NormalizationStats {
    let mm = |r: &policy_samples::Range| MinMax {
        min: r.min.to_vec(),
        max: r.max.to_vec(),
    };
    NormalizationStats {
        state: mm(&stats.state),
        action: mm(&stats.action),
        // Diffusion Policy's rule for ranges that never moved: the recipe's trainer.
        zero_range_eps: None,
    }
}

#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("the dataset has no episodes")]
    NoEpisodes,
    #[error("no training samples: every episode is held out for validation")]
    NoTrainingSamples,
    #[error(
        "episode {episode}: camera `{key}` is {width}x{height}, a camera must keep one size over the dataset ({expected_width}x{expected_height} before)"
    )]
    CameraSize {
        episode: usize,
        key: String,
        width: usize,
        height: usize,
        expected_width: usize,
        expected_height: usize,
    },
    #[error("episode {episode}: has cameras {found:?}, the policy takes {expected:?}")]
    Cameras {
        episode: usize,
        found: Vec<String>,
        expected: Vec<String>,
    },
    #[error("image preprocessing of camera `{key}`: {source}")]
    Preprocess {
        key: String,
        source: policy_model::PreprocessError,
    },
    #[error("the training set's normalisation statistics: {0}")]
    Statistics(String),
    #[error(transparent)]
    Policy(#[from] policy_model::PolicyError),
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

/// Episodes with their split, statistics and per-camera preprocessing.
pub struct TrainingSet {
    pub episodes: Vec<Episode>,
    pub horizons: Horizons,
    /// The pose the arm's rows are in (the policy config's `action_base`).
    pub repr: ActionBase,
    /// Positions in `episodes`.
    pub train_episodes: Vec<usize>,
    pub val_episodes: Vec<usize>,
    pub train: Vec<SampleRef>,
    pub val: Vec<SampleRef>,
    pub stats: Stats,
    normalizer: Normalizer,
    /// Per camera (policy order): resize to the model input, values in [0, 1] (mean 0, std 1),
    /// the crop of the run.
    frames: Vec<FramePreprocessor>,
    crop: f64,
    mean: [f32; 3],
    std: [f32; 3],
}

impl TrainingSet {
    /// `episodes` hold the policy's cameras in its order (`lerobot::load` with its keys).
    pub fn new(
        episodes: Vec<Episode>,
        policy: &PolicyConfig,
        crop: f64,
        val_fraction: f64,
        seed: u64,
    ) -> Result<Self, DataError> {
        let first = episodes.first().ok_or(DataError::NoEpisodes)?;
        let keys: Vec<String> = policy
            .cameras
            .iter()
            .map(|c| format!("observation.images.{c}"))
            .collect();
        let sizes: Vec<(usize, usize)> =
            first.cameras.iter().map(|c| (c.width, c.height)).collect();
        for e in &episodes {
            let found: Vec<String> = e.cameras.iter().map(|c| c.key.clone()).collect();
            if found != keys {
                return Err(DataError::Cameras {
                    episode: e.index,
                    found,
                    expected: keys,
                });
            }
            for (c, &(w, h)) in e.cameras.iter().zip(&sizes) {
                if (c.width, c.height) != (w, h) {
                    return Err(DataError::CameraSize {
                        episode: e.index,
                        key: c.key.clone(),
                        width: c.width,
                        height: c.height,
                        expected_width: w,
                        expected_height: h,
                    });
                }
            }
        }
        let horizons = Horizons {
            obs: policy.obs_horizon,
            action: policy.action_horizon,
        };
        let (train_episodes, val_episodes) = split_episodes(episodes.len(), val_fraction, seed);
        let refs_of = |which: &[usize]| -> Vec<SampleRef> {
            sample_refs(&episodes)
                .into_iter()
                .filter(|r| which.contains(&r.episode))
                .collect()
        };
        let train = refs_of(&train_episodes);
        let val = refs_of(&val_episodes);
        let repr = policy.action_base;
        let stats = Stats::over_in(&episodes, &train, horizons, repr)
            .ok_or(DataError::NoTrainingSamples)?;
        let normalizer =
            Normalizer::new(normalization(&stats), policy.state_dim, policy.action_dim)
                .map_err(DataError::Statistics)?;
        let unit = ImagePreprocess {
            out_size: policy.image.out_size,
            mean: [0.0; 3],
            std: [1.0; 3],
            crop,
        };
        let frames = first
            .cameras
            .iter()
            .map(|c| {
                unit.for_frame(c.width, c.height)
                    .map_err(|source| DataError::Preprocess {
                        key: c.key.clone(),
                        source,
                    })
            })
            .collect::<Result<_, _>>()?;
        Ok(Self {
            episodes,
            horizons,
            repr,
            train_episodes,
            val_episodes,
            train,
            val,
            stats,
            normalizer,
            frames,
            crop,
            mean: policy.image.mean,
            std: policy.image.std,
        })
    }

    pub fn normalization(&self) -> NormalizationStats {
        normalization(&self.stats)
    }

    /// The batch of `refs`: random crops and `jitter` when `augment` draws them (training), the
    /// centre crop otherwise (validation, as the policy server sees frames); noise and timesteps
    /// from `noise` (`timesteps` below `train_timesteps`).
    pub fn batch(
        &self,
        refs: &[SampleRef],
        mut augment: Option<(&mut SplitMix64, Option<&ColorJitter>)>,
        noise: &mut SplitMix64,
        train_timesteps: usize,
        device: &Device,
    ) -> Result<DiffusionBatch, DataError> {
        let h = self.horizons;
        let b = refs.len();
        let side = self.frames.first().map_or(0, |f| f.out_size());
        let plane = side * side;
        let per_image = 3 * plane;
        let ncam = self.frames.len();
        let mut pixels = vec![0f32; b * h.obs * ncam * per_image];
        let mut state: Vec<f32> = Vec::with_capacity(b * h.obs * action_repr::ROW_DIM);
        let mut actions: Vec<f32> = Vec::with_capacity(b * h.action * action_repr::ROW_DIM);
        // The draws in sample order, on this thread (the batch of a step is the same whatever
        // the threads); the images, most of a step's batch time, then on all of them.
        let mut jobs = Vec::with_capacity(b);
        for r in refs {
            let s = self.episodes[r.episode].sample_in(r.frame, h, self.repr);
            state.extend(s.state.iter().flatten());
            actions.extend(s.action.iter().flatten());
            // One crop per camera and one jitter per sample, shared by its observation steps (one
            // transform of the stacked frames, as the reference pipelines apply it).
            let (crops, jitter) = match augment.as_mut() {
                Some((g, jitter)) => {
                    let crops: Vec<(usize, usize)> = self
                        .frames
                        .iter()
                        .map(|f| {
                            let c = random_crop(f.width(), f.height(), self.crop, &mut **g);
                            // Both take int(side * crop): the box fits the preprocessor's taps.
                            debug_assert_eq!((c.width, c.height), f.crop_size());
                            (c.x, c.y)
                        })
                        .collect();
                    (Some(crops), jitter.map(|j| j.draw(&mut **g)))
                }
                None => (None, None),
            };
            jobs.push((r.episode, s.images, crops, jitter));
        }
        let per_sample = h.obs * ncam * per_image;
        let threads = candle_core::utils::get_num_threads().clamp(1, b.max(1));
        let samples_per_thread = b.div_ceil(threads).max(1);
        std::thread::scope(|scope| {
            let workers: Vec<_> = jobs
                .chunks(samples_per_thread)
                .zip(pixels.chunks_mut(samples_per_thread * per_sample))
                .map(|(jobs, out)| scope.spawn(move || self.images_into(jobs, out, side)))
                .collect();
            workers
                .into_iter()
                // A panic in a worker is a bug in the preprocessing: pass it on.
                .map(|w| w.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect::<Result<Vec<()>, DataError>>()
        })?;
        let dim = action_repr::ROW_DIM;
        let state = Tensor::from_vec(state, (b, h.obs, dim), device)?;
        let actions = Tensor::from_vec(actions, (b, h.action, dim), device)?;
        let pixels = Tensor::from_vec(pixels, (b * h.obs * ncam, 3, side, side), device)?;
        let noise_t = Tensor::from_vec(
            normal(b * h.action * dim, noise),
            (b, h.action, dim),
            device,
        )?;
        let timesteps = (0..b).map(|_| below(noise, train_timesteps)).collect();
        Ok(DiffusionBatch {
            pixels,
            state: self.normalizer.normalize_state(&state)?,
            actions: self.normalizer.normalize_action(&actions)?,
            noise: noise_t,
            timesteps,
        })
    }
}

/// One sample's images to preprocess: its episode, `[obs step][camera]` frames, and its draws.
type ImageJob<'a> = (
    usize,
    Vec<Vec<&'a [u8]>>,
    Option<Vec<(usize, usize)>>,
    Option<JitterDraw>,
);

impl TrainingSet {
    /// The images of `jobs`, in order, into `out` (`side` x `side` planes): crop and resize,
    /// jitter, normalise.
    fn images_into(
        &self,
        jobs: &[ImageJob],
        out: &mut [f32],
        side: usize,
    ) -> Result<(), DataError> {
        let plane = side * side;
        let mut chunks = out.chunks_exact_mut(3 * plane);
        for (episode, images, crops, jitter) in jobs {
            for step in images {
                for (cam, frame) in step.iter().enumerate() {
                    let f = &self.frames[cam];
                    // `out` has exactly one slot per image of these samples.
                    let out = chunks.next().expect("one slot per image");
                    let (w, hh) = (f.width(), f.height());
                    let res = match crops {
                        Some(c) => f.run_at(frame, w, hh, w * 3, PixelFormat::Rgb8, c[cam], out),
                        None => f.run(frame, w, hh, w * 3, PixelFormat::Rgb8, out),
                    };
                    res.map_err(|source| DataError::Preprocess {
                        key: self.episodes[*episode].cameras[cam].key.clone(),
                        source,
                    })?;
                    if let Some(j) = jitter {
                        j.apply(out, plane);
                    }
                    for c in 0..3 {
                        for v in &mut out[c * plane..(c + 1) * plane] {
                            *v = (*v - self.mean[c]) / self.std[c];
                        }
                    }
                }
            }
        }
        Ok(())
    }
}

/// The camera feature keys of a policy's cameras, in its order.
pub fn camera_keys(policy: &PolicyConfig) -> Vec<String> {
    policy
        .cameras
        .iter()
        .map(|c| format!("observation.images.{c}"))
        .collect()
}
