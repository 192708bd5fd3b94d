//! LeRobot 0.4.4 `DiffusionPolicy` checkpoints to ours and back (docs/architecture.md section 7).
//!
//! A lerobot folder as `save_pretrained` writes it, plus its processors and one file of ours:
//!
//! ```text
//! <dir>/config.json                 lerobot's DiffusionConfig (draccus JSON, "type": "diffusion")
//! <dir>/model.safetensors           diffusion.unet.*, diffusion.rgb_encoder.clip.vision_model.*
//! <dir>/policy_preprocessor.json    its normalizer_processor step names the statistics file
//! <dir>/policy_postprocessor.json   its unnormalizer_processor step names the action statistics
//! <dir>/policy_*_processor.safetensors   observation.state.{min,max}, action.{min,max}
//! <dir>/clip_vision_config.json     Hugging Face CLIPVisionConfig of the image encoder
//! ```
//!
//! Our policy's image encoder is a CLIP vision tower whose pooled output is the image feature;
//! lerobot's is a ResNet (`DiffusionRgbEncoder`, whose config insists on `vision_backbone:
//! resnet*`). A lerobot policy we can run was trained with the encoder replaced by a module
//! holding a transformers `CLIPVisionModel` as `clip` (tools/reference/
//! lerobot_checkpoint_reference.py), so its tower is `diffusion.rgb_encoder.clip.vision_model.*`
//! and its sizes are in `clip_vision_config.json`; the tower may instead come from a Hugging Face
//! CLIP safetensors file ([`ImportOptions::vision`]). A checkpoint with ResNet weights is refused.
//! The replacement is fed pixels already normalised as CLIP's processor does (lerobot's VISUAL
//! normalisation IDENTITY), which is what our frame preprocessing produces.
//!
//! What differs besides the names ([`unet_name`]):
//! - the global conditioning: lerobot lays each observation step out as `[state, camera 0, ..]`,
//!   ours as `[camera 0, .., state]`, so the input columns of every FiLM projection
//!   (`cond_encoder.1.weight`) are permuted per observation step ([`CondLayout`]);
//! - the chunk: lerobot's starts at the oldest observation step and plays rows
//!   `n_obs_steps - 1 ..`; an imported config says so in `first_action_row`;
//! - normalisation of (near-)constant dimensions: lerobot's MIN_MAX rule, kept in
//!   `normalization.json` as `zero_range_eps` (see [`crate::normalize`]).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::Deserialize;
use serde::de::{Deserializer, IgnoredAny, MapAccess, Visitor};
use serde_json::{Value, json};

use crate::checkpoint::{self, Checkpoint, UNET_PREFIX, VISION_PREFIX};
use crate::config::{PolicyConfig, STATION_ACTION_DIM, STATION_STATE_DIM};
use crate::error::{CandleContext, PolicyError};
use crate::normalize::{MinMax, NormalizationStats, RANGE_EPS};
use crate::preprocess::ImagePreprocess;
use crate::schedule::DiffusionConfig;
use crate::unet::UnetConfig;
use crate::vision::{VisionActivation, VisionConfig};

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const PREPROCESSOR_FILE: &str = "policy_preprocessor.json";
pub const POSTPROCESSOR_FILE: &str = "policy_postprocessor.json";
/// The statistics files the exporter writes (lerobot names them after the step's index).
pub const NORMALIZER_STATE_FILE: &str =
    "policy_preprocessor_step_3_normalizer_processor.safetensors";
pub const UNNORMALIZER_STATE_FILE: &str =
    "policy_postprocessor_step_0_unnormalizer_processor.safetensors";
/// The replaced image encoder's sizes, a Hugging Face `CLIPVisionConfig` JSON.
pub const CLIP_VISION_CONFIG_FILE: &str = "clip_vision_config.json";
pub const LEROBOT_UNET_PREFIX: &str = "diffusion.unet.";
pub const LEROBOT_RGB_ENCODER_PREFIX: &str = "diffusion.rgb_encoder.";
/// Where the encoder replacement keeps its `CLIPVisionModel` (whose own names start with
/// `vision_model.`).
pub const LEROBOT_CLIP_PREFIX: &str = "diffusion.rgb_encoder.clip.";
const STATE_KEY: &str = "observation.state";
const IMAGE_KEY_PREFIX: &str = "observation.images.";
const ACTION_KEY: &str = "action";
/// lerobot's MIN_MAX `eps` default, for checkpoints of ours that have none.
const LEROBOT_EPS: f32 = 1e-8;
/// A buffer older transformers exports carry; not a parameter.
const POSITION_IDS: &str = "vision_model.embeddings.position_ids";

/// Our UNet tensor name (without `unet.`) of one of lerobot's `DiffusionConditionalUnet1d`:
/// `conv1`/`conv2` are our `blocks.0`/`blocks.1`, and the down/up-sampling conv
/// (`down_modules.i.2.weight`) sits one level deeper in ours (`down_modules.i.2.conv.weight`).
pub fn unet_name(lerobot: &str) -> String {
    let parts: Vec<&str> = lerobot.split('.').collect();
    if let [level @ ("down_modules" | "up_modules"), i, "2", leaf] = parts.as_slice() {
        return format!("{level}.{i}.2.conv.{leaf}");
    }
    parts
        .iter()
        .map(|p| match *p {
            "conv1" => "blocks.0",
            "conv2" => "blocks.1",
            other => other,
        })
        .collect::<Vec<_>>()
        .join(".")
}

/// The inverse of [`unet_name`].
pub fn lerobot_unet_name(ours: &str) -> String {
    let parts: Vec<&str> = ours.split('.').collect();
    if let [
        level @ ("down_modules" | "up_modules"),
        i,
        "2",
        "conv",
        leaf,
    ] = parts.as_slice()
    {
        return format!("{level}.{i}.2.{leaf}");
    }
    ours.replace(".blocks.0.", ".conv1.")
        .replace(".blocks.1.", ".conv2.")
}

