//! `config.json` of a policy checkpoint: which encoder, UNet and sampler, and how observations and
//! actions are shaped.

use std::collections::HashSet;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::PolicyError;
use crate::preprocess::ImagePreprocess;
use crate::schedule::DiffusionConfig;
use crate::unet::UnetConfig;
use crate::vision::VisionConfig;
pub use action_repr::ActionBase;

/// One action row of this station: translation (3) + 6D rotation (6) + hand joints (16).
pub const STATION_ACTION_DIM: usize = 3 + 6 + 16;
/// One state row: the same layout as an action row (observed EE pose, measured hand joints).
pub const STATION_STATE_DIM: usize = STATION_ACTION_DIM;

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Shown in `model_id`; an untrained checkpoint says so in its name.
    pub name: String,
    pub vision: VisionConfig,
    pub unet: UnetConfig,
    pub diffusion: DiffusionConfig,
    /// Camera names in the order their embeddings enter the global conditioning.
    #[serde(default = "default_cameras")]
    pub cameras: Vec<String>,
    #[serde(default = "default_obs_horizon")]
    pub obs_horizon: usize,
    #[serde(default = "default_action_horizon")]
    pub action_horizon: usize,
    #[serde(default = "default_dim")]
    pub action_dim: usize,
    #[serde(default = "default_dim")]
    pub state_dim: usize,
    /// `Some(n)`: the normalised state goes through `Linear(state_dim, n)` per observation step;
    /// `None`: it is concatenated as is.
    #[serde(default)]
    pub state_projection: Option<usize>,
    /// Frame preprocessing; `out_size` must equal `vision.image_size`.
    #[serde(default)]
    pub image: ImagePreprocess,
    /// A Hugging Face CLIP safetensors file, relative to the checkpoint folder, that supplies the
    /// `vision_model.*` tensors instead of `model.safetensors`.
    #[serde(default)]
    pub vision_weights: Option<String>,
    /// The row of the sampled chunk that is the action of the newest observed frame: the server
    /// plays the chunk from this row on. 0 for the policies trained here (their chunk starts at
    /// the current frame); `obs_horizon - 1` for a lerobot policy, whose chunk starts at the
    /// oldest observation step (delta indices `1 - n_obs_steps ..`) and which plays rows
    /// `n_obs_steps - 1 ..`.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub first_action_row: usize,
    /// What the arm's poses of state and action rows are expressed in: the last observed pose
    /// (the recipe's); `absolute` and `first_commanded` are the paper's ablation.
    #[serde(default, skip_serializing_if = "is_last_observed")]
    pub action_base: ActionBase,
}

