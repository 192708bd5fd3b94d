//! The whole policy: images -> CLIP embeddings, with the state -> global conditioning -> DDIM over
//! the UNet -> a de-normalised action chunk.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;

use crate::checkpoint::{self, Checkpoint};
use crate::config::PolicyConfig;
use crate::error::{CandleContext, PolicyError};
use crate::networks::PolicyNetworks;
use crate::normalize::Normalizer;
use crate::schedule::DdimSampler;

/// Durations of one inference.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct InferenceTiming {
    /// All cameras of all observation steps through the encoder.
    pub encode: Duration,
    /// Conditioning, the DDIM loop and de-normalisation.
    pub denoise: Duration,
}

impl InferenceTiming {
    pub fn total(&self) -> Duration {
        self.encode + self.denoise
    }
}

/// Result of [`DiffusionPolicy::warm_up`]: one entry per round.
#[derive(Clone, Debug, Default)]
pub struct WarmUp {
    pub timings: Vec<InferenceTiming>,
    /// `timings[i].total()` in nanoseconds.
    pub total_ns: Vec<u64>,
}

pub struct DiffusionPolicy {
    config: PolicyConfig,
    dir: PathBuf,
    model_id: String,
    device: Device,
    dtype: DType,
    parameters: usize,
    networks: PolicyNetworks,
    sampler: DdimSampler,
    normalizer: Normalizer,
    last_encode_ns: AtomicU64,
    last_denoise_ns: AtomicU64,
}