/// Where the global conditioning's columns are laid out differently: per observation step,
/// lerobot's `[state, camera 0, camera 1, ...]` against our `[camera 0, camera 1, ..., state]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CondLayout {
    pub obs_horizon: usize,
    /// All cameras' embeddings of one step (`cameras * hidden`).
    pub image_width: usize,
    pub state_width: usize,
}

impl CondLayout {
    pub fn for_config(cfg: &PolicyConfig) -> Self {
        Self {
            obs_horizon: cfg.obs_horizon,
            image_width: cfg.cameras.len() * cfg.vision.hidden_size,
            state_width: cfg.state_feature_dim(),
        }
    }

    pub fn width(&self) -> usize {
        self.obs_horizon * (self.image_width + self.state_width)
    }

    /// For each of our global-conditioning columns, lerobot's column of the same feature.
    pub fn lerobot_columns(&self) -> Vec<u32> {
        let step = self.image_width + self.state_width;
        (0..self.width())
            .map(|j| {
                let (s, o) = (j / step, j % step);
                let o = if o < self.image_width {
                    self.state_width + o
                } else {
                    o - self.image_width
                };
                (s * step + o) as u32
            })
            .collect()
    }

    /// For each of lerobot's columns, ours of the same feature (the inverse permutation).
    pub fn our_columns(&self) -> Vec<u32> {
        let mut inv = vec![0u32; self.width()];
        for (ours, &theirs) in self.lerobot_columns().iter().enumerate() {
            inv[theirs as usize] = ours as u32;
        }
        inv
    }

    /// lerobot's `[B, G]` conditioning in our column order.
    pub fn global_cond(&self, lerobot: &Tensor) -> candle_core::Result<Tensor> {
        select_columns(lerobot, 0, &self.lerobot_columns())
    }

    /// A FiLM projection's `[2C, step_dim + G]` weight (or its gradient) with the input columns
    /// in our order: the step-embedding columns first, untouched.
    pub fn film_weight(&self, lerobot: &Tensor, step_dim: usize) -> candle_core::Result<Tensor> {
        select_columns(lerobot, step_dim, &self.lerobot_columns())
    }

    /// The inverse of [`Self::film_weight`]: our FiLM weight with lerobot's column order.
    pub fn lerobot_film_weight(
        &self,
        ours: &Tensor,
        step_dim: usize,
    ) -> candle_core::Result<Tensor> {
        select_columns(ours, step_dim, &self.our_columns())
    }
}

/// Columns `0..keep` as they are, then column `keep + perm[j]` at `keep + j`.
fn select_columns(t: &Tensor, keep: usize, perm: &[u32]) -> candle_core::Result<Tensor> {
    let mut cols: Vec<u32> = (0..keep as u32).collect();
    cols.extend(perm.iter().map(|c| c + keep as u32));
    let idx = Tensor::new(cols, t.device())?;
    t.index_select(&idx, 1)
}

fn is_film_weight(our_unet_name: &str) -> bool {
    our_unet_name.ends_with(".cond_encoder.1.weight")
}

fn interop(path: &Path, field: impl Into<String>, message: impl Into<String>) -> PolicyError {
    PolicyError::Interop {
        path: path.to_path_buf(),
        field: field.into(),
        message: message.into(),
    }
}

fn read_json(path: &Path) -> Result<Value, PolicyError> {
    let text = std::fs::read_to_string(path).map_err(|e| PolicyError::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| PolicyError::json(path, &e))
}

/// Typed reads of a JSON object's fields whose errors name the file and the field.
struct Fields<'a> {
    path: &'a Path,
    prefix: String,
    v: &'a Value,
}

impl<'a> Fields<'a> {
    fn new(path: &'a Path, v: &'a Value) -> Self {
        Self {
            path,
            prefix: String::new(),
            v,
        }
    }

    fn name(&self, key: &str) -> String {
        format!("{}{key}", self.prefix)
    }

    fn get(&self, key: &str) -> Result<&'a Value, PolicyError> {
        self.v
            .get(key)
            .ok_or_else(|| interop(self.path, self.name(key), "missing"))
    }

    fn bad(&self, key: &str, what: &str) -> PolicyError {
        let found = self.v.get(key).map(|v| v.to_string()).unwrap_or_default();
        interop(
            self.path,
            self.name(key),
            format!("is {found}, expected {what}"),
        )
    }

    fn usize(&self, key: &str) -> Result<usize, PolicyError> {
        self.get(key)?
            .as_u64()
            .map(|v| v as usize)
            .ok_or_else(|| self.bad(key, "a non-negative integer"))
    }

    fn opt_usize(&self, key: &str) -> Result<Option<usize>, PolicyError> {
        match self.v.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(_) => self.usize(key).map(Some),
        }
    }

    fn f64(&self, key: &str) -> Result<f64, PolicyError> {
        self.get(key)?
            .as_f64()
            .ok_or_else(|| self.bad(key, "a number"))
    }

    fn bool(&self, key: &str) -> Result<bool, PolicyError> {
        self.get(key)?
            .as_bool()
            .ok_or_else(|| self.bad(key, "true or false"))
    }

    fn str(&self, key: &str) -> Result<&'a str, PolicyError> {
        self.get(key)?
            .as_str()
            .ok_or_else(|| self.bad(key, "a string"))
    }

    fn usizes(&self, key: &str) -> Result<Vec<usize>, PolicyError> {
        let arr = self
            .get(key)?
            .as_array()
            .ok_or_else(|| self.bad(key, "a list of integers"))?;
        arr.iter()
            .map(|x| x.as_u64().map(|v| v as usize))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| self.bad(key, "a list of non-negative integers"))
    }

    fn object(&self, key: &str) -> Result<Fields<'a>, PolicyError> {
        let v = self.get(key)?;
        if !v.is_object() {
            return Err(self.bad(key, "an object"));
        }
        Ok(Fields {
            path: self.path,
            prefix: format!("{}.", self.name(key)),
            v,
        })
    }

    fn expect_str(&self, key: &str, want: &str, why: &str) -> Result<(), PolicyError> {
        let got = self.str(key)?;
        if got != want {
            return Err(interop(
                self.path,
                self.name(key),
                format!("is {got:?}, only {want:?} is supported: {why}"),
            ));
        }
        Ok(())
    }
}

