//! The candle side: the trainer's own `Trainer::train_step` on an in-memory dataset of synthetic
//! episodes, and the UNet-only step (`epsilon_loss` on a given global conditioning, clip, AdamW,
//! EMA over the UNet's variables).

use std::collections::HashMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarBuilder;
use nalgebra::{Isometry3, Vector3};
use policy_model::PolicyConfig;
use policy_model::checkpoint::{UNET_PREFIX, WEIGHTS_FILE, head_tensors};
use policy_model::schedule::DdpmSchedule;
use policy_model::training::{DiffusionBatch, epsilon_loss};
use policy_model::unet::ConditionalUnet1d;
use policy_samples::{CameraFrames, Episode, PoseHand};
use station_msgs::HAND_ACTUATED;
use train::adamw::{AdamW, clip_grad_norm};
use train::config::TrainConfig;
use train::data::{Stream, TrainingSet, normal, rng};
use train::ema::Ema;
use train::trainer::{DatasetInfo, StepTimes, Trainer};

/// Raw camera frames of the synthetic episodes (a recorder camera's size).
pub const FRAME_WIDTH: usize = 640;
pub const FRAME_HEIGHT: usize = 480;

/// `episodes` episodes of `frames` frames: a slowly moving pose and hand, every camera's frames
/// noise from a fixed generator (the values do not change the work of a step).
pub fn synthetic_episodes(
    policy: &PolicyConfig,
    episodes: usize,
    frames: usize,
    seed: u64,
) -> Vec<Episode> {
    let mut state = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        // xorshift64*: cheap bytes for the frames.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        state.wrapping_mul(0x2545_F491_4F6C_DD1D)
    };
    (0..episodes)
        .map(|index| {
            let pose = |k: usize, lag: f64| {
                let a = (k as f64 + lag) / frames as f64;
                PoseHand {
                    pose: Isometry3::new(
                        Vector3::new(0.4 + 0.1 * a, -0.1 + 0.2 * a, 0.3 - 0.1 * a),
                        Vector3::new(0.0, 0.0, 0.3 * a),
                    ),
                    hand_rad: std::array::from_fn(|j| a * (0.4 + 0.05 * j as f64)),
                }
            };
            let cameras = policy
                .cameras
                .iter()
                .map(|c| CameraFrames {
                    key: format!("observation.images.{c}"),
                    width: FRAME_WIDTH,
                    height: FRAME_HEIGHT,
                    frames: (0..frames)
                        .map(|_| {
                            let mut f = vec![0u8; FRAME_WIDTH * FRAME_HEIGHT * 3];
                            for chunk in f.chunks_mut(8) {
                                let v = next().to_le_bytes();
                                chunk.copy_from_slice(&v[..chunk.len()]);
                            }
                            f
                        })
                        .collect(),
                })
                .collect();
            debug_assert_eq!(HAND_ACTUATED, pose(0, 0.0).hand_rad.len());
            Episode {
                index,
                observed: (0..frames).map(|k| pose(k, 0.0)).collect(),
                commanded: (0..frames).map(|k| pose(k, 1.0)).collect(),
                cameras,
            }
        })
        .collect()
}

/// The trainer of one case and its data.
pub struct PolicyStep {
    pub trainer: Trainer,
    pub data: TrainingSet,
}

impl PolicyStep {
    /// The mimic-one recipe at `batch` (its crop, jitter, clip, AdamW and EMA) from the weights in
    /// the checkpoint folder `dir`.
    pub fn new(
        dir: &Path,
        policy: &PolicyConfig,
        batch: usize,
        seed: u64,
        device: &Device,
    ) -> Result<Self> {
        let config = TrainConfig {
            batch_size: batch,
            steps: Some(1 << 40),
            val_fraction: 0.0,
            val_samples: 0,
            seed,
            ..TrainConfig::mimic_one()
        };
        // Enough samples that every step of a run draws a full batch.
        let frames = (2 * batch).max(40);
        let episodes = synthetic_episodes(policy, 2, frames, seed);
        let data = TrainingSet::new(episodes, policy, config.crop, 0.0, seed)
            .context("the training set")?;
        let weights = candle_core::safetensors::load(dir.join(WEIGHTS_FILE), &Device::Cpu)
            .with_context(|| format!("reading {}", dir.join(WEIGHTS_FILE).display()))?;
        let info = DatasetInfo::of("synthetic", &data);
        let trainer = Trainer::new(config, policy.clone(), weights, &data, info, device)
            .context("the trainer")?;
        Ok(Self { trainer, data })
    }

    /// One `train_step`: its wall time in ns and its phases.
    pub fn step(&mut self) -> Result<(u64, StepTimes)> {
        let start = Instant::now();
        let (_, times) = self.trainer.train_step_timed(&self.data)?;
        Ok((start.elapsed().as_nanos() as u64, times))
    }

