//! Min-max normalisation of state and actions to [-1, 1] (`normalization.json`).
//!
//! A dimension whose range is below [`RANGE_EPS`] (a joint that never moved in the training set)
//! is handled as Diffusion Policy's `SingleFieldLinearNormalizer` does: scale 1 and the constant
//! mapped to 0, i.e. `y = x - min`. LeRobot divides by `max - min + 1e-8` instead, which maps the
//! constant to -1 but multiplies any deviation at inference by 1e8; Diffusion Policy's rule keeps
//! the dimension finite and de-normalises exactly.
//!
//! A checkpoint imported from lerobot was trained with lerobot's rule, and its network expects
//! the values that rule gives (the constant at -1): its `normalization.json` says so with
//! `zero_range_eps` (lerobot's `eps`), and then every dimension is normalised exactly as lerobot
//! 0.4.4's MIN_MAX does, `2 (x - min) / d - 1` with `d = max - min`, or `eps` where that is zero
//! (also for ranges below [`RANGE_EPS`], which lerobot divides by as they are).

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::error::{CandleContext, PolicyError};

/// Ranges below this count as zero (Diffusion Policy's `range_eps`).
pub const RANGE_EPS: f32 = 1e-4;

#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct MinMax {
    pub min: Vec<f32>,
    pub max: Vec<f32>,
}

/// The file's content: per-dimension ranges of the training set.
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct NormalizationStats {
    pub state: MinMax,
    pub action: MinMax,
    /// `Some(eps)`: lerobot's MIN_MAX rule (module docs); absent: Diffusion Policy's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub zero_range_eps: Option<f32>,
}

impl NormalizationStats {
    /// Plausible ranges of this station's 25-dim rows, for untrained checkpoints: translation
    /// (relative to the last observed pose) +-0.15 m, 6D rotation entries +-1, hand joints
    /// 0..1.6 rad.
    pub fn station_default() -> Self {
        let mut min = vec![-0.15; 3];
        min.extend([-1.0; 6]);
        min.extend([0.0; 16]);
        let mut max = vec![0.15; 3];
        max.extend([1.0; 6]);
        max.extend([1.6; 16]);
        let mm = MinMax { min, max };
        Self {
            state: mm.clone(),
            action: mm,
            zero_range_eps: None,
        }
    }

    pub fn to_json(&self) -> String {
        // Vectors of finite floats always serialise.
        serde_json::to_string_pretty(self).expect("NormalizationStats serialises")
    }
}

/// `y = (x - min) * scale + shift` per dimension, and back. Subtracting the minimum first keeps
/// lerobot's constant dimensions exact (a scale of 2e8 applied before the subtraction would
/// lose the value to rounding).
#[derive(Clone, Debug)]
struct Affine {
    min: Vec<f32>,
    scale: Vec<f32>,
    shift: Vec<f32>,
}

impl Affine {
    fn from_min_max(mm: &MinMax, zero_range_eps: Option<f32>) -> Self {
        let (mut scale, mut shift) = (Vec::new(), Vec::new());
        for (&lo, &hi) in mm.min.iter().zip(&mm.max) {
            let range = hi - lo;
            match zero_range_eps {
                Some(eps) => {
                    let d = if range == 0.0 { eps } else { range };
                    scale.push(2.0 / d);
                    shift.push(-1.0);
                }
                None if range < RANGE_EPS => {
                    scale.push(1.0);
                    shift.push(0.0);
                }
                None => {
                    scale.push(2.0 / range);
                    shift.push(-1.0);
                }
            }
        }
        Self {
            min: mm.min.clone(),
            scale,
            shift,
        }
    }
}

#[derive(Clone, Debug)]
pub struct Normalizer {
    stats: NormalizationStats,
    state: Affine,
    action: Affine,
}

impl Normalizer {
    /// Validates the ranges against the expected widths: lengths, finite, `min <= max`; the
    /// error names the field (`state.min[3]`).
    pub fn new(
        stats: NormalizationStats,
        state_dim: usize,
        action_dim: usize,
    ) -> Result<Self, String> {
        let named = |(field, message): (String, String)| format!("`{field}`: {message}");
        check(&stats.state, "state", state_dim).map_err(named)?;
        check(&stats.action, "action", action_dim).map_err(named)?;
        check_eps(stats.zero_range_eps).map_err(named)?;
        Ok(Self::unchecked(stats))
    }

    fn unchecked(stats: NormalizationStats) -> Self {
        Self {
            state: Affine::from_min_max(&stats.state, stats.zero_range_eps),
            action: Affine::from_min_max(&stats.action, stats.zero_range_eps),
            stats,
        }
    }