/// The keys of a JSON object in file order (serde_json's `Value` sorts them): lerobot stacks the
/// cameras in the order of `input_features`.
#[derive(Deserialize)]
struct FeatureOrder {
    #[serde(deserialize_with = "keys_in_order")]
    input_features: Vec<String>,
}

fn keys_in_order<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<String>, D::Error> {
    struct Keys;
    impl<'de> Visitor<'de> for Keys {
        type Value = Vec<String>;
        fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
            f.write_str("an object")
        }
        fn visit_map<A: MapAccess<'de>>(self, mut m: A) -> Result<Vec<String>, A::Error> {
            let mut out = Vec::new();
            while let Some((k, IgnoredAny)) = m.next_entry::<String, IgnoredAny>()? {
                out.push(k);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Keys)
}

/// Where the CLIP vision tower and its sizes come from, and the imported config's name.
#[derive(Clone, Debug, Default)]
pub struct ImportOptions {
    /// A Hugging Face CLIP safetensors file (`vision_model.*`), for a checkpoint that carries no
    /// tower of its own.
    pub vision: Option<PathBuf>,
    /// A Hugging Face `CLIPVisionConfig` or `CLIPConfig` JSON (with `vision_config`); default:
    /// the checkpoint's `clip_vision_config.json`.
    pub vision_config: Option<PathBuf>,
    /// The imported config's `name`; default `lerobot-<folder name>`.
    pub name: Option<String>,
}

/// A lerobot checkpoint read into our form, nothing written yet.
pub struct Imported {
    pub config: PolicyConfig,
    pub stats: NormalizationStats,
    /// Our names, FiLM columns in our order.
    pub tensors: HashMap<String, Tensor>,
}

/// Reads a Hugging Face CLIP vision config (CLIPVisionConfig, or CLIPConfig's `vision_config`);
/// absent fields take transformers' defaults.
pub fn read_clip_vision_config(path: &Path) -> Result<VisionConfig, PolicyError> {
    let top = read_json(path)?;
    let (v, prefix) = match top.get("vision_config") {
        Some(v) => (v, "vision_config."),
        None => (&top, ""),
    };
    let f = Fields {
        path,
        prefix: prefix.into(),
        v,
    };
    let or = |key: &str, default: usize| -> Result<usize, PolicyError> {
        match v.get(key) {
            None => Ok(default),
            Some(_) => f.usize(key),
        }
    };
    let hidden_act = match v.get("hidden_act") {
        None => VisionActivation::QuickGelu,
        Some(_) => match f.str("hidden_act")? {
            "quick_gelu" => VisionActivation::QuickGelu,
            "gelu" => VisionActivation::Gelu,
            _ => return Err(f.bad("hidden_act", "\"quick_gelu\" or \"gelu\"")),
        },
    };
    Ok(VisionConfig {
        image_size: or("image_size", 224)?,
        patch_size: or("patch_size", 32)?,
        hidden_size: or("hidden_size", 768)?,
        num_hidden_layers: or("num_hidden_layers", 12)?,
        num_attention_heads: or("num_attention_heads", 12)?,
        intermediate_size: or("intermediate_size", 3072)?,
        layer_norm_eps: match v.get("layer_norm_eps") {
            None => 1e-5,
            Some(_) => f.f64("layer_norm_eps")?,
        },
        hidden_act,
        num_channels: or("num_channels", 3)?,
    })
}

/// Checks a lerobot `normalization_mapping` / `norm_map`: MIN_MAX for state and action, IDENTITY
/// for images (the CLIP replacement takes pixels already normalised as CLIP's are).
fn check_norm_map(f: &Fields) -> Result<(), PolicyError> {
    for (key, want, why) in [
        (
            "STATE",
            "MIN_MAX",
            "our normalization.json holds min/max ranges only",
        ),
        (
            "ACTION",
            "MIN_MAX",
            "our normalization.json holds min/max ranges only",
        ),
        (
            "VISUAL",
            "IDENTITY",
            "the CLIP encoder takes pixels normalised by our frame preprocessing (CLIP's mean/std)",
        ),
    ] {
        f.expect_str(key, want, why)?;
    }
    Ok(())
}

