//! The checkpoint folder and its validation.
//!
//! ```text
//! <dir>/config.json          PolicyConfig
//! <dir>/model.safetensors    vision_model.* (unless config.vision_weights), unet.*, state_proj.*
//! <dir>/normalization.json   {"state": {"min": [..], "max": [..]}, "action": {..}}
//! <dir>/<vision_weights>     optional Hugging Face CLIP file supplying vision_model.*
//! ```
//!
//! [`Checkpoint::open`] reads the config and the safetensors headers and compares every tensor's
//! name, shape and dtype with what the config builds, before anything is built: a wrong file fails
//! with the file and tensor in the message instead of half way through construction.

use std::collections::{BTreeMap, HashMap};
use std::io::Read;
use std::path::{Path, PathBuf};

use candle_core::safetensors::MmapedSafetensors;
use candle_core::{DType, Device, Tensor};
use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;

use crate::config::PolicyConfig;
use crate::error::{CandleContext, PolicyError};
use crate::normalize::{NormalizationStats, Normalizer};

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const NORMALIZATION_FILE: &str = "normalization.json";
pub const VISION_PREFIX: &str = "vision_model.";
pub const UNET_PREFIX: &str = "unet.";
pub const STATE_PROJ_PREFIX: &str = "state_proj.";

/// Tensors a Hugging Face CLIP file may hold besides the vision tower: the text tower, the
/// projections, `logit_scale`, and the `position_ids` buffer of older exports.
fn ignored_in_vision_file(name: &str) -> bool {
    !name.starts_with(VISION_PREFIX) || name == "vision_model.embeddings.position_ids"
}

/// `vision_model.*` tensors the encoder reads, with their shapes.
pub fn vision_tensors(cfg: &PolicyConfig) -> Vec<(String, Vec<usize>)> {
    crate::vision::expected_tensors(&cfg.vision)
        .into_iter()
        .map(|(name, shape)| {
            // The encoder reads from the root of a CLIP file; accept either naming of its list.
            if name.starts_with(VISION_PREFIX) {
                (name, shape)
            } else {
                (format!("{VISION_PREFIX}{name}"), shape)
            }
        })
        .collect()
}

/// `unet.*` and `state_proj.*` tensors, with their shapes.
pub fn head_tensors(cfg: &PolicyConfig) -> Vec<(String, Vec<usize>)> {
    let mut out: Vec<_> =
        crate::unet::expected_tensors(&cfg.unet, cfg.action_dim, cfg.global_cond_dim())
            .into_iter()
            .map(|(name, shape)| (format!("{UNET_PREFIX}{name}"), shape))
            .collect();
    if let Some(n) = cfg.state_projection {
        out.push((format!("{STATE_PROJ_PREFIX}weight"), vec![n, cfg.state_dim]));
        out.push((format!("{STATE_PROJ_PREFIX}bias"), vec![n]));
    }
    out
}

/// Everything `model.safetensors` must hold for this config.
pub fn expected_tensors(cfg: &PolicyConfig) -> Vec<(String, Vec<usize>)> {
    let mut out = if cfg.vision_weights.is_some() {
        Vec::new()
    } else {
        vision_tensors(cfg)
    };
    out.extend(head_tensors(cfg));
    out
}

/// Total number of parameters the config builds.
pub fn parameter_count(cfg: &PolicyConfig) -> usize {
    vision_tensors(cfg)
        .iter()
        .chain(head_tensors(cfg).iter())
        .map(|(_, s)| s.iter().product::<usize>())
        .sum()
}

/// An opened, validated checkpoint; nothing is built yet.
pub struct Checkpoint {
    pub dir: PathBuf,
    pub config: PolicyConfig,
    pub normalizer: Normalizer,
    pub weights_path: PathBuf,
    pub weights: MmapedSafetensors,
    /// `(path, file)` of `config.vision_weights`.
    pub vision: Option<(PathBuf, MmapedSafetensors)>,
}

impl Checkpoint {
    pub fn open(dir: &Path) -> Result<Self, PolicyError> {
        if !dir.is_dir() {
            return Err(PolicyError::io(
                dir,
                std::io::Error::new(std::io::ErrorKind::NotFound, "checkpoint folder not found"),
            ));
        }
        let config = PolicyConfig::from_file(&dir.join(CONFIG_FILE))?;
        let normalizer = Normalizer::from_file(
            &dir.join(NORMALIZATION_FILE),
            config.state_dim,
            config.action_dim,
        )?;
        let weights_path = dir.join(WEIGHTS_FILE);
        let weights = open_safetensors(&weights_path)?;
        let vision = match &config.vision_weights {
            None => {
                validate_tensors(&weights_path, &weights, &expected_tensors(&config), |_| {
                    false
                })?;
                None
            }
            Some(file) => {
                let path = dir.join(file);
                let st = open_safetensors(&path)?;
                validate_tensors(&path, &st, &vision_tensors(&config), ignored_in_vision_file)?;
                // The policy file must not carry a second, silently unused vision tower.
                validate_tensors(&weights_path, &weights, &head_tensors(&config), |_| false)?;
                Some((path, st))
            }
        };
        Ok(Self {
            dir: dir.to_path_buf(),
            config,
            normalizer,
            weights_path,
            weights,
            vision,
        })
    }