    /// A batch as the trainer draws it (without augmentation) and a random global conditioning,
    /// on the CPU: the inputs of both sides' UNet-only step and of the PyTorch policy step.
    pub fn inputs(&self, policy: &PolicyConfig, seed: u64) -> Result<(DiffusionBatch, Tensor)> {
        let refs = self.trainer.batch_refs(&self.data, 0);
        let mut noise = rng(seed, Stream::Noise, 0);
        let batch = self.data.batch(
            &refs,
            None,
            &mut noise,
            policy.diffusion.num_train_timesteps,
            &Device::Cpu,
        )?;
        let g = policy.global_cond_dim();
        let gc = Tensor::from_vec(
            normal(refs.len() * g, &mut noise),
            (refs.len(), g),
            &Device::Cpu,
        )?;
        Ok((batch, gc))
    }
}

/// The UNet alone: its variables, AdamW and EMA over them, one batch.
pub struct UnetStep {
    policy: PolicyConfig,
    names: Vec<String>,
    vars: Vec<Var>,
    opt: AdamW,
    ema: Ema,
    ddpm: DdpmSchedule,
    actions: Tensor,
    noise: Tensor,
    timesteps: Vec<usize>,
    global_cond: Tensor,
    device: Device,
}

impl UnetStep {
    pub fn new(
        dir: &Path,
        policy: &PolicyConfig,
        batch: &DiffusionBatch,
        gc: &Tensor,
        device: &Device,
    ) -> Result<Self> {
        let weights = candle_core::safetensors::load(dir.join(WEIGHTS_FILE), device)?;
        let mut names = Vec::new();
        let mut vars = Vec::new();
        for (name, _) in head_tensors(policy) {
            if name.starts_with(UNET_PREFIX) {
                let t = weights
                    .get(&name)
                    .with_context(|| format!("no {name} in the checkpoint"))?;
                vars.push(Var::from_tensor(&t.to_dtype(DType::F32)?)?);
                names.push(name);
            }
        }
        let cfg = TrainConfig::mimic_one();
        Ok(Self {
            policy: policy.clone(),
            opt: AdamW::new(cfg.adamw, &vars)?,
            ema: Ema::new(cfg.ema.expect("the recipe keeps an EMA"), &vars)?,
            ddpm: DdpmSchedule::new(&policy.diffusion)?,
            actions: batch.actions.to_device(device)?,
            noise: batch.noise.to_device(device)?,
            timesteps: batch.timesteps.clone(),
            global_cond: gc.to_device(device)?,
            names,
            vars,
            device: device.clone(),
        })
    }

    /// One step (UNet rebuilt from the variables, loss read back, backward, clip, AdamW, EMA):
    /// its wall time in ns.
    pub fn step(&mut self) -> Result<u64> {
        let start = Instant::now();
        let map: HashMap<String, Tensor> = self
            .names
            .iter()
            .cloned()
            .zip(self.vars.iter().map(|v| v.as_tensor().clone()))
            .collect();
        let vb = VarBuilder::from_tensors(map, DType::F32, &self.device);
        let p = &self.policy;
        let unet = ConditionalUnet1d::new(
            vb.pp(UNET_PREFIX.trim_end_matches('.')),
            &p.unet,
            p.action_dim,
            p.global_cond_dim(),
        )?;
        let loss = epsilon_loss(
            &unet,
            &self.ddpm,
            &self.actions,
            &self.noise,
            &self.timesteps,
            &self.global_cond,
        )?;
        let _ = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        let mut grads = loss.backward()?;
        drop(unet);
        clip_grad_norm(&self.vars, &mut grads, 10.0)?;
        self.opt.step(&self.vars, &grads, 3e-4)?;
        self.ema.update(&self.vars)?;
        self.device.synchronize()?;
        Ok(start.elapsed().as_nanos() as u64)
    }
}

/// The batch file of the PyTorch side.
pub fn write_inputs(path: &Path, batch: &DiffusionBatch, gc: &Tensor) -> Result<()> {
    let ts: Vec<i64> = batch.timesteps.iter().map(|&t| t as i64).collect();
    let n = ts.len();
    let tensors = HashMap::from([
        ("pixels".to_string(), batch.pixels.clone()),
        ("state".to_string(), batch.state.clone()),
        ("actions".to_string(), batch.actions.clone()),
        ("noise".to_string(), batch.noise.clone()),
        (
            "timesteps".to_string(),
            Tensor::from_vec(ts, n, &Device::Cpu)?,
        ),
        ("global_cond".to_string(), gc.clone()),
    ]);
    candle_core::safetensors::save(&tensors, path)
        .with_context(|| format!("writing {}", path.display()))
}