/// The policy config a lerobot `config.json` describes, refusing what our model cannot run.
fn import_config(dir: &Path, opts: &ImportOptions) -> Result<PolicyConfig, PolicyError> {
    let path = dir.join(CONFIG_FILE);
    let root = read_json(&path)?;
    let f = Fields::new(&path, &root);
    f.expect_str(
        "type",
        "diffusion",
        "this is lerobot's DiffusionPolicy importer",
    )?;
    if f.bool("use_separate_rgb_encoder_per_camera")? {
        return Err(interop(
            &path,
            "use_separate_rgb_encoder_per_camera",
            "is true; our policy shares one vision tower between the cameras",
        ));
    }
    if !f.bool("use_film_scale_modulation")? {
        return Err(interop(
            &path,
            "use_film_scale_modulation",
            "is false (FiLM bias only); our UNet's FiLM always has scale and bias",
        ));
    }
    f.expect_str(
        "noise_scheduler_type",
        "DDIM",
        "our sampler is DDIM (leading spacing, set_alpha_to_one), lerobot's DDPM sampling differs",
    )?;
    f.expect_str(
        "beta_schedule",
        "squaredcos_cap_v2",
        "the only noise schedule our sampler has",
    )?;
    f.expect_str(
        "prediction_type",
        "epsilon",
        "our UNet is sampled as a noise predictor",
    )?;
    check_norm_map(&f.object("normalization_mapping")?)?;

    // Features: the state, cameras, the action; nothing else.
    // `Value` sorts the keys; the file's order of the cameras comes from a second parse.
    let text = std::fs::read_to_string(&path).map_err(|e| PolicyError::io(&path, e))?;
    let order: FeatureOrder = serde_json::from_str(&text)
        .map_err(|_| interop(&path, "input_features", "missing or not an object"))?;
    let inputs = f.object("input_features")?;
    let mut cameras = Vec::new();
    let mut image_shapes = Vec::new();
    let mut has_state = false;
    for key in &order.input_features {
        let feat = inputs.object(key)?;
        let kind = feat.str("type")?;
        let shape = feat.usizes("shape")?;
        if key == STATE_KEY {
            if kind != "STATE" {
                return Err(feat.bad("type", "\"STATE\""));
            }
            if shape != [STATION_STATE_DIM] {
                return Err(interop(
                    &path,
                    feat.name("shape"),
                    format!(
                        "is {shape:?}, this station's state has {STATION_STATE_DIM} = 3 + 6 + 16"
                    ),
                ));
            }
            has_state = true;
        } else if let Some(cam) = key.strip_prefix(IMAGE_KEY_PREFIX) {
            if kind != "VISUAL" {
                return Err(feat.bad("type", "\"VISUAL\""));
            }
            cameras.push(cam.to_string());
            image_shapes.push((feat.name("shape"), shape));
        } else {
            return Err(interop(
                &path,
                format!("input_features.{key}"),
                format!(
                    "a {kind} input; our policy takes {STATE_KEY} and {IMAGE_KEY_PREFIX}<camera> only"
                ),
            ));
        }
    }
    if !has_state {
        return Err(interop(
            &path,
            format!("input_features.{STATE_KEY}"),
            "missing",
        ));
    }
    if cameras.is_empty() {
        return Err(interop(
            &path,
            "input_features",
            format!("no {IMAGE_KEY_PREFIX}<camera> input; our policy needs at least one camera"),
        ));
    }
    let outputs = f.object("output_features")?;
    let action = outputs.object(ACTION_KEY)?;
    let shape = action.usizes("shape")?;
    if shape != [STATION_ACTION_DIM] {
        return Err(interop(
            &path,
            action.name("shape"),
            format!(
                "is {shape:?}, this station's actions have {STATION_ACTION_DIM} = 3 translation + 6 rotation (6D) + 16 hand joints"
            ),
        ));
    }
    if let Some(extra) = outputs
        .v
        .as_object()
        .and_then(|m| m.keys().find(|k| *k != ACTION_KEY))
    {
        return Err(interop(
            &path,
            format!("output_features.{extra}"),
            "our policy outputs the action only",
        ));
    }

    let vision_path = opts
        .vision_config
        .clone()
        .unwrap_or_else(|| dir.join(CLIP_VISION_CONFIG_FILE));
    let vision = read_clip_vision_config(&vision_path)?;
    let s = vision.image_size;
    for (field, shape) in &image_shapes {
        if shape.as_slice() != [3, s, s] {
            return Err(interop(
                &path,
                field,
                format!(
                    "is {shape:?}, the CLIP tower of {} takes [3, {s}, {s}]",
                    vision_path.display()
                ),
            ));
        }
    }

    let num_train_timesteps = f.usize("num_train_timesteps")?;
    let obs_horizon = f.usize("n_obs_steps")?;
    let name = match &opts.name {
        Some(n) => n.clone(),
        None => format!(
            "lerobot-{}",
            dir.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| "import".into())
        ),
    };
    let cfg = PolicyConfig {
        name,
        image: ImagePreprocess::clip(s),
        vision,
        unet: UnetConfig {
            down_dims: f.usizes("down_dims")?,
            kernel_size: f.usize("kernel_size")?,
            n_groups: f.usize("n_groups")?,
            diffusion_step_embed_dim: f.usize("diffusion_step_embed_dim")?,
        },
        diffusion: DiffusionConfig {
            num_train_timesteps,
            beta_schedule: "squaredcos_cap_v2".into(),
            clip_sample: f.bool("clip_sample")?,
            clip_sample_range: f.f64("clip_sample_range")?,
            prediction_type: "epsilon".into(),
            num_inference_steps: f
                .opt_usize("num_inference_steps")?
                .unwrap_or(num_train_timesteps),
            // diffusers' DDIMScheduler defaults, which lerobot does not override.
            set_alpha_to_one: true,
            timestep_spacing: "leading".into(),
        },
        cameras,
        obs_horizon,
        action_horizon: f.usize("horizon")?,
        action_dim: STATION_ACTION_DIM,
        state_dim: STATION_STATE_DIM,
        state_projection: None,
        vision_weights: None,
        first_action_row: obs_horizon.saturating_sub(1),
        // lerobot's policies are trained on the dataset's rows as they are: the station's rows
        // are relative to the last observed pose.
        action_base: Default::default(),
    };
    cfg.validate().map_err(|e| e.in_file(&path))?;
    Ok(cfg)
}