    /// The first tensor holding NaN or infinity, as `(file, tensor)`; reads every weight.
    pub fn find_non_finite(&self) -> Result<Option<(PathBuf, String)>, PolicyError> {
        let mut files = vec![(&self.weights_path, &self.weights)];
        if let Some((p, st)) = &self.vision {
            files.push((p, st));
        }
        for (path, st) in files {
            let mut names: Vec<String> = st.tensors().into_iter().map(|(n, _)| n).collect();
            names.sort();
            for name in names {
                let view = st
                    .get(&name)
                    .ctx(|| format!("{}: {name}", path.display()))?;
                let Ok(dtype) = DType::try_from(view.dtype()) else {
                    continue;
                };
                if !dtype.is_float() {
                    continue;
                }
                let t = st
                    .load(&name, &Device::Cpu)
                    .and_then(|t| t.to_dtype(DType::F32))
                    .and_then(|t| t.flatten_all())
                    .and_then(|t| t.to_vec1::<f32>())
                    .ctx(|| format!("{}: reading {name}", path.display()))?;
                if t.iter().any(|x| !x.is_finite()) {
                    return Ok(Some((path.clone(), name)));
                }
            }
        }
        Ok(None)
    }

    /// A short hash of the weight file(s) (64-bit FNV-1a over words, 12 hex digits).
    pub fn weights_hash(&self) -> Result<String, PolicyError> {
        let mut h = Fnv1a::new();
        h.file(&self.weights_path)?;
        if let Some((p, _)) = &self.vision {
            h.file(p)?;
        }
        Ok(format!("{:012x}", h.0 >> 16))
    }
}

