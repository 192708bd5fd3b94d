//! Diffusion Policy's training loss over the networks the policy serves (lerobot's
//! `DiffusionModel.compute_loss` without padding mask): the UNet predicts the noise that DDPM's
//! forward process added to a normalised action chunk (epsilon prediction), and the loss is the
//! mean squared error of that prediction.
//!
//! The noise and timesteps are the caller's draws, so a step is reproducible. Gradients come
//! from `loss.backward()` when the networks were built from variables (built again for every step:
//! see [`PolicyNetworks`]); one AdamW step is
//! candle-nn's `AdamW`, which is torch's update with decoupled weight decay (checked against
//! `torch.optim.AdamW` in the tests).

use candle_core::{Result, Tensor};

use crate::error::PolicyError;
use crate::networks::PolicyNetworks;
use crate::schedule::DdpmSchedule;
use crate::unet::ConditionalUnet1d;

/// One batch of `B` training samples, normalised, with the forward diffusion's draws.
#[derive(Clone, Debug)]
pub struct DiffusionBatch {
    /// Preprocessed images `[B * obs_horizon * cameras, 3, S, S]`: sample-major, then observation
    /// step (oldest first), then camera in the config's order.
    pub pixels: Tensor,
    /// Normalised state `[B, obs_horizon, state_dim]`.
    pub state: Tensor,
    /// Normalised action chunk `[B, action_horizon, action_dim]`.
    pub actions: Tensor,
    /// The noise added to `actions` (same shape), which the UNet learns to predict.
    pub noise: Tensor,
    /// The diffusion timestep of each sample.
    pub timesteps: Vec<usize>,
}

impl DiffusionBatch {
    fn check(&self, networks: &PolicyNetworks) -> std::result::Result<(), PolicyError> {
        let c = networks.config();
        let b = self.timesteps.len();
        let s = c.vision.image_size;
        let expect = [
            (
                "pixels",
                &self.pixels,
                vec![b * c.obs_horizon * c.cameras.len(), 3, s, s],
            ),
            ("state", &self.state, vec![b, c.obs_horizon, c.state_dim]),
            (
                "actions",
                &self.actions,
                vec![b, c.action_horizon, c.action_dim],
            ),
            (
                "noise",
                &self.noise,
                vec![b, c.action_horizon, c.action_dim],
            ),
        ];
        for (input, t, want) in expect {
            if t.dims() != want.as_slice() {
                return Err(PolicyError::Input {
                    input: input.into(),
                    message: format!("shape {:?}, expected {want:?} for {b} timesteps", t.dims()),
                });
            }
        }
        Ok(())
    }
}

/// Mean squared error between the UNet's prediction on `actions` noised at `timesteps` (one per
/// sample) and the `noise`; `global_cond` is `[B, G]`.
pub fn epsilon_loss(
    unet: &ConditionalUnet1d,
    schedule: &DdpmSchedule,
    actions: &Tensor,
    noise: &Tensor,
    timesteps: &[usize],
    global_cond: &Tensor,
) -> Result<Tensor> {
    // The noising and the loss in f32 whatever the networks compute in (mixed precision: a bf16
    // square of the error would lose the small losses of a trained model).
    let f32 = candle_core::DType::F32;
    let noise = noise.to_dtype(f32)?;
    let noisy = schedule
        .add_noise(&actions.to_dtype(f32)?, &noise, timesteps)?
        .to_dtype(unet.dtype())?;
    let cond = unet.prepare(&global_cond.to_dtype(unet.dtype())?)?;
    let pred = unet.forward_timesteps(&noisy, timesteps, &cond)?;
    (pred.to_dtype(f32)? - noise)?.sqr()?.mean_all()
}

/// The whole policy's loss on one batch: every image through the vision tower, the global
/// conditioning of [`PolicyNetworks::global_cond`], then [`epsilon_loss`].
pub fn policy_loss(
    networks: &PolicyNetworks,
    schedule: &DdpmSchedule,
    batch: &DiffusionBatch,
) -> std::result::Result<Tensor, PolicyError> {
    batch.check(networks)?;
    let c = networks.config();
    let b = batch.timesteps.len();
    let dtype = networks.unet().dtype();
    let run = || -> Result<Tensor> {
        let emb = networks.vision().forward(&batch.pixels)?.reshape((
            b,
            c.obs_horizon,
            c.cameras.len(),
            c.vision.hidden_size,
        ))?;
        let gc = networks.global_cond(&emb, &batch.state.to_dtype(dtype)?)?;
        epsilon_loss(
            networks.unet(),
            schedule,
            &batch.actions,
            &batch.noise,
            &batch.timesteps,
            &gc,
        )
    };
    run().map_err(|source| PolicyError::Candle {
        context: "the diffusion training loss".into(),
        source,
    })
}
