//! lerobot's names and layout against ours (DESIGN 7), for fixtures made from lerobot's modules.

use candle_core::{Device, Tensor};

/// Our UNet tensor name for one of lerobot's `DiffusionConditionalUnet1d`: `conv1`/`conv2` are
/// our `blocks.0`/`blocks.1`, and the down/up-sampling conv (`down_modules.i.2.weight`) sits one
/// level deeper in ours (`down_modules.i.2.conv.weight`).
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

/// Where the global conditioning's columns are laid out differently: per observation step,
/// lerobot's `[state, camera 0, camera 1, ...]` against our `[camera 0, camera 1, ..., state]`.
#[derive(Clone, Copy, Debug)]
pub struct CondLayout {
    pub obs_horizon: usize,
    /// All cameras' embeddings of one step (`cameras * hidden`).
    pub image_width: usize,
    pub state_width: usize,
}

impl CondLayout {
    /// For each of our global-conditioning columns, lerobot's column of the same feature.
    pub fn lerobot_columns(&self) -> Vec<u32> {
        let step = self.image_width + self.state_width;
        (0..self.obs_horizon * step)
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

    /// lerobot's `[B, G]` conditioning in our column order.
    pub fn global_cond(&self, lerobot: &Tensor) -> Tensor {
        let idx = Tensor::new(self.lerobot_columns(), &Device::Cpu).unwrap();
        lerobot.index_select(&idx, 1).unwrap()
    }

    /// A FiLM projection's `[2C, step_dim + G]` weight (or its gradient) with the input columns
    /// in our order: the step-embedding columns first, untouched.
    pub fn film_weight(&self, lerobot: &Tensor, step_dim: usize) -> Tensor {
        let mut cols: Vec<u32> = (0..step_dim as u32).collect();
        cols.extend(self.lerobot_columns().iter().map(|c| c + step_dim as u32));
        let idx = Tensor::new(cols, &Device::Cpu).unwrap();
        lerobot.index_select(&idx, 1).unwrap()
    }
}
