//! A model for the tests: its outputs are plain functions of its inputs, and it counts what it
//! is asked to encode.

use crate::model::{ChunkModel, ModelSpec};
use candle_core::{DType, Device, Tensor};
use station_msgs::{ACTION_DIM, CHUNK_ACTIONS, CameraFrameHeader, OBS_HORIZON};
use std::cell::Cell;

/// A model whose outputs are plain functions of its inputs, counting what it is asked.
pub struct FakeModel {
    pub spec: ModelSpec,
    pub encoded: Cell<usize>,
}

impl FakeModel {
    pub fn new() -> Self {
        Self {
            spec: ModelSpec {
                cameras: vec!["wrist_top".into(), "wrist_bottom".into(), "overhead".into()],
                obs_horizon: OBS_HORIZON,
                action_horizon: CHUNK_ACTIONS,
                action_dim: ACTION_DIM,
                first_action_row: 0,
                action_base: action_repr::ActionBase::LastObserved,
            },
            encoded: Cell::new(0),
        }
    }
}

impl ChunkModel for FakeModel {
    fn spec(&self) -> &ModelSpec {
        &self.spec
    }
    fn model_id(&self) -> &str {
        "fake"
    }
    /// The "image" is its first byte, so an embedding says which frame it came from.
    fn preprocess(&mut self, _h: &CameraFrameHeader, pixels: &[u8]) -> anyhow::Result<Tensor> {
        Ok(Tensor::full(
            f32::from(pixels[0]),
            (1, 3, 2, 2),
            &Device::Cpu,
        )?)
    }
    fn encode(&self, pixels: &Tensor) -> anyhow::Result<Tensor> {
        self.encoded.set(self.encoded.get() + pixels.dim(0)?);
        Ok(pixels.flatten_from(1)?.narrow(1, 0, 4)?)
    }
    /// Row i = the newest state row + i, plus the embeddings' sum in the last column.
    fn sample(&self, emb: &Tensor, state: &Tensor, noise: &Tensor) -> anyhow::Result<Tensor> {
        let n = self.spec.action_horizon;
        assert_eq!(emb.dims(), &[OBS_HORIZON, 3, 4]);
        assert_eq!(noise.dims(), &[1, n, ACTION_DIM]);
        let newest = state.get(OBS_HORIZON - 1)?;
        let steps = Tensor::arange(0f32, n as f32, &Device::Cpu)?.reshape((n, 1))?;
        let rows = newest.unsqueeze(0)?.broadcast_add(&steps)?;
        let marker = emb.sum_all()?.to_scalar::<f32>()?;
        let mut v: Vec<Vec<f32>> = rows.to_vec2()?;
        for row in &mut v {
            row[ACTION_DIM - 1] = marker;
        }
        let flat: Vec<f32> = v.into_iter().flatten().collect();
        Ok(Tensor::from_vec(flat, (n, ACTION_DIM), &Device::Cpu)?.to_dtype(DType::F32)?)
    }
    fn device(&self) -> &Device {
        &Device::Cpu
    }
}
