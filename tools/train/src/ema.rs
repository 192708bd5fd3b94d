//! The exponential moving average of the weights that Diffusion Policy evaluates with: decay
//! `1 - (1 + step / inv_gamma)^-power` (power 0.75, inv_gamma 1), at most 0.9999, where `step`
//! counts updates from 0 so the first update copies the weights (diffusers' `EMAModel` with
//! `use_ema_warmup`, the same rule as Diffusion Policy's own `EMAModel`).

use candle_core::{Result, Tensor, Var};
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmaDecay {
    pub power: f64,
    pub inv_gamma: f64,
    pub min: f64,
    pub max: f64,
    /// Updates before the average starts (diffusers' `update_after_step`).
    pub update_after_step: u64,
}

impl EmaDecay {
    /// Diffusion Policy's: power 0.75, inv_gamma 1, max 0.9999.
    pub const DIFFUSION_POLICY: EmaDecay = EmaDecay {
        power: 0.75,
        inv_gamma: 1.0,
        min: 0.0,
        max: 0.9999,
        update_after_step: 0,
    };

    /// The decay of the `n`-th update (1 for the first).
    pub fn at(&self, n: u64) -> f64 {
        let step = n.saturating_sub(self.update_after_step + 1);
        if step == 0 {
            return 0.0;
        }
        let value = 1.0 - (1.0 + step as f64 / self.inv_gamma).powf(-self.power);
        value.min(self.max).max(self.min)
    }
}

/// The averaged weights, one tensor per trained variable.
pub struct Ema {
    pub decay: EmaDecay,
    /// Updates so far.
    pub updates: u64,
    pub shadow: Vec<Tensor>,
}

impl Ema {
    /// Starts at the variables' values (the first update copies them anyway).
    pub fn new(decay: EmaDecay, vars: &[Var]) -> Result<Self> {
        Ok(Self {
            decay,
            updates: 0,
            shadow: vars
                .iter()
                .map(|v| v.as_tensor().copy())
                .collect::<Result<_>>()?,
        })
    }

    /// One update after an optimizer step: `shadow -= (1 - decay) (shadow - param)`.
    pub fn update(&mut self, vars: &[Var]) -> Result<()> {
        self.updates += 1;
        let one_minus = 1.0 - self.decay.at(self.updates);
        for (s, v) in self.shadow.iter_mut().zip(vars) {
            let p = v.as_tensor().detach();
            *s = (&*s - ((&*s - &p)? * one_minus)?)?;
        }
        Ok(())
    }
}
