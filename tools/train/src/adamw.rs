//! AdamW with decoupled weight decay, `torch.optim.AdamW`'s update (and candle-nn's `AdamW`,
//! which computes the same), with its state open: an exact resume needs the moments and the step
//! count back, and candle-nn keeps them private.
//!
//! Per parameter, step `t` (from 1): `p *= 1 - lr wd`; `m = b1 m + (1 - b1) g`;
//! `v = b2 v + (1 - b2) g^2`; `p -= lr (m / (1 - b1^t)) / (sqrt(v / (1 - b2^t)) + eps)`.
//! A parameter without a gradient this step (not in the graph) is left alone, moments included,
//! as torch leaves a parameter whose `.grad` is None.

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AdamWParams {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl AdamWParams {
    /// The recipe's (betas and eps torch's defaults, weight decay 1e-6).
    pub const MIMIC_ONE: AdamWParams = AdamWParams {
        beta1: 0.9,
        beta2: 0.999,
        eps: 1e-8,
        weight_decay: 1e-6,
    };
}

/// The optimizer over a fixed list of variables (the trainer keeps them in name order).
pub struct AdamW {
    pub params: AdamWParams,
    /// Optimizer steps taken so far (torch's `state["step"]`).
    pub step: u64,
    /// First and second moments, one per variable, in the variables' order.
    pub first_moment: Vec<Tensor>,
    pub second_moment: Vec<Tensor>,
}

impl AdamW {
    pub fn new(params: AdamWParams, vars: &[Var]) -> Result<Self> {
        let zeros = |v: &Var| v.as_tensor().zeros_like();
        Ok(Self {
            params,
            step: 0,
            first_moment: vars.iter().map(zeros).collect::<Result<_>>()?,
            second_moment: vars.iter().map(zeros).collect::<Result<_>>()?,
        })
    }

    /// One step at learning rate `lr` with the gradients in `grads`.
    pub fn step(&mut self, vars: &[Var], grads: &GradStore, lr: f64) -> Result<()> {
        let AdamWParams {
            beta1,
            beta2,
            eps,
            weight_decay,
        } = self.params;
        self.step += 1;
        let t = self.step as i32;
        let scale_m = 1.0 / (1.0 - beta1.powi(t));
        let scale_v = 1.0 / (1.0 - beta2.powi(t));
        for (i, var) in vars.iter().enumerate() {
            let Some(g) = grads.get(var) else {
                continue;
            };
            let g = g.to_dtype(var.dtype())?;
            let m = ((&self.first_moment[i] * beta1)? + (&g * (1.0 - beta1))?)?;
            let v = ((&self.second_moment[i] * beta2)? + (g.sqr()? * (1.0 - beta2))?)?;
            let decayed = (var.as_tensor() * (1.0 - lr * weight_decay))?;
            let update = ((&m * scale_m)? / ((&v * scale_v)?.sqrt()? + eps)?)?;
            var.set(&(decayed - (update * lr)?)?)?;
            self.first_moment[i] = m;
            self.second_moment[i] = v;
        }
        Ok(())
    }
}

/// Scales the gradients so that their global L2 norm is at most `max_norm` (torch's
/// `clip_grad_norm_`: factor `max_norm / (norm + 1e-6)`, applied only when it is below 1).
/// Returns the norm before clipping.
pub fn clip_grad_norm(vars: &[Var], grads: &mut GradStore, max_norm: f64) -> Result<f64> {
    let mut total = 0f64;
    for var in vars {
        if let Some(g) = grads.get(var) {
            total += g
                .to_dtype(candle_core::DType::F64)?
                .sqr()?
                .sum_all()?
                .to_scalar::<f64>()?;
        }
    }
    let norm = total.sqrt();
    let factor = max_norm / (norm + 1e-6);
    if factor < 1.0 {
        for var in vars {
            if let Some(g) = grads.get(var) {
                let scaled = (g * factor)?;
                grads.insert(var, scaled);
            }
        }
    }
    Ok(norm)
}