    /// Reads `normalization.json`; errors name the file and the field (`state.min[3]`, ...).
    pub fn from_file(
        path: &Path,
        state_dim: usize,
        action_dim: usize,
    ) -> Result<Self, PolicyError> {
        let text = std::fs::read_to_string(path).map_err(|e| PolicyError::io(path, e))?;
        let stats: NormalizationStats =
            serde_json::from_str(&text).map_err(|e| PolicyError::json(path, &e))?;
        for (mm, name, dim) in [
            (&stats.state, "state", state_dim),
            (&stats.action, "action", action_dim),
        ] {
            check(mm, name, dim).map_err(|(field, message)| PolicyError::Normalization {
                path: path.to_path_buf(),
                field,
                message,
            })?;
        }
        check_eps(stats.zero_range_eps).map_err(|(field, message)| PolicyError::Normalization {
            path: path.to_path_buf(),
            field,
            message,
        })?;
        Ok(Self::unchecked(stats))
    }

    pub fn stats(&self) -> &NormalizationStats {
        &self.stats
    }

    /// Raw state `[.., state_dim]` to [-1, 1], in f32.
    pub fn normalize_state(&self, x: &Tensor) -> Result<Tensor, PolicyError> {
        forward(&self.state, x, "state")
    }

    /// Raw actions `[.., action_dim]` to [-1, 1], in f32 (training).
    pub fn normalize_action(&self, x: &Tensor) -> Result<Tensor, PolicyError> {
        forward(&self.action, x, "action")
    }

    /// Normalised actions `[.., action_dim]` back to the station's units, in f32.
    pub fn denormalize_action(&self, y: &Tensor) -> Result<Tensor, PolicyError> {
        inverse(&self.action, y, "action")
    }

    /// Normalised state back to raw units, in f32.
    pub fn denormalize_state(&self, y: &Tensor) -> Result<Tensor, PolicyError> {
        inverse(&self.state, y, "state")
    }
}

fn check(mm: &MinMax, name: &str, dim: usize) -> Result<(), (String, String)> {
    for (field, v) in [("min", &mm.min), ("max", &mm.max)] {
        if v.len() != dim {
            return Err((
                format!("{name}.{field}"),
                format!("has {} entries, expected {dim}", v.len()),
            ));
        }
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err((
                format!("{name}.{field}[{i}]"),
                format!("{} is not finite", v[i]),
            ));
        }
    }
    if let Some(i) = (0..dim).find(|&i| mm.min[i] > mm.max[i]) {
        return Err((
            format!("{name}.min[{i}]"),
            format!("min {} is greater than max {}", mm.min[i], mm.max[i]),
        ));
    }
    Ok(())
}

fn check_eps(eps: Option<f32>) -> Result<(), (String, String)> {
    match eps {
        Some(e) if !(e.is_finite() && e > 0.0) => Err((
            "zero_range_eps".into(),
            format!("{e} must be finite and > 0"),
        )),
        _ => Ok(()),
    }
}

fn params(a: &Affine, x: &Tensor, what: &str) -> Result<[Tensor; 3], PolicyError> {
    let n = a.scale.len();
    if x.dims().last() != Some(&n) {
        return Err(PolicyError::Input {
            input: what.to_string(),
            message: format!("shape {:?}, last dimension must be {n}", x.dims()),
        });
    }
    let dev: &Device = x.device();
    let t = |v: &[f32]| Tensor::from_slice(v, n, dev).ctx(|| format!("{what} normaliser"));
    Ok([t(&a.min)?, t(&a.scale)?, t(&a.shift)?])
}

fn forward(a: &Affine, x: &Tensor, what: &str) -> Result<Tensor, PolicyError> {
    let [min, scale, shift] = params(a, x, what)?;
    x.to_dtype(DType::F32)
        .and_then(|x| x.broadcast_sub(&min))
        .and_then(|x| x.broadcast_mul(&scale))
        .and_then(|x| x.broadcast_add(&shift))
        .ctx(|| format!("normalising {what}"))
}

fn inverse(a: &Affine, y: &Tensor, what: &str) -> Result<Tensor, PolicyError> {
    let [min, scale, shift] = params(a, y, what)?;
    y.to_dtype(DType::F32)
        .and_then(|y| y.broadcast_sub(&shift))
        .and_then(|y| y.broadcast_div(&scale))
        .and_then(|y| y.broadcast_add(&min))
        .ctx(|| format!("de-normalising {what}"))
}
