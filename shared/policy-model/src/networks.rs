//! The policy's networks (CLIP vision tower, optional state projection, UNet) and the one place the
//! global conditioning is laid out, shared by inference ([`crate::DiffusionPolicy`]) and training
//! ([`crate::training`]).
//!
//! Built from variables (a `VarMap`) the networks track gradients, but they hold copies of some
//! variables (fused q/k/v, bias-folded convolutions, concatenated FiLM projections): build them
//! again after each optimizer step.

use candle_core::{Result, Tensor};
use candle_nn::{Linear, Module, VarBuilder};

use crate::checkpoint::{STATE_PROJ_PREFIX, UNET_PREFIX};
use crate::config::PolicyConfig;
use crate::error::{CandleContext, PolicyError};
use crate::unet::ConditionalUnet1d;
use crate::vision::VisionEncoder;

pub struct PolicyNetworks {
    config: PolicyConfig,
    vision: VisionEncoder,
    unet: ConditionalUnet1d,
    state_proj: Option<Linear>,
}

impl PolicyNetworks {
    /// `root` holds `unet.*` (and `state_proj.*`), `vision` the Hugging Face CLIP tensors
    /// `vision_model.*`; both are the same builder when one file holds everything.
    pub fn new(
        config: &PolicyConfig,
        root: VarBuilder,
        vision: VarBuilder,
    ) -> std::result::Result<Self, PolicyError> {
        let vision = VisionEncoder::new(vision, &config.vision)
            .ctx(|| "building the vision encoder".to_string())?;
        let unet = ConditionalUnet1d::new(
            root.pp(UNET_PREFIX.trim_end_matches('.')),
            &config.unet,
            config.action_dim,
            config.global_cond_dim(),
        )
        .ctx(|| "building the UNet".to_string())?;
        let state_proj = match config.state_projection {
            Some(n) => Some(
                candle_nn::linear(
                    config.state_dim,
                    n,
                    root.pp(STATE_PROJ_PREFIX.trim_end_matches('.')),
                )
                .ctx(|| "building the state projection".to_string())?,
            ),
            None => None,
        };
        Ok(Self {
            config: config.clone(),
            vision,
            unet,
            state_proj,
        })
    }

    pub fn config(&self) -> &PolicyConfig {
        &self.config
    }

    pub fn vision(&self) -> &VisionEncoder {
        &self.vision
    }

    pub fn unet(&self) -> &ConditionalUnet1d {
        &self.unet
    }

    /// The global conditioning `[B, G]`: per observation step (oldest first) every camera's
    /// embedding in `config.cameras` order, then the state features (projected when the config
    /// says so). `embeddings`: `[B, obs_horizon, cameras, hidden]`; `state`: normalised
    /// `[B, obs_horizon, state_dim]`, in the embeddings' dtype.
    ///
    /// lerobot lays each step out as `[state, image features]`: the same numbers in another
    /// order, so a checkpoint moved between the two needs its FiLM input columns permuted.
    pub fn global_cond(&self, embeddings: &Tensor, state: &Tensor) -> Result<Tensor> {
        let (b, ho, ncam, d) = embeddings.dims4()?;
        let (_, _, s) = state.dims3()?;
        // 2-D, as every matmul of the model (see unet's module docs).
        let feats = match &self.state_proj {
            Some(p) => {
                let f = p.forward(&state.reshape((b * ho, s))?)?;
                let n = f.dim(1)?;
                f.reshape((b, ho, n))?
            }
            None => state.clone(),
        };
        let images = embeddings.reshape((b, ho, ncam * d))?;
        let g = Tensor::cat(&[&images, &feats], 2)?;
        let width = g.dim(2)?;
        g.reshape((b, ho * width))
    }
}
