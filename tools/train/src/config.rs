//! Every knob of a training run, saved with each checkpoint (`training_state.json`) so that a
//! resumed run continues the same run.

use policy_samples::augment::ColorJitter;
use serde::{Deserialize, Serialize};

use crate::adamw::AdamWParams;
use crate::ema::EmaDecay;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Every draw of the run (data order, augmentation, noise, timesteps, initial weights).
    pub seed: u64,
    pub batch_size: usize,
    /// Passes over the training samples; the run's length unless `steps` is set.
    pub epochs: u64,
    /// Optimizer steps in all, instead of `epochs` passes (the cosine runs over this length).
    pub steps: Option<u64>,
    /// Peak learning rate.
    pub lr: f64,
    pub adamw: AdamWParams,
    pub warmup_steps: u64,
    /// The EMA of the weights the checkpoint ships; `None` ships the trained weights themselves.
    pub ema: Option<EmaDecay>,
    /// Global gradient-norm clip; `None` for none.
    pub grad_clip_norm: Option<f64>,
    /// Random crop of this fraction of each side in training, the centre crop at inference
    /// (written into the checkpoint's `image.crop`); 1 for none.
    pub crop: f64,
    /// Colour jitter in training; `None` for none.
    pub color_jitter: Option<ColorJitter>,
    /// Fraction of the episodes held out for the validation loss (at least one episode when
    /// positive and the dataset has two or more).
    pub val_fraction: f64,
    /// Validation samples evaluated (the first of a fixed shuffle of the held-out frames).
    pub val_samples: usize,
    /// Steps between validations and between checkpoints (the last step always gets both).
    pub val_every: u64,
    pub save_every: u64,
    /// Compute dtype of the networks: the weights, moments and EMA stay f32 (mixed precision).
    pub bf16: bool,
}

impl TrainConfig {
    /// The mimic-one recipe (DESIGN section 1): AdamW lr 3e-4, weight decay 1e-6, cosine after
    /// 2000 warm-up steps, 120 epochs, random crop 0.95 and colour jitter; Diffusion Policy's EMA
    /// (power 0.75, max 0.9999); lerobot's gradient clip of 10 for diffusion; batch 64 as
    /// Diffusion Policy's real-world configs.
    pub fn mimic_one() -> Self {
        Self {
            seed: 0,
            batch_size: 64,
            epochs: 120,
            steps: None,
            lr: 3e-4,
            adamw: AdamWParams::MIMIC_ONE,
            warmup_steps: 2000,
            ema: Some(EmaDecay::DIFFUSION_POLICY),
            grad_clip_norm: Some(10.0),
            crop: 0.95,
            color_jitter: Some(ColorJitter::RECIPE),
            val_fraction: 0.1,
            val_samples: 256,
            val_every: 1000,
            save_every: 5000,
            bf16: false,
        }
    }

    /// Checks the values a run relies on; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        let bad = |field: &str, msg: String| Err(format!("`{field}`: {msg}"));
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        if self.steps.is_none() && self.epochs == 0 {
            return bad("epochs", "must be at least 1 (or give steps)".into());
        }
        if self.steps == Some(0) {
            return bad("steps", "must be at least 1".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad("lr", format!("{} must be positive", self.lr));
        }
        let a = &self.adamw;
        if !(0.0..1.0).contains(&a.beta1) || !(0.0..1.0).contains(&a.beta2) {
            return bad("adamw", "betas must be in [0, 1)".into());
        }
        if !(a.eps > 0.0 && a.weight_decay >= 0.0) {
            return bad("adamw", "eps must be positive, weight_decay not negative".into());
        }
        if let Some(c) = self.grad_clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return bad("grad_clip_norm", format!("{c} must be positive"));
        }
        if !(self.crop > 0.0 && self.crop <= 1.0) {
            return bad("crop", format!("{} must be in (0, 1]", self.crop));
        }
        if !(0.0..1.0).contains(&self.val_fraction) {
            return bad("val_fraction", format!("{} must be in [0, 1)", self.val_fraction));
        }
        if self.val_every == 0 || self.save_every == 0 {
            return bad("val_every / save_every", "must be at least 1".into());
        }
        if let Some(e) = &self.ema
            && !(e.max <= 1.0 && e.min >= 0.0 && e.inv_gamma > 0.0)
        {
            return bad("ema", "decay bounds must lie in [0, 1], inv_gamma positive".into());
        }
        Ok(())
    }
}
