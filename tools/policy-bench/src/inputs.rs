//! The one set of inputs both sides run on: preprocessed images of every camera and observation
//! step, the raw state and the initial noise, reproducible from a seed and written to a
//! safetensors file for the PyTorch side.

use std::collections::HashMap;
use std::path::Path;

use anyhow::{Context, Result};
use candle_core::{Device, Tensor};
use policy_model::checkpoint::seeded_normal;
use policy_model::{NormalizationStats, PolicyConfig};

pub struct Inputs {
    /// `[Ho * n_cameras, 3, S, S]`, step-major (all cameras of the oldest step first), already
    /// normalised with the encoder's mean/std.
    pub pixels: Tensor,
    /// `[Ho, state_dim]`, raw, inside the normalisation ranges.
    pub state: Tensor,
    /// `[1, Ha, action_dim]`.
    pub noise: Tensor,
}

impl Inputs {
    pub fn new(cfg: &PolicyConfig, stats: &NormalizationStats, seed: u64) -> Result<Self> {
        let dev = Device::Cpu;
        let n = cfg.obs_horizon * cfg.cameras.len();
        let (c, s) = (cfg.vision.num_channels, cfg.vision.image_size);
        // Standard normal is the scale of CLIP-normalised pixels (about -1.8..2.1).
        let pixels = Tensor::from_vec(seeded_normal(seed, n * c * s * s), (n, c, s, s), &dev)?;
        let (lo, hi) = (&stats.state.min, &stats.state.max);
        anyhow::ensure!(
            lo.len() == cfg.state_dim && hi.len() == cfg.state_dim,
            "normalisation ranges have {} dims, the config's state {}",
            lo.len(),
            cfg.state_dim
        );
        let z = seeded_normal(seed + 1, cfg.obs_horizon * cfg.state_dim);
        let state: Vec<f32> = z
            .iter()
            .enumerate()
            .map(|(i, z)| {
                let d = i % cfg.state_dim;
                // tanh keeps every value strictly inside its range.
                lo[d] + (hi[d] - lo[d]) * 0.5 * (1.0 + z.tanh())
            })
            .collect();
        let state = Tensor::from_vec(state, (cfg.obs_horizon, cfg.state_dim), &dev)?;
        let noise = seeded_normal(seed + 2, cfg.action_horizon * cfg.action_dim);
        let noise = Tensor::from_vec(noise, (1, cfg.action_horizon, cfg.action_dim), &dev)?;
        Ok(Self {
            pixels,
            state,
            noise,
        })
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        let map: HashMap<&str, Tensor> = [
            ("pixels", self.pixels.clone()),
            ("state", self.state.clone()),
            ("noise", self.noise.clone()),
        ]
        .into();
        candle_core::safetensors::save(&map, path)
            .with_context(|| format!("writing {}", path.display()))
    }
}
