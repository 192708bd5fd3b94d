//! What the server needs of a model, so its observation and caching logic is testable without
//! one; [`CandlePolicy`] is the real thing (the mimic-one diffusion policy of `policy-model`).

use candle_core::{DType, Device, Tensor};
use policy_model::preprocess::{FramePreprocessor, ImagePreprocess};
use policy_model::{DiffusionPolicy, PolicyError};
use station_msgs::CameraFrameHeader;
use std::path::Path;

/// The shape of a model's inputs and outputs, read from its checkpoint.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSpec {
    /// Camera names in the order the model concatenates their embeddings.
    pub cameras: Vec<String>,
    pub obs_horizon: usize,
    pub action_horizon: usize,
    pub action_dim: usize,
    /// The sampled chunk's row of the newest frame's action (`PolicyConfig::first_action_row`):
    /// the published chunk starts there.
    pub first_action_row: usize,
    /// The pose the state rows are in and the chunk is decoded with (`PolicyConfig::action_base`).
    pub action_base: action_repr::ActionBase,
}

pub trait ChunkModel {
    fn spec(&self) -> &ModelSpec;
    fn model_id(&self) -> &str;
    /// One frame, read in place, resized and normalised into a model input `[1, 3, S, S]`.
    fn preprocess(&mut self, header: &CameraFrameHeader, pixels: &[u8]) -> anyhow::Result<Tensor>;
    /// Image embeddings `[N, D]` of inputs `[N, 3, S, S]`.
    fn encode(&self, pixels: &Tensor) -> anyhow::Result<Tensor>;
    /// A de-normalised chunk `[Ha, action_dim]` from embeddings `[Ho, cameras, D]`, raw state
    /// rows `[Ho, state_dim]` and the initial noise `[1, Ha, action_dim]` (`Ha` the spec's
    /// `action_horizon`).
    fn sample(&self, embeddings: &Tensor, state: &Tensor, noise: &Tensor)
    -> anyhow::Result<Tensor>;
    fn device(&self) -> &Device;
}

/// The mimic-one policy loaded from a checkpoint folder.
pub struct CandlePolicy {
    policy: DiffusionPolicy,
    preprocess: ImagePreprocess,
    /// Sampling tables for the frame sizes seen (one per camera resolution).
    resizers: Vec<FramePreprocessor>,
    spec: ModelSpec,
    device: Device,
}

impl CandlePolicy {
    pub fn load(dir: &Path, device: &Device, dtype: DType) -> Result<Self, PolicyError> {
        let policy = DiffusionPolicy::load(dir, device, dtype)?;
        let config = policy.config().clone();
        let spec = ModelSpec {
            cameras: config.cameras.clone(),
            obs_horizon: config.obs_horizon,
            action_horizon: config.action_horizon,
            action_dim: config.action_dim,
            first_action_row: config.first_action_row,
            action_base: config.action_base,
        };
        Ok(Self {
            policy,
            preprocess: config.image.clone(),
            resizers: Vec::new(),
            spec,
            device: device.clone(),
        })
    }

    pub fn policy(&self) -> &DiffusionPolicy {
        &self.policy
    }
}

impl ChunkModel for CandlePolicy {
    fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    fn model_id(&self) -> &str {
        self.policy.model_id()
    }

    fn preprocess(&mut self, header: &CameraFrameHeader, pixels: &[u8]) -> anyhow::Result<Tensor> {
        let format = header
            .pixel_format()
            .ok_or_else(|| anyhow::anyhow!("unknown pixel format code {}", header.pixel_format))?;
        let (width, height) = (header.width as usize, header.height as usize);
        let index = match self
            .resizers
            .iter()
            .position(|r| (r.width(), r.height()) == (width, height))
        {
            Some(i) => i,
            None => {
                self.resizers
                    .push(self.preprocess.for_frame(width, height)?);
                self.resizers.len() - 1
            }
        };
        let resizer = &self.resizers[index];
        // A fresh buffer per frame (15 Hz per camera, far from any real-time loop), moved into
        // the tensor without a copy: the resize is the only copy of the frame's pixels.
        let mut input = vec![0f32; resizer.output_len()];
        resizer.run(
            pixels,
            width,
            height,
            header.stride as usize,
            format,
            &mut input,
        )?;
        let size = resizer.out_size();
        let tensor = Tensor::from_vec(input, (1, 3, size, size), &Device::Cpu)?;
        Ok(tensor
            .to_device(&self.device)?
            .to_dtype(self.policy.dtype())?)
    }

    fn encode(&self, pixels: &Tensor) -> anyhow::Result<Tensor> {
        Ok(self.policy.encode_images(pixels)?)
    }

    fn sample(
        &self,
        embeddings: &Tensor,
        state: &Tensor,
        noise: &Tensor,
    ) -> anyhow::Result<Tensor> {
        Ok(self.policy.sample(embeddings, state, noise)?)
    }

    fn device(&self) -> &Device {
        &self.device
    }
}