fn is_last_observed(b: &ActionBase) -> bool {
    *b == ActionBase::LastObserved
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

fn err(field: impl Into<String>, message: impl Into<String>) -> PolicyError {
    PolicyError::config(field, message)
}

/// A candle error's message without the backtrace it carries when RUST_BACKTRACE is set.
fn first_line(e: &candle_core::Error) -> String {
    e.to_string().lines().next().unwrap_or_default().to_string()
}

fn default_cameras() -> Vec<String> {
    ["wrist_top", "wrist_bottom", "overhead"]
        .map(String::from)
        .to_vec()
}
fn default_obs_horizon() -> usize {
    2
}
fn default_action_horizon() -> usize {
    48
}
fn default_dim() -> usize {
    STATION_ACTION_DIM
}

impl PolicyConfig {
    fn with(name: &str, vision: VisionConfig, unet: UnetConfig) -> Self {
        let image = ImagePreprocess::clip(vision.image_size);
        Self {
            name: name.to_string(),
            vision,
            unet,
            diffusion: DiffusionConfig::default(),
            cameras: default_cameras(),
            obs_horizon: default_obs_horizon(),
            action_horizon: default_action_horizon(),
            action_dim: STATION_ACTION_DIM,
            state_dim: STATION_STATE_DIM,
            state_projection: None,
            image,
            vision_weights: None,
            first_action_row: 0,
            action_base: ActionBase::LastObserved,
        }
    }

    /// The paper's policy: CLIP ViT-B/16 and a UNet with down dims [256, 512, 1024].
    pub fn mimic_one() -> Self {
        Self::with(
            "mimic-one",
            VisionConfig::vit_b16(),
            UnetConfig::mimic_one(),
        )
    }

    /// Same structure with small encoder and UNet, for tests and the default station.
    pub fn tiny() -> Self {
        Self::with("tiny", VisionConfig::tiny(), UnetConfig::tiny())
    }

    /// Rows of a sampled chunk from the current frame's action on: `action_horizon -
    /// first_action_row`.
    pub fn playable_rows(&self) -> usize {
        self.action_horizon.saturating_sub(self.first_action_row)
    }

    /// Width of one observation step's state features in the global conditioning.
    pub fn state_feature_dim(&self) -> usize {
        self.state_projection.unwrap_or(self.state_dim)
    }

    /// Width of the UNet's global conditioning: per observation step every camera's embedding and
    /// the state features, over `obs_horizon` steps.
    pub fn global_cond_dim(&self) -> usize {
        self.obs_horizon * (self.cameras.len() * self.vision.hidden_size + self.state_feature_dim())
    }

    /// Reads and validates a `config.json`; errors name the file and the line/column or field.
    pub fn from_file(path: &Path) -> Result<Self, PolicyError> {
        let text = std::fs::read_to_string(path).map_err(|e| PolicyError::io(path, e))?;
        let cfg: Self = serde_json::from_str(&text).map_err(|e| PolicyError::json(path, &e))?;
        cfg.validate().map_err(|e| e.in_file(path))?;
        Ok(cfg)
    }

    pub fn to_json(&self) -> String {
        // Serialising plain structs of numbers and strings cannot fail.
        serde_json::to_string_pretty(self).expect("PolicyConfig serialises")
    }

    /// Checks everything the model code relies on, so that a bad config fails at load with the
    /// field's name instead of as a shape error deep in a forward pass.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.name.trim().is_empty() {
            return Err(err("name", "must not be empty"));
        }
        if self.action_dim != STATION_ACTION_DIM {
            return Err(err(
                "action_dim",
                format!(
                    "is {}, this station's actions have {STATION_ACTION_DIM} = 3 translation + 6 rotation (6D) + 16 hand joints",
                    self.action_dim
                ),
            ));
        }
        if self.state_dim != STATION_STATE_DIM {
            return Err(err(
                "state_dim",
                format!(
                    "is {}, this station's state has {STATION_STATE_DIM} = 3 + 6 + 16",
                    self.state_dim
                ),
            ));
        }
        if self.cameras.is_empty() {
            return Err(err("cameras", "must name at least one camera"));
        }
        let mut seen = HashSet::new();
        for (i, cam) in self.cameras.iter().enumerate() {
            if cam.trim().is_empty() {
                return Err(err(format!("cameras[{i}]"), "empty camera name"));
            }
            if !seen.insert(cam.as_str()) {
                return Err(err(
                    format!("cameras[{i}]"),
                    format!("camera `{cam}` listed twice"),
                ));
            }
        }
        if self.obs_horizon == 0 {
            return Err(err("obs_horizon", "must be at least 1"));
        }
        if self.action_horizon == 0 {
            return Err(err("action_horizon", "must be at least 1"));
        }
        if self.first_action_row >= self.action_horizon {
            return Err(err(
                "first_action_row",
                format!(
                    "is {}, must be below action_horizon {}",
                    self.first_action_row, self.action_horizon
                ),
            ));
        }
        if self.state_projection == Some(0) {
            return Err(err(
                "state_projection",
                "must be at least 1 (or null for no projection)",
            ));
        }
        self.validate_vision()?;
        self.validate_unet()?;
        let d = &self.diffusion;
        if d.num_train_timesteps == 0 {
            return Err(err("diffusion.num_train_timesteps", "must be at least 1"));
        }
        if d.num_inference_steps == 0 || d.num_inference_steps > d.num_train_timesteps {
            return Err(err(
                "diffusion.num_inference_steps",
                format!(
                    "is {}, must be in 1..={} (diffusion.num_train_timesteps)",
                    d.num_inference_steps, d.num_train_timesteps
                ),
            ));
        }
        if let Err(e) = crate::schedule::DdimSampler::new(d) {
            return Err(err("diffusion", first_line(&e)));
        }
        if self.image.out_size != self.vision.image_size {
            return Err(err(
                "image.out_size",
                format!(
                    "is {}, must equal vision.image_size {}",
                    self.image.out_size, self.vision.image_size
                ),
            ));
        }
        if !(self.image.crop > 0.0 && self.image.crop <= 1.0) {
            return Err(err(
                "image.crop",
                format!(
                    "is {}, must be in (0, 1] (the fraction of each side kept)",
                    self.image.crop
                ),
            ));
        }
        for c in 0..3 {
            if !self.image.mean[c].is_finite() {
                return Err(err(format!("image.mean[{c}]"), "must be finite"));
            }
            if !(self.image.std[c].is_finite() && self.image.std[c] > 0.0) {
                return Err(err(format!("image.std[{c}]"), "must be finite and > 0"));
            }
        }
        if let Some(file) = &self.vision_weights {
            let p = Path::new(file);
            if file.is_empty()
                || p.is_absolute()
                || p.components()
                    .any(|c| matches!(c, std::path::Component::ParentDir))
            {
                return Err(err(
                    "vision_weights",
                    format!(
                        "`{file}` must be a file name relative to the checkpoint folder, without `..`"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn validate_vision(&self) -> Result<(), PolicyError> {
        let v = &self.vision;
        for (field, value) in [
            ("vision.image_size", v.image_size),
            ("vision.patch_size", v.patch_size),
            ("vision.hidden_size", v.hidden_size),
            ("vision.num_hidden_layers", v.num_hidden_layers),
            ("vision.num_attention_heads", v.num_attention_heads),
            ("vision.intermediate_size", v.intermediate_size),
        ] {
            if value == 0 {
                return Err(err(field, "must be at least 1"));
            }
        }
        if !v.image_size.is_multiple_of(v.patch_size) {
            return Err(err(
                "vision.image_size",
                format!(
                    "{} is not a multiple of vision.patch_size {}",
                    v.image_size, v.patch_size
                ),
            ));
        }
        if !v.hidden_size.is_multiple_of(v.num_attention_heads) {
            return Err(err(
                "vision.hidden_size",
                format!(
                    "{} is not a multiple of vision.num_attention_heads {}",
                    v.hidden_size, v.num_attention_heads
                ),
            ));
        }
        if let Err(e) = v.validate() {
            return Err(err("vision", first_line(&e)));
        }
        if v.num_channels != 3 {
            return Err(err(
                "vision.num_channels",
                format!(
                    "is {}, the preprocessed camera images have 3 channels",
                    v.num_channels
                ),
            ));
        }
        Ok(())
    }

    fn validate_unet(&self) -> Result<(), PolicyError> {
        let u = &self.unet;
        if u.down_dims.is_empty() {
            return Err(err("unet.down_dims", "must have at least one level"));
        }
        if u.n_groups == 0 {
            return Err(err("unet.n_groups", "must be at least 1"));
        }
        for (i, &d) in u.down_dims.iter().enumerate() {
            if d == 0 || !d.is_multiple_of(u.n_groups) {
                return Err(err(
                    format!("unet.down_dims[{i}]"),
                    format!(
                        "{d} is not a positive multiple of unet.n_groups {}",
                        u.n_groups
                    ),
                ));
            }
        }
        if !u.down_dims[0].is_multiple_of(crate::unet::FINAL_BLOCK_GROUPS) {
            return Err(err(
                "unet.down_dims[0]",
                format!(
                    "{} is not a multiple of {}, the final block's GroupNorm groups (fixed, as in Diffusion Policy)",
                    u.down_dims[0],
                    crate::unet::FINAL_BLOCK_GROUPS
                ),
            ));
        }
        if u.kernel_size.is_multiple_of(2) {
            return Err(err(
                "unet.kernel_size",
                format!("{} must be odd", u.kernel_size),
            ));
        }
        if u.diffusion_step_embed_dim < 4 || !u.diffusion_step_embed_dim.is_multiple_of(2) {
            return Err(err(
                "unet.diffusion_step_embed_dim",
                format!("{} must be even and at least 4", u.diffusion_step_embed_dim),
            ));
        }
        // Every down level but the last halves the length and the up path doubles it back.
        let factor = 1usize << (u.down_dims.len() - 1);
        if !self.action_horizon.is_multiple_of(factor) {
            return Err(err(
                "action_horizon",
                format!(
                    "{} must be a multiple of {factor} for a UNet with {} levels",
                    self.action_horizon,
                    u.down_dims.len()
                ),
            ));
        }
        Ok(())
    }
}