impl DiffusionPolicy {
    /// Opens and validates the checkpoint (every tensor's name, shape and dtype, the config and the
    /// normalisation) and then builds the model with weights in `dtype`.
    pub fn load(dir: &Path, device: &Device, dtype: DType) -> Result<Self, PolicyError> {
        if !matches!(dtype, DType::F32 | DType::F16 | DType::BF16) {
            return Err(PolicyError::Input {
                input: "dtype".into(),
                message: format!("{dtype:?} is not supported (f32, f16, bf16)"),
            });
        }
        let ckpt = Checkpoint::open(dir)?;
        let model_id = format!("{}@{}", ckpt.config.name, ckpt.weights_hash()?);
        let cfg = ckpt.config.clone();
        let parameters = checkpoint::parameter_count(&cfg);
        let Checkpoint {
            weights,
            vision,
            normalizer,
            ..
        } = ckpt;
        let root = VarBuilder::from_backend(Box::new(weights), dtype, device.clone());
        let vision_vb = match vision {
            Some((_, st)) => VarBuilder::from_backend(Box::new(st), dtype, device.clone()),
            None => root.clone(),
        };
        let networks = PolicyNetworks::new(&cfg, root, vision_vb).map_err(|e| e.in_dir(dir))?;
        let sampler = DdimSampler::new(&cfg.diffusion).map_err(|e| {
            PolicyError::config("diffusion", e.to_string())
                .in_file(dir.join(checkpoint::CONFIG_FILE))
        })?;
        Ok(Self {
            config: cfg,
            dir: dir.to_path_buf(),
            model_id,
            device: device.clone(),
            dtype,
            parameters,
            networks,
            sampler,
            normalizer,
            last_encode_ns: AtomicU64::new(0),
            last_denoise_ns: AtomicU64::new(0),
        })
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `<config name>@<12 hex digits of the weights' hash>`.
    pub fn model_id(&self) -> &str {
        &self.model_id
    }

    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    pub fn parameter_count(&self) -> usize {
        self.parameters
    }

    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// Durations of the latest `encode_images` and `sample` calls.
    pub fn last_timing(&self) -> InferenceTiming {
        InferenceTiming {
            encode: Duration::from_nanos(self.last_encode_ns.load(Ordering::Relaxed)),
            denoise: Duration::from_nanos(self.last_denoise_ns.load(Ordering::Relaxed)),
        }
    }

    /// CLS embeddings `[N, hidden]` of preprocessed images `[N, 3, S, S]` (any dtype; computed in
    /// the model's dtype).
    pub fn encode_images(&self, pixels: &Tensor) -> Result<Tensor, PolicyError> {
        let s = self.config.vision.image_size;
        match pixels.dims() {
            [_, 3, h, w] if *h == s && *w == s => {}
            d => {
                return Err(PolicyError::Input {
                    input: "pixels".into(),
                    message: format!("shape {d:?}, expected [N, 3, {s}, {s}]"),
                });
            }
        }
        let start = Instant::now();
        let out = pixels
            .to_device(&self.device)
            .and_then(|p| p.to_dtype(self.dtype))
            .and_then(|p| self.networks.vision().forward(&p))
            // A GPU runs the queued work after forward returns: the timing waits for it (a
            // no-op on CPU).
            .and_then(|out| self.device.synchronize().map(|()| out))
            .ctx(|| "encoding images".to_string())?;
        self.last_encode_ns
            .store(elapsed_ns(start), Ordering::Relaxed);
        Ok(out)
    }

    /// The global conditioning `[1, G]`: per observation step (oldest first) every camera's
    /// embedding, then the normalised (and optionally projected) state.
    pub fn global_cond(
        &self,
        image_embeddings: &Tensor,
        state: &Tensor,
    ) -> Result<Tensor, PolicyError> {
        let c = &self.config;
        let (ho, ncam, d) = (c.obs_horizon, c.cameras.len(), c.vision.hidden_size);
        if image_embeddings.dims() != [ho, ncam, d] {
            return Err(PolicyError::Input {
                input: "image_embeddings".into(),
                message: format!(
                    "shape {:?}, expected [obs_horizon {ho}, cameras {ncam}, hidden {d}]",
                    image_embeddings.dims()
                ),
            });
        }
        if state.dims() != [ho, c.state_dim] {
            return Err(PolicyError::Input {
                input: "state".into(),
                message: format!(
                    "shape {:?}, expected [obs_horizon {ho}, state_dim {}]",
                    state.dims(),
                    c.state_dim
                ),
            });
        }
        let state = self
            .normalizer
            .normalize_state(&state.to_device(&self.device).ctx(|| "state".to_string())?)?;
        let (dev, dt) = (&self.device, self.dtype);
        let state = state
            .to_dtype(dt)
            .and_then(|s| s.unsqueeze(0))
            .ctx(|| "state".to_string())?;
        image_embeddings
            .to_device(dev)
            .and_then(|e| e.to_dtype(dt))
            .and_then(|e| e.unsqueeze(0))
            .and_then(|e| self.networks.global_cond(&e, &state))
            .ctx(|| "building the global conditioning".to_string())
    }

    /// One action chunk `[Ha, action_dim]` in the station's units (f32) from image embeddings
    /// `[Ho, n_cameras, hidden]`, raw state `[Ho, state_dim]` (oldest first) and the initial
    /// noise `[1, Ha, action_dim]`.
    pub fn sample(
        &self,
        image_embeddings: &Tensor,
        state: &Tensor,
        noise: &Tensor,
    ) -> Result<Tensor, PolicyError> {
        let c = &self.config;
        if noise.dims() != [1, c.action_horizon, c.action_dim] {
            return Err(PolicyError::Input {
                input: "noise".into(),
                message: format!(
                    "shape {:?}, expected [1, action_horizon {}, action_dim {}]",
                    noise.dims(),
                    c.action_horizon,
                    c.action_dim
                ),
            });
        }
        let start = Instant::now();
        let gc = self.global_cond(image_embeddings, state)?;
        // The global half of every FiLM projection, once for all denoising steps.
        let unet = self.networks.unet();
        let cond = unet.prepare(&gc).ctx(|| "UNet conditioning".to_string())?;
        let x = noise
            .to_device(&self.device)
            .and_then(|n| n.to_dtype(self.dtype))
            .ctx(|| "noise".to_string())?;
        let x = self
            .sampler
            .sample(x, |x, t| unet.forward(x, t, &cond))
            .ctx(|| "DDIM sampling".to_string())?;
        let x = x.squeeze(0).ctx(|| "DDIM sampling".to_string())?;
        let out = self.normalizer.denormalize_action(&x)?;
        // As in encode_images: the timing covers the GPU's work, not only its queueing.
        self.device
            .synchronize()
            .ctx(|| "DDIM sampling".to_string())?;
        self.last_denoise_ns
            .store(elapsed_ns(start), Ordering::Relaxed);
        Ok(out)
    }

    /// Encodes `pixels` `[Ho * n_cameras, 3, S, S]` (step-major: all cameras of the oldest step
    /// first) and samples a chunk.
    pub fn infer(
        &self,
        pixels: &Tensor,
        state: &Tensor,
        noise: &Tensor,
    ) -> Result<Tensor, PolicyError> {
        let c = &self.config;
        let n = c.obs_horizon * c.cameras.len();
        if pixels.dims().first() != Some(&n) {
            return Err(PolicyError::Input {
                input: "pixels".into(),
                message: format!(
                    "shape {:?}, expected [obs_horizon * cameras = {n}, 3, S, S]",
                    pixels.dims()
                ),
            });
        }
        let emb = self.encode_images(pixels)?;
        let emb = emb
            .reshape((c.obs_horizon, c.cameras.len(), c.vision.hidden_size))
            .ctx(|| "image embeddings".to_string())?;
        self.sample(&emb, state, noise)
    }

    /// Runs `rounds` (at least one) full inferences on fixed inputs: images at the normalisation
    /// mean (zeros), the state at the middle of its range, seeded noise. Refuses a model whose
    /// chunk holds NaN or infinity.
    pub fn warm_up(&self, rounds: usize) -> Result<WarmUp, PolicyError> {
        let c = &self.config;
        let s = c.vision.image_size;
        let n = c.obs_horizon * c.cameras.len();
        let t = |r: candle_core::Result<Tensor>| r.ctx(|| "warm-up inputs".to_string());
        let pixels = t(Tensor::zeros((n, 3, s, s), DType::F32, &self.device))?;
        let st = self.normalizer.stats();
        let mid: Vec<f32> = st
            .state
            .min
            .iter()
            .zip(&st.state.max)
            .map(|(a, b)| 0.5 * (a + b))
            .collect();
        let state = t(Tensor::from_vec(
            mid.repeat(c.obs_horizon),
            (c.obs_horizon, c.state_dim),
            &self.device,
        ))?;
        let noise_data = checkpoint::seeded_normal(0x5eed, c.action_horizon * c.action_dim);
        let noise = t(Tensor::from_vec(
            noise_data,
            (1, c.action_horizon, c.action_dim),
            &self.device,
        ))?;
        let mut out = WarmUp::default();
        for round in 0..rounds.max(1) {
            let chunk = self.infer(&pixels, &state, &noise)?;
            let values = chunk
                .flatten_all()
                .and_then(|x| x.to_vec1::<f32>())
                .ctx(|| "warm-up output".to_string())?;
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(PolicyError::NonFinite {
                    what: format!(
                        "warm-up round {round} of {}: action chunk entry [{}, {}] is {}",
                        self.model_id,
                        i / c.action_dim,
                        i % c.action_dim,
                        values[i]
                    ),
                });
            }
            let timing = self.last_timing();
            out.total_ns.push(timing.total().as_nanos() as u64);
            out.timings.push(timing);
        }
        Ok(out)
    }
}

fn elapsed_ns(start: Instant) -> u64 {
    start.elapsed().as_nanos() as u64
}