fn open_safetensors(path: &Path) -> Result<MmapedSafetensors, PolicyError> {
    if let Err(e) = std::fs::metadata(path) {
        return Err(PolicyError::io(path, e));
    }
    // SAFETY: the file is mapped read-only; a checkpoint must not be rewritten while a policy
    // process has it open (new checkpoints go to new folders; docs/architecture.md section 8).
    unsafe { MmapedSafetensors::new(path) }.map_err(|e| PolicyError::Weights {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Compares a file's tensors with the expected list: dtype first (F32/F16/BF16), then missing,
/// wrong shape, unexpected. Reports the first problem in name order.
pub fn validate_tensors(
    path: &Path,
    st: &MmapedSafetensors,
    expected: &[(String, Vec<usize>)],
    ignore: impl Fn(&str) -> bool,
) -> Result<(), PolicyError> {
    let mut found: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (name, view) in st.tensors() {
        if ignore(&name) {
            continue;
        }
        let supported = matches!(
            DType::try_from(view.dtype()),
            Ok(DType::F32 | DType::F16 | DType::BF16)
        );
        if !supported {
            return Err(PolicyError::UnsupportedDtype {
                path: path.to_path_buf(),
                tensor: name,
                dtype: format!("{:?}", view.dtype()),
            });
        }
        found.insert(name, view.shape().to_vec());
    }
    let mut expected_sorted: Vec<_> = expected.iter().collect();
    expected_sorted.sort();
    for (name, shape) in &expected_sorted {
        match found.get(name) {
            None => {
                return Err(PolicyError::MissingTensor {
                    path: path.to_path_buf(),
                    tensor: name.clone(),
                    expected: shape.clone(),
                });
            }
            Some(f) if f != shape => {
                return Err(PolicyError::ShapeMismatch {
                    path: path.to_path_buf(),
                    tensor: name.clone(),
                    expected: shape.clone(),
                    found: f.clone(),
                });
            }
            Some(_) => {}
        }
    }
    let names: HashMap<&str, ()> = expected.iter().map(|(n, _)| (n.as_str(), ())).collect();
    if let Some((name, shape)) = found.iter().find(|(n, _)| !names.contains_key(n.as_str())) {
        return Err(PolicyError::UnexpectedTensor {
            path: path.to_path_buf(),
            tensor: name.clone(),
            shape: shape.clone(),
        });
    }
    Ok(())
}

const FNV_PRIME: u64 = 0x0000_0100_0000_01b3;

struct Fnv1a(u64);

impl Fnv1a {
    fn new() -> Self {
        Self(0xcbf2_9ce4_8422_2325)
    }
    fn update(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
    }
    /// FNV-1a over 8-byte little-endian words (then the tail bytewise): a weights file of
    /// hundreds of MB is hashed at memory speed.
    fn update_words(&mut self, bytes: &[u8]) {
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            // chunks_exact(8) yields 8-byte slices.
            self.0 ^= u64::from_le_bytes(w.try_into().expect("8 bytes"));
            self.0 = self.0.wrapping_mul(FNV_PRIME);
        }
        self.update(words.remainder());
    }
    fn file(&mut self, path: &Path) -> Result<(), PolicyError> {
        let mut f = std::fs::File::open(path).map_err(|e| PolicyError::io(path, e))?;
        let mut buf = vec![0u8; 1 << 20];
        loop {
            // Fill the buffer completely so that word boundaries do not depend on how the reads
            // happen to split the file.
            let mut n = 0;
            while n < buf.len() {
                match f
                    .read(&mut buf[n..])
                    .map_err(|e| PolicyError::io(path, e))?
                {
                    0 => break,
                    k => n += k,
                }
            }
            self.update_words(&buf[..n]);
            if n < buf.len() {
                return Ok(());
            }
        }
    }
}

/// Uniform in [-1, 1), from 24 bits of a SplitMix64 draw. SplitMix64 (`rand_xoshiro`) makes
/// random checkpoints reproducible (candle's CPU `randn` cannot be seeded).
fn symmetric(rng: &mut SplitMix64) -> f32 {
    ((rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
}

/// Deterministic standard-normal samples (Box-Muller over SplitMix64), e.g. for warm-up noise.
pub fn seeded_normal(seed: u64, n: usize) -> Vec<f32> {
    normal_from(&mut SplitMix64::seed_from_u64(seed), n)
}

/// `n` standard-normal samples from `rng` (Box-Muller), continuing its stream.
pub fn normal_from(rng: &mut SplitMix64, n: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(n + 1);
    while out.len() < n {
        let u1 = ((rng.next_u64() >> 11) as f64 + 1.0) / (1u64 << 53) as f64;
        let u2 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
        let r = (-2.0 * u1.ln()).sqrt();
        let a = 2.0 * std::f64::consts::PI * u2;
        out.push((r * a.cos()) as f32);
        out.push((r * a.sin()) as f32);
    }
    out.truncate(n);
    out
}

/// Initial values like PyTorch's defaults: weights and their biases uniform in
/// +-1/sqrt(fan_in) (torch's Kaiming-uniform with a = sqrt(5)), norm scales 1 and shifts 0.
/// Every tensor has its own stream (seed and name), so values do not depend on list order.
fn init_tensor(seed: u64, name: &str, shape: &[usize], all: &HashMap<&str, &[usize]>) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let mut h = Fnv1a::new();
    h.update(name.as_bytes());
    let mut rng = SplitMix64::seed_from_u64(seed ^ h.0);
    let fan_in = |s: &[usize]| s[1..].iter().product::<usize>().max(1) as f32;
    let bound = if shape.len() >= 2 {
        1.0 / fan_in(shape).sqrt()
    } else if name.ends_with("weight") {
        // 1-D weights are LayerNorm/GroupNorm scales in both the encoder and the UNet.
        return vec![1.0; n];
    } else if let Some(stem) = name.strip_suffix("bias") {
        match all.get(format!("{stem}weight").as_str()) {
            Some(w) if w.len() >= 2 => 1.0 / fan_in(w).sqrt(),
            _ => return vec![0.0; n],
        }
    } else {
        // class_embedding and other free vectors: CLIP's init scale hidden^-0.5.
        1.0 / (n as f32).sqrt()
    };
    (0..n).map(|_| symmetric(&mut rng) * bound).collect()
}

fn random_tensors(
    list: &[(String, Vec<usize>)],
    seed: u64,
) -> Result<HashMap<String, Tensor>, PolicyError> {
    let all: HashMap<&str, &[usize]> = list
        .iter()
        .map(|(n, s)| (n.as_str(), s.as_slice()))
        .collect();
    let mut out = HashMap::new();
    for (name, shape) in list {
        let data = init_tensor(seed, name, shape, &all);
        let t = Tensor::from_vec(data, shape.as_slice(), &Device::Cpu)
            .ctx(|| format!("initialising {name}"))?;
        out.insert(name.clone(), t);
    }
    Ok(out)
}

fn write_file(path: &Path, text: &str) -> Result<(), PolicyError> {
    std::fs::write(path, text).map_err(|e| PolicyError::io(path, e))
}

/// The tensors an untrained checkpoint of `cfg` holds (vision tower included), f32 on the CPU,
/// drawn as [`write_random`] draws them.
pub fn random_weights(cfg: &PolicyConfig, seed: u64) -> Result<HashMap<String, Tensor>, PolicyError> {
    cfg.validate()?;
    let all: Vec<_> = vision_tensors(cfg)
        .into_iter()
        .chain(head_tensors(cfg))
        .collect();
    random_tensors(&all, seed)
}

impl Checkpoint {
    /// Every tensor the config builds (the vision tower from `config.vision_weights` when it has
    /// one), in f32 on `device`: the starting point of a fine-tuning run.
    pub fn load_all(&self, device: &Device) -> Result<HashMap<String, Tensor>, PolicyError> {
        let mut out = HashMap::new();
        let mut from = |path: &Path, st: &MmapedSafetensors, list: Vec<(String, Vec<usize>)>| {
            for (name, _) in list {
                let t = st
                    .load(&name, device)
                    .and_then(|t| t.to_dtype(DType::F32))
                    .ctx(|| format!("{}: reading {name}", path.display()))?;
                out.insert(name, t);
            }
            Ok::<(), PolicyError>(())
        };
        match &self.vision {
            Some((path, st)) => {
                from(path, st, vision_tensors(&self.config))?;
                from(&self.weights_path, &self.weights, head_tensors(&self.config))?;
            }
            None => from(&self.weights_path, &self.weights, expected_tensors(&self.config))?,
        }
        Ok(out)
    }
}

/// Writes a checkpoint folder: `config.json`, `normalization.json` and the weights (every tensor
/// of `cfg`, as f32). With `cfg.vision_weights` set, the vision tower goes to that file.
/// A tensor missing from `tensors`, or one of the wrong shape, fails before anything is written.
pub fn write(
    dir: &Path,
    cfg: &PolicyConfig,
    tensors: &HashMap<String, Tensor>,
    stats: &NormalizationStats,
) -> Result<(), PolicyError> {
    cfg.validate()?;
    Normalizer::new(stats.clone(), cfg.state_dim, cfg.action_dim).map_err(|message| {
        PolicyError::Normalization {
            path: dir.join(NORMALIZATION_FILE),
            field: "statistics".into(),
            message,
        }
    })?;
    let pick = |list: Vec<(String, Vec<usize>)>| -> Result<HashMap<String, Tensor>, PolicyError> {
        let mut out = HashMap::new();
        for (name, shape) in list {
            let t = tensors.get(&name).ok_or_else(|| PolicyError::MissingTensor {
                path: dir.join(WEIGHTS_FILE),
                tensor: name.clone(),
                expected: shape.clone(),
            })?;
            if t.dims() != shape.as_slice() {
                return Err(PolicyError::ShapeMismatch {
                    path: dir.join(WEIGHTS_FILE),
                    tensor: name,
                    expected: shape,
                    found: t.dims().to_vec(),
                });
            }
            let t = t
                .to_dtype(DType::F32)
                .and_then(|t| t.to_device(&Device::Cpu))
                .ctx(|| format!("writing {name}"))?;
            out.insert(name, t);
        }
        Ok(out)
    };
    let save = |path: PathBuf, t: &HashMap<String, Tensor>| {
        candle_core::safetensors::save(t, &path).map_err(|e| PolicyError::Weights {
            path: path.clone(),
            message: e.to_string(),
        })
    };
    std::fs::create_dir_all(dir).map_err(|e| PolicyError::io(dir, e))?;
    match &cfg.vision_weights {
        Some(file) => {
            save(dir.join(file), &pick(vision_tensors(cfg))?)?;
            save(dir.join(WEIGHTS_FILE), &pick(head_tensors(cfg))?)?;
        }
        None => save(dir.join(WEIGHTS_FILE), &pick(expected_tensors(cfg))?)?,
    }
    write_file(&dir.join(CONFIG_FILE), &(cfg.to_json() + "\n"))?;
    write_file(&dir.join(NORMALIZATION_FILE), &(stats.to_json() + "\n"))?;
    Ok(())
}

/// Writes an untrained checkpoint (f32, reproducible from `seed`) with the station's default
/// normalisation ranges. With `cfg.vision_weights` set, the vision tower goes to that file.
pub fn write_random(dir: &Path, cfg: &PolicyConfig, seed: u64) -> Result<(), PolicyError> {
    let tensors = random_weights(cfg, seed)?;
    write(dir, cfg, &tensors, &NormalizationStats::station_default())
}