fn load_safetensors(path: &Path) -> Result<HashMap<String, Tensor>, PolicyError> {
    if let Err(e) = std::fs::metadata(path) {
        return Err(PolicyError::io(path, e));
    }
    candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| PolicyError::Weights {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

fn save_safetensors(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<(), PolicyError> {
    candle_core::safetensors::save(tensors, path).map_err(|e| PolicyError::Weights {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// The statistics `step` of a processor file: its `state_file`'s tensors and its `eps`.
fn processor_stats(
    dir: &Path,
    file: &str,
    registry_name: &str,
) -> Result<(PathBuf, HashMap<String, Tensor>, f64), PolicyError> {
    let path = dir.join(file);
    let root = read_json(&path)?;
    let steps = root
        .get("steps")
        .and_then(Value::as_array)
        .ok_or_else(|| interop(&path, "steps", "missing or not a list"))?;
    let (i, step) = steps
        .iter()
        .enumerate()
        .find(|(_, s)| s.get("registry_name").and_then(Value::as_str) == Some(registry_name))
        .ok_or_else(|| {
            interop(
                &path,
                "steps",
                format!("no {registry_name:?} step (MIN_MAX statistics)"),
            )
        })?;
    let f = Fields {
        path: &path,
        prefix: format!("steps[{i}]."),
        v: step,
    };
    let config = f.object("config")?;
    check_norm_map(&config.object("norm_map")?)?;
    let eps = config.f64("eps")?;
    if !(eps.is_finite() && eps > 0.0) {
        return Err(config.bad("eps", "a positive number"));
    }
    let state_file = f.str("state_file")?;
    let stats_path = dir.join(state_file);
    let tensors = load_safetensors(&stats_path)?;
    Ok((stats_path, tensors, eps))
}

fn min_max(
    path: &Path,
    tensors: &HashMap<String, Tensor>,
    key: &str,
    dim: usize,
) -> Result<MinMax, PolicyError> {
    let read = |stat: &str| -> Result<Vec<f32>, PolicyError> {
        let name = format!("{key}.{stat}");
        let t = tensors
            .get(&name)
            .ok_or_else(|| PolicyError::MissingTensor {
                path: path.to_path_buf(),
                tensor: name.clone(),
                expected: vec![dim],
            })?;
        if t.dims() != [dim] {
            return Err(PolicyError::ShapeMismatch {
                path: path.to_path_buf(),
                tensor: name,
                expected: vec![dim],
                found: t.dims().to_vec(),
            });
        }
        t.to_dtype(DType::F32)
            .and_then(|t| t.to_vec1::<f32>())
            .ctx(|| format!("{}: reading {name}", path.display()))
    };
    Ok(MinMax {
        min: read("min")?,
        max: read("max")?,
    })
}

/// Reads a lerobot checkpoint folder into our config, statistics and tensors.
pub fn read_lerobot(dir: &Path, opts: &ImportOptions) -> Result<Imported, PolicyError> {
    if !dir.is_dir() {
        return Err(PolicyError::io(
            dir,
            std::io::Error::new(std::io::ErrorKind::NotFound, "checkpoint folder not found"),
        ));
    }
    let config = import_config(dir, opts)?;

    // Statistics: the state from the preprocessor, the action from the postprocessor (what
    // lerobot unnormalises with).
    let (state_path, state_tensors, eps) =
        processor_stats(dir, PREPROCESSOR_FILE, "normalizer_processor")?;
    let (action_path, action_tensors, action_eps) =
        processor_stats(dir, POSTPROCESSOR_FILE, "unnormalizer_processor")?;
    if action_eps != eps {
        return Err(interop(
            &dir.join(POSTPROCESSOR_FILE),
            "eps",
            format!("is {action_eps}, the preprocessor's is {eps}; one value is supported"),
        ));
    }
    let stats = NormalizationStats {
        state: min_max(&state_path, &state_tensors, STATE_KEY, config.state_dim)?,
        action: min_max(&action_path, &action_tensors, ACTION_KEY, config.action_dim)?,
        zero_range_eps: Some(eps as f32),
    };
    crate::Normalizer::new(stats.clone(), config.state_dim, config.action_dim)
        .map_err(|m| interop(&state_path, "statistics", m))?;

    // Weights, renamed to ours; the FiLM columns are permuted once the shapes are checked.
    let weights_path = dir.join(WEIGHTS_FILE);
    let weights = load_safetensors(&weights_path)?;
    let mut names: Vec<&String> = weights.keys().collect();
    names.sort();
    let mut tensors = HashMap::new();
    // Our name -> (file, its name there), for messages.
    let mut source: HashMap<String, (PathBuf, String)> = HashMap::new();
    let mut has_tower = false;
    for name in names {
        let t = &weights[name];
        let ours = if let Some(rest) = name.strip_prefix(LEROBOT_UNET_PREFIX) {
            format!("{UNET_PREFIX}{}", unet_name(rest))
        } else if let Some(rest) = name.strip_prefix(LEROBOT_CLIP_PREFIX) {
            if rest == POSITION_IDS {
                continue;
            }
            has_tower = true;
            rest.to_string()
        } else if name.starts_with(LEROBOT_RGB_ENCODER_PREFIX) {
            let backbone = read_json(&dir.join(CONFIG_FILE))
                .ok()
                .and_then(|v| v["vision_backbone"].as_str().map(String::from))
                .unwrap_or_else(|| "ResNet".into());
            return Err(interop(
                &weights_path,
                "vision_backbone",
                format!(
                    "tensor `{name}` is lerobot's {backbone} image encoder; our policy runs a CLIP vision \
                     tower: only a policy trained with the CLIP encoder replacement \
                     ({LEROBOT_CLIP_PREFIX}{VISION_PREFIX}*) can be imported"
                ),
            ));
        } else {
            return Err(PolicyError::UnexpectedTensor {
                path: weights_path.clone(),
                tensor: name.clone(),
                shape: t.dims().to_vec(),
            });
        };
        source.insert(ours.clone(), (weights_path.clone(), name.clone()));
        tensors.insert(ours, t.clone());
    }
    match (&opts.vision, has_tower) {
        (Some(file), true) => {
            return Err(interop(
                file,
                "vision",
                format!(
                    "{} carries its own CLIP tower ({LEROBOT_CLIP_PREFIX}{VISION_PREFIX}*), which the \
                     policy was trained with; --vision would replace it",
                    weights_path.display()
                ),
            ));
        }
        (Some(file), false) => {
            for (name, t) in load_safetensors(file)? {
                if name.starts_with(VISION_PREFIX) && name != POSITION_IDS {
                    source.insert(name.clone(), (file.clone(), name.clone()));
                    tensors.insert(name, t);
                }
            }
        }
        (None, true) => {}
        (None, false) => {
            return Err(interop(
                &weights_path,
                LEROBOT_CLIP_PREFIX.trim_end_matches('.'),
                format!(
                    "no CLIP vision tower ({LEROBOT_CLIP_PREFIX}{VISION_PREFIX}*); give one with \
                     --vision FILE (a Hugging Face CLIP safetensors file)"
                ),
            ));
        }
    }
    let lerobot_name = |ours: &str| -> (PathBuf, String) {
        match source.get(ours) {
            Some(s) => s.clone(),
            None => match ours.strip_prefix(UNET_PREFIX) {
                Some(rest) => (
                    weights_path.clone(),
                    format!("{LEROBOT_UNET_PREFIX}{}", lerobot_unet_name(rest)),
                ),
                None => match &opts.vision {
                    Some(file) => (file.clone(), ours.to_string()),
                    None => (weights_path.clone(), format!("{LEROBOT_CLIP_PREFIX}{ours}")),
                },
            },
        }
    };
    let expected: BTreeMap<String, Vec<usize>> =
        checkpoint::expected_tensors(&config).into_iter().collect();
    for (name, shape) in &expected {
        let (path, theirs) = lerobot_name(name);
        match tensors.get(name) {
            None => {
                return Err(PolicyError::MissingTensor {
                    path,
                    tensor: theirs,
                    expected: shape.clone(),
                });
            }
            Some(t) if t.dims() != shape.as_slice() => {
                return Err(PolicyError::ShapeMismatch {
                    path,
                    tensor: theirs,
                    expected: shape.clone(),
                    found: t.dims().to_vec(),
                });
            }
            Some(_) => {}
        }
    }
    if let Some(name) = tensors.keys().find(|n| !expected.contains_key(*n)) {
        let (path, theirs) = lerobot_name(name);
        return Err(PolicyError::UnexpectedTensor {
            path,
            tensor: theirs,
            shape: tensors[name].dims().to_vec(),
        });
    }
    let layout = CondLayout::for_config(&config);
    let step_dim = config.unet.diffusion_step_embed_dim;
    for (name, t) in tensors.iter_mut() {
        if is_film_weight(name) {
            *t = layout
                .film_weight(t, step_dim)
                .ctx(|| format!("{}: reordering {name}", weights_path.display()))?;
        }
    }
    Ok(Imported {
        config,
        stats,
        tensors,
    })
}

fn write_text(path: &Path, text: &str) -> Result<(), PolicyError> {
    std::fs::write(path, text).map_err(|e| PolicyError::io(path, e))
}

fn pretty(v: &Value) -> String {
    // A Value built here from numbers and strings always serialises.
    serde_json::to_string_pretty(v).expect("JSON value serialises") + "\n"
}

/// Imports a lerobot checkpoint folder `dir` into our checkpoint folder `out` (config.json,
/// model.safetensors, normalization.json), then opens it as the policy server would.
pub fn import_lerobot(
    dir: &Path,
    out: &Path,
    opts: &ImportOptions,
) -> Result<PolicyConfig, PolicyError> {
    let imported = read_lerobot(dir, opts)?;
    std::fs::create_dir_all(out).map_err(|e| PolicyError::io(out, e))?;
    save_safetensors(&imported.tensors, &out.join(checkpoint::WEIGHTS_FILE))?;
    write_text(
        &out.join(checkpoint::CONFIG_FILE),
        &(imported.config.to_json() + "\n"),
    )?;
    write_text(
        &out.join(checkpoint::NORMALIZATION_FILE),
        &(imported.stats.to_json() + "\n"),
    )?;
    Checkpoint::open(out)?;
    Ok(imported.config)
}

/// How to fill what our checkpoint does not say.
#[derive(Clone, Debug, Default)]
pub struct ExportOptions {
    /// lerobot's `n_action_steps` (how many rows `select_action` plays before sampling again);
    /// default `min(8, horizon - n_obs_steps + 1)`.
    pub n_action_steps: Option<usize>,
}

fn feature(kind: &str, shape: &[usize]) -> Value {
    json!({"type": kind, "shape": shape})
}

/// A JSON object written in the order given (serde_json's `Value` sorts keys, and lerobot stacks
/// the cameras in the order of `input_features`).
enum Ordered {
    Value(Value),
    Object(Vec<(&'static str, Ordered)>),
    Named(Vec<(String, Ordered)>),
    List(Vec<Ordered>),
}

impl From<Value> for Ordered {
    fn from(v: Value) -> Self {
        Ordered::Value(v)
    }
}

impl serde::Serialize for Ordered {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap;
        match self {
            Ordered::Value(v) => v.serialize(s),
            Ordered::Object(entries) => {
                let mut m = s.serialize_map(Some(entries.len()))?;
                for (k, v) in entries {
                    m.serialize_entry(k, v)?;
                }
                m.end()
            }
            Ordered::Named(entries) => {
                let mut m = s.serialize_map(Some(entries.len()))?;
                for (k, v) in entries {
                    m.serialize_entry(k, v)?;
                }
                m.end()
            }
            Ordered::List(items) => {
                use serde::ser::SerializeSeq;
                let mut q = s.serialize_seq(Some(items.len()))?;
                for v in items {
                    q.serialize_element(v)?;
                }
                q.end()
            }
        }
    }
}

fn pretty_ordered(v: &Ordered) -> String {
    // Numbers and strings only: serialising cannot fail.
    serde_json::to_string_pretty(v).expect("JSON serialises") + "\n"
}

/// Writes our checkpoint `ckpt` as a lerobot folder `out` that `DiffusionPolicy.from_pretrained`
/// loads with the CLIP encoder replacement (module docs).
pub fn export_lerobot(ckpt: &Path, out: &Path, opts: &ExportOptions) -> Result<(), PolicyError> {
    let opened = Checkpoint::open(ckpt)?;
    let cfg = opened.config.clone();
    let config_path = ckpt.join(checkpoint::CONFIG_FILE);
    if cfg.state_projection.is_some() {
        return Err(interop(
            &config_path,
            "state_projection",
            "lerobot's DiffusionPolicy concatenates the state unprojected",
        ));
    }
    let ho = cfg.obs_horizon;
    if cfg.first_action_row != ho - 1 {
        return Err(interop(
            &config_path,
            "first_action_row",
            format!(
                "is {}, lerobot plays its chunk from row n_obs_steps - 1 = {}: exported, the policy \
                 would act {} steps off",
                cfg.first_action_row,
                ho - 1,
                (ho - 1).abs_diff(cfg.first_action_row)
            ),
        ));
    }
    let factor = 1usize << cfg.unet.down_dims.len();
    if !cfg.action_horizon.is_multiple_of(factor) {
        return Err(interop(
            &config_path,
            "action_horizon",
            format!(
                "{} is not a multiple of {factor}, which lerobot's DiffusionConfig requires for {} levels",
                cfg.action_horizon,
                cfg.unet.down_dims.len()
            ),
        ));
    }
    let d = &cfg.diffusion;
    if !d.set_alpha_to_one || d.timestep_spacing != "leading" {
        return Err(interop(
            &config_path,
            "diffusion",
            "lerobot's DDIMScheduler has set_alpha_to_one and leading spacing",
        ));
    }
    let stats = opened.normalizer.stats().clone();
    let norm_path = ckpt.join(checkpoint::NORMALIZATION_FILE);
    let eps = match stats.zero_range_eps {
        Some(e) => e,
        None => {
            for (name, mm) in [("state", &stats.state), ("action", &stats.action)] {
                if let Some(i) = (0..mm.min.len()).find(|&i| mm.max[i] - mm.min[i] < RANGE_EPS) {
                    return Err(interop(
                        &norm_path,
                        format!("{name}.min[{i}]"),
                        format!(
                            "range {} is below {RANGE_EPS}: our normaliser maps this dimension as \
                             Diffusion Policy does, lerobot's MIN_MAX differently, so the exported \
                             policy would see other values",
                            mm.max[i] - mm.min[i]
                        ),
                    ));
                }
            }
            LEROBOT_EPS
        }
    };
    let n_action_steps = opts
        .n_action_steps
        .unwrap_or_else(|| 8.min(cfg.action_horizon - ho + 1));
    if n_action_steps == 0 || n_action_steps > cfg.action_horizon - ho + 1 {
        return Err(interop(
            &config_path,
            "n_action_steps",
            format!(
                "{n_action_steps} must be in 1..={} (horizon - n_obs_steps + 1)",
                cfg.action_horizon - ho + 1
            ),
        ));
    }

    // Weights under lerobot's names, FiLM columns in lerobot's order.
    let layout = CondLayout::for_config(&cfg);
    let step_dim = cfg.unet.diffusion_step_embed_dim;
    let mut files = vec![opened.weights_path.clone()];
    if let Some((p, _)) = &opened.vision {
        files.push(p.clone());
    }
    drop(opened);
    let expected: HashMap<String, Vec<usize>> =
        checkpoint::expected_tensors(&cfg).into_iter().collect();
    let vision_expected: HashMap<String, Vec<usize>> =
        checkpoint::vision_tensors(&cfg).into_iter().collect();
    let mut tensors = HashMap::new();
    for file in &files {
        for (name, t) in load_safetensors(file)? {
            if !(expected.contains_key(&name) || vision_expected.contains_key(&name)) {
                // A CLIP file's text tower and projections.
                continue;
            }
            let (theirs, t) = if let Some(rest) = name.strip_prefix(UNET_PREFIX) {
                let t = if is_film_weight(rest) {
                    layout
                        .lerobot_film_weight(&t, step_dim)
                        .ctx(|| format!("{}: reordering {name}", file.display()))?
                } else {
                    t
                };
                (
                    format!("{LEROBOT_UNET_PREFIX}{}", lerobot_unet_name(rest)),
                    t,
                )
            } else {
                (format!("{LEROBOT_CLIP_PREFIX}{name}"), t)
            };
            tensors.insert(theirs, t);
        }
    }

    let s = cfg.vision.image_size;
    let features = |with_action: bool| -> Ordered {
        let mut f = vec![(
            STATE_KEY.to_string(),
            feature("STATE", &[cfg.state_dim]).into(),
        )];
        for cam in &cfg.cameras {
            f.push((
                format!("{IMAGE_KEY_PREFIX}{cam}"),
                feature("VISUAL", &[3, s, s]).into(),
            ));
        }
        if with_action {
            f.push((
                ACTION_KEY.to_string(),
                feature("ACTION", &[cfg.action_dim]).into(),
            ));
        }
        Ordered::Named(f)
    };
    let outputs = json!({ACTION_KEY: feature("ACTION", &[cfg.action_dim])});
    let norm_map = || -> Ordered {
        Ordered::Object(vec![
            ("VISUAL", json!("IDENTITY").into()),
            ("STATE", json!("MIN_MAX").into()),
            ("ACTION", json!("MIN_MAX").into()),
        ])
    };
    // Every field of lerobot 0.4.4's DiffusionConfig, in its order; those our checkpoint does
    // not decide at lerobot's defaults (the ResNet fields are unused by the CLIP replacement).
    let o = |v: Value| -> Ordered { v.into() };
    let lerobot_cfg = Ordered::Object(vec![
        ("type", o(json!("diffusion"))),
        ("n_obs_steps", o(json!(ho))),
        ("input_features", features(false)),
        ("output_features", o(outputs)),
        ("device", o(json!("cpu"))),
        ("use_amp", o(json!(false))),
        ("use_peft", o(json!(false))),
        ("push_to_hub", o(json!(false))),
        ("repo_id", o(Value::Null)),
        ("private", o(Value::Null)),
        ("tags", o(Value::Null)),
        ("license", o(Value::Null)),
        ("pretrained_path", o(Value::Null)),
        ("horizon", o(json!(cfg.action_horizon))),
        ("n_action_steps", o(json!(n_action_steps))),
        ("normalization_mapping", norm_map()),
        (
            "drop_n_last_frames",
            o(json!(
                (cfg.action_horizon + 1).saturating_sub(n_action_steps + ho)
            )),
        ),
        ("vision_backbone", o(json!("resnet18"))),
        ("resize_shape", o(Value::Null)),
        ("crop_ratio", o(json!(1.0))),
        ("crop_shape", o(Value::Null)),
        ("crop_is_random", o(json!(true))),
        ("pretrained_backbone_weights", o(Value::Null)),
        ("use_group_norm", o(json!(true))),
        ("spatial_softmax_num_keypoints", o(json!(32))),
        ("use_separate_rgb_encoder_per_camera", o(json!(false))),
        ("down_dims", o(json!(cfg.unet.down_dims))),
        ("kernel_size", o(json!(cfg.unet.kernel_size))),
        ("n_groups", o(json!(cfg.unet.n_groups))),
        (
            "diffusion_step_embed_dim",
            o(json!(cfg.unet.diffusion_step_embed_dim)),
        ),
        ("use_film_scale_modulation", o(json!(true))),
        ("noise_scheduler_type", o(json!("DDIM"))),
        ("num_train_timesteps", o(json!(d.num_train_timesteps))),
        ("beta_schedule", o(json!(d.beta_schedule))),
        ("beta_start", o(json!(0.0001))),
        ("beta_end", o(json!(0.02))),
        ("prediction_type", o(json!(d.prediction_type))),
        ("clip_sample", o(json!(d.clip_sample))),
        ("clip_sample_range", o(json!(d.clip_sample_range))),
        ("num_inference_steps", o(json!(d.num_inference_steps))),
        ("compile_model", o(json!(false))),
        ("compile_mode", o(json!("reduce-overhead"))),
        ("do_mask_loss_for_padding", o(json!(false))),
        ("optimizer_lr", o(json!(0.0001))),
        ("optimizer_betas", o(json!([0.95, 0.999]))),
        ("optimizer_eps", o(json!(1e-8))),
        ("optimizer_weight_decay", o(json!(1e-6))),
        ("scheduler_name", o(json!("cosine"))),
        ("scheduler_warmup_steps", o(json!(500))),
    ]);
    let v = &cfg.vision;
    let vision_cfg = json!({
        "model_type": "clip_vision_model",
        "hidden_size": v.hidden_size,
        "intermediate_size": v.intermediate_size,
        "num_hidden_layers": v.num_hidden_layers,
        "num_attention_heads": v.num_attention_heads,
        "num_channels": v.num_channels,
        "image_size": v.image_size,
        "patch_size": v.patch_size,
        "hidden_act": match v.hidden_act {
            VisionActivation::QuickGelu => "quick_gelu",
            VisionActivation::Gelu => "gelu",
        },
        "layer_norm_eps": v.layer_norm_eps,
    });
    let normalizer_config = |features: Ordered| {
        Ordered::Object(vec![
            ("eps", o(json!(eps as f64))),
            ("features", features),
            ("norm_map", norm_map()),
        ])
    };
    let device_step = || {
        o(json!({
            "registry_name": "device_processor",
            "config": {"device": "cpu", "float_dtype": null},
        }))
    };
    let step = |name: &'static str, config: Ordered, file: &str| {
        Ordered::Object(vec![
            ("registry_name", o(json!(name))),
            ("config", config),
            ("state_file", o(json!(file))),
        ])
    };
    let pre = Ordered::Object(vec![
        ("name", o(json!("policy_preprocessor"))),
        (
            "steps",
            Ordered::List(vec![
                o(json!({
                    "registry_name": "rename_observations_processor",
                    "config": {"rename_map": {}},
                })),
                o(json!({"registry_name": "to_batch_processor", "config": {}})),
                device_step(),
                step(
                    "normalizer_processor",
                    normalizer_config(features(true)),
                    NORMALIZER_STATE_FILE,
                ),
            ]),
        ),
    ]);
    let action_only = Ordered::Named(vec![(
        ACTION_KEY.to_string(),
        feature("ACTION", &[cfg.action_dim]).into(),
    )]);
    let post = Ordered::Object(vec![
        ("name", o(json!("policy_postprocessor"))),
        (
            "steps",
            Ordered::List(vec![
                step(
                    "unnormalizer_processor",
                    normalizer_config(action_only),
                    UNNORMALIZER_STATE_FILE,
                ),
                device_step(),
            ]),
        ),
    ]);
    // Both steps hold every statistic, as lerobot's own save does.
    let stat = |v: &[f32]| Tensor::new(v, &Device::Cpu).ctx(|| "statistics".to_string());
    let mut stat_tensors = HashMap::new();
    for (key, mm) in [(STATE_KEY, &stats.state), (ACTION_KEY, &stats.action)] {
        stat_tensors.insert(format!("{key}.min"), stat(&mm.min)?);
        stat_tensors.insert(format!("{key}.max"), stat(&mm.max)?);
    }

    std::fs::create_dir_all(out).map_err(|e| PolicyError::io(out, e))?;
    save_safetensors(&tensors, &out.join(WEIGHTS_FILE))?;
    write_text(&out.join(CONFIG_FILE), &pretty_ordered(&lerobot_cfg))?;
    write_text(&out.join(CLIP_VISION_CONFIG_FILE), &pretty(&vision_cfg))?;
    write_text(&out.join(PREPROCESSOR_FILE), &pretty_ordered(&pre))?;
    write_text(&out.join(POSTPROCESSOR_FILE), &pretty_ordered(&post))?;
    save_safetensors(&stat_tensors, &out.join(NORMALIZER_STATE_FILE))?;
    save_safetensors(&stat_tensors, &out.join(UNNORMALIZER_STATE_FILE))?;
    Ok(())
}
