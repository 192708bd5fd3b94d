//! DDPM noise schedule (training) and the DDIM sampler (inference), as diffusers'
//! `DDPMScheduler` / `DDIMScheduler` compute them with the policy's settings (docs/architecture.md
//! section 8).

use candle_core::{Result, Tensor};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DiffusionConfig {
    pub num_train_timesteps: usize,
    /// Only "squaredcos_cap_v2" is supported.
    pub beta_schedule: String,
    pub clip_sample: bool,
    pub clip_sample_range: f64,
    /// Only "epsilon" is supported.
    pub prediction_type: String,
    pub num_inference_steps: usize,
    pub set_alpha_to_one: bool,
    /// Only "leading" is supported.
    pub timestep_spacing: String,
}

impl Default for DiffusionConfig {
    fn default() -> Self {
        Self {
            num_train_timesteps: 100,
            beta_schedule: "squaredcos_cap_v2".into(),
            clip_sample: true,
            clip_sample_range: 1.0,
            prediction_type: "epsilon".into(),
            num_inference_steps: 16,
            set_alpha_to_one: true,
            timestep_spacing: "leading".into(),
        }
    }
}

impl DiffusionConfig {
    fn check(&self) -> Result<()> {
        if self.beta_schedule != "squaredcos_cap_v2" {
            candle_core::bail!(
                "beta_schedule {:?} is not supported (squaredcos_cap_v2)",
                self.beta_schedule
            );
        }
        if self.prediction_type != "epsilon" {
            candle_core::bail!(
                "prediction_type {:?} is not supported (epsilon)",
                self.prediction_type
            );
        }
        if self.timestep_spacing != "leading" {
            candle_core::bail!(
                "timestep_spacing {:?} is not supported (leading)",
                self.timestep_spacing
            );
        }
        if self.num_train_timesteps == 0
            || self.num_inference_steps == 0
            || self.num_inference_steps > self.num_train_timesteps
        {
            candle_core::bail!(
                "need 0 < num_inference_steps ({}) <= num_train_timesteps ({})",
                self.num_inference_steps,
                self.num_train_timesteps
            );
        }
        Ok(())
    }
}

/// Betas and cumulative alpha products of the squared-cosine schedule (diffusers
/// `betas_for_alpha_bar`, max beta 0.999), in f64.
#[derive(Clone, Debug)]
pub struct DdpmSchedule {
    pub betas: Vec<f64>,
    pub alphas_cumprod: Vec<f64>,
}

impl DdpmSchedule {
    pub fn new(cfg: &DiffusionConfig) -> Result<Self> {
        cfg.check()?;
        let n = cfg.num_train_timesteps;
        let alpha_bar = |t: f64| {
            ((t + 0.008) / 1.008 * std::f64::consts::FRAC_PI_2)
                .cos()
                .powi(2)
        };
        let betas: Vec<f64> = (0..n)
            .map(|i| {
                let (t1, t2) = (i as f64 / n as f64, (i + 1) as f64 / n as f64);
                (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999)
            })
            .collect();
        let mut acc = 1.0;
        let alphas_cumprod = betas
            .iter()
            .map(|b| {
                acc *= 1.0 - b;
                acc
            })
            .collect();
        Ok(Self {
            betas,
            alphas_cumprod,
        })
    }

    /// `sqrt(a_t) x0 + sqrt(1 - a_t) noise`, one timestep per batch element (dim 0).
    pub fn add_noise(&self, x0: &Tensor, noise: &Tensor, timesteps: &[usize]) -> Result<Tensor> {
        let b = x0.dim(0)?;
        if timesteps.len() != b {
            candle_core::bail!(
                "add_noise: {} timesteps for a batch of {b}",
                timesteps.len()
            );
        }
        let mut bshape = vec![1usize; x0.rank()];
        bshape[0] = b;
        let mut sa = Vec::with_capacity(b);
        let mut s1 = Vec::with_capacity(b);
        for &t in timesteps {
            let a = *self
                .alphas_cumprod
                .get(t)
                .ok_or_else(|| candle_core::Error::Msg(format!("timestep {t} out of range")))?;
            sa.push(a.sqrt() as f32);
            s1.push((1.0 - a).sqrt() as f32);
        }
        let dev = x0.device();
        let sa = Tensor::from_vec(sa, bshape.as_slice(), dev)?.to_dtype(x0.dtype())?;
        let s1 = Tensor::from_vec(s1, bshape.as_slice(), dev)?.to_dtype(x0.dtype())?;
        x0.broadcast_mul(&sa)? + noise.broadcast_mul(&s1)?
    }
}

/// Deterministic DDIM (eta 0) for epsilon prediction.
#[derive(Clone, Debug)]
pub struct DdimSampler {
    schedule: DdpmSchedule,
    timesteps: Vec<usize>,
    step_ratio: usize,
    final_alpha_cumprod: f64,
    clip: Option<f64>,
}

impl DdimSampler {
    pub fn new(cfg: &DiffusionConfig) -> Result<Self> {
        let schedule = DdpmSchedule::new(cfg)?;
        let step_ratio = cfg.num_train_timesteps / cfg.num_inference_steps;
        // "leading": 0, r, 2r, ... reversed.
        let timesteps = (0..cfg.num_inference_steps)
            .rev()
            .map(|i| i * step_ratio)
            .collect();
        let final_alpha_cumprod = if cfg.set_alpha_to_one {
            1.0
        } else {
            schedule.alphas_cumprod[0]
        };
        Ok(Self {
            schedule,
            timesteps,
            step_ratio,
            final_alpha_cumprod,
            clip: cfg.clip_sample.then_some(cfg.clip_sample_range),
        })
    }

    pub fn timesteps(&self) -> &[usize] {
        &self.timesteps
    }

    pub fn schedule(&self) -> &DdpmSchedule {
        &self.schedule
    }

    /// `x_{t-r}` from `x_t` and the predicted noise.
    pub fn step(&self, eps: &Tensor, t: usize, x_t: &Tensor) -> Result<Tensor> {
        let a_t = *self
            .schedule
            .alphas_cumprod
            .get(t)
            .ok_or_else(|| candle_core::Error::Msg(format!("timestep {t} out of range")))?;
        let a_prev = match t.checked_sub(self.step_ratio) {
            Some(p) => self.schedule.alphas_cumprod[p],
            None => self.final_alpha_cumprod,
        };
        let x0 = ((x_t - (eps * (1.0 - a_t).sqrt())?)? / a_t.sqrt())?;
        let x0 = match self.clip {
            Some(r) => x0.clamp(-r, r)?,
            None => x0,
        };
        (x0 * a_prev.sqrt())? + (eps * (1.0 - a_prev).sqrt())?
    }

    /// Runs every timestep from `noise`; `eps_fn(x_t, t)` predicts the noise.
    pub fn sample(
        &self,
        noise: Tensor,
        mut eps_fn: impl FnMut(&Tensor, usize) -> Result<Tensor>,
    ) -> Result<Tensor> {
        let mut x = noise;
        for &t in &self.timesteps {
            let eps = eps_fn(&x, t)?;
            x = self.step(&eps, t, &x)?;
        }
        Ok(x)
    }
}
