//! The candle side: the policy as the server loads it (`DiffusionPolicy::load`), plus the UNet
//! built on its own from the same file, for the single denoising step the policy does not expose.

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use anyhow::{Context, Result};
use candle_core::safetensors::MmapedSafetensors;
use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use policy_model::DiffusionPolicy;
use policy_model::checkpoint::{UNET_PREFIX, WEIGHTS_FILE};
use policy_model::schedule::DdimSampler;
use policy_model::unet::ConditionalUnet1d;

use crate::inputs::Inputs;

/// What the candle side measured and computed.
pub struct CandleRun {
    pub load_s: f64,
    /// Per case key of [`crate::CASES`]: one duration per repetition, nanoseconds.
    pub timings_ns: BTreeMap<String, Vec<u64>>,
    /// `[Ho * n_cameras, D]`, all input frames in one batch, as f32.
    pub embeddings: Vec<f32>,
    /// UNet output at the first DDIM timestep from the input noise.
    pub eps: Vec<f32>,
    /// The chunk `[Ha, action_dim]` sampled from `embeddings`.
    pub actions: Vec<f32>,
}

fn to_f32_vec(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?)
}

/// The output of `f` is dropped inside the timed span, as a caller would drop it. A GPU runs
/// the work `f` queued after `f` returns: the span ends when the device has finished it (a no-op
/// on CPU).
fn time_case<T>(
    dev: &Device,
    warmup: usize,
    reps: usize,
    mut f: impl FnMut() -> Result<T>,
) -> Result<Vec<u64>> {
    for _ in 0..warmup {
        f()?;
        dev.synchronize()?;
    }
    let mut out = Vec::with_capacity(reps);
    for _ in 0..reps {
        let start = Instant::now();
        f()?;
        dev.synchronize()?;
        out.push(start.elapsed().as_nanos() as u64);
    }
    Ok(out)
}

pub fn run(
    dir: &Path,
    dev: &Device,
    dtype: DType,
    inputs: &Inputs,
    warmup: usize,
    reps: usize,
) -> Result<CandleRun> {
    let start = Instant::now();
    let policy = DiffusionPolicy::load(dir, dev, dtype)
        .with_context(|| format!("loading {} in {dtype:?}", dir.display()))?;
    let cfg = policy.config().clone();
    let weights = dir.join(WEIGHTS_FILE);
    // SAFETY: read-only map of a file this process wrote and nobody rewrites while it runs.
    let st = unsafe { MmapedSafetensors::new(&weights) }
        .with_context(|| format!("mapping {}", weights.display()))?;
    let vb = VarBuilder::from_backend(Box::new(st), dtype, dev.clone());
    let unet = ConditionalUnet1d::new(
        vb.pp(UNET_PREFIX.trim_end_matches('.')),
        &cfg.unet,
        cfg.action_dim,
        cfg.global_cond_dim(),
    )
    .with_context(|| format!("{}: building the UNet", weights.display()))?;
    let sampler = DdimSampler::new(&cfg.diffusion)?;
    dev.synchronize()?;
    let load_s = start.elapsed().as_secs_f64();

    let (ho, ncam, d) = (cfg.obs_horizon, cfg.cameras.len(), cfg.vision.hidden_size);
    let n = ho * ncam;
    let t0 = sampler.timesteps()[0];
    // Inputs on the device beforehand, as the server uploads each frame once on arrival.
    let pixels = inputs.pixels.to_device(dev)?;
    let state = inputs.state.to_device(dev)?;
    let noise_in = inputs.noise.to_device(dev)?;
    let newest = pixels.narrow(0, n - ncam, ncam)?.contiguous()?;
    let one = pixels.narrow(0, n - 1, 1)?.contiguous()?;
    let noise = noise_in.to_dtype(dtype)?;

    let emb_all = policy.encode_images(&pixels)?;
    let emb_steps = emb_all.reshape((ho, ncam, d))?;
    let gc = policy.global_cond(&emb_steps, &state)?;
    let cond = unet.prepare(&gc)?;
    let eps = unet.forward(&noise, t0, &cond)?;
    let actions = policy.sample(&emb_steps, &state, &noise_in)?;
    // The older steps' embeddings, as the server caches them from earlier chunks.
    let cached = emb_all.narrow(0, 0, (ho - 1) * ncam)?;

    let mut timings_ns = BTreeMap::new();
    let mut put = |k: &str, v: Vec<u64>| timings_ns.insert(k.to_string(), v);
    put(
        "encode3",
        time_case(dev, warmup, reps, || Ok(policy.encode_images(&newest)?))?,
    );
    put(
        "encode1",
        time_case(dev, warmup, reps, || Ok(policy.encode_images(&one)?))?,
    );
    put(
        "prepare",
        time_case(dev, warmup, reps, || Ok(unet.prepare(&gc)?))?,
    );
    put(
        "step",
        time_case(dev, warmup, reps, || Ok(unet.forward(&noise, t0, &cond)?))?,
    );
    put(
        "sample",
        time_case(dev, warmup, reps, || {
            Ok(policy.sample(&emb_steps, &state, &noise_in)?)
        })?,
    );
    put(
        "chunk",
        time_case(dev, warmup, reps, || {
            let new = policy.encode_images(&newest)?;
            let emb = Tensor::cat(&[&cached, &new], 0)?.reshape((ho, ncam, d))?;
            let chunk = policy.sample(&emb, &state, &noise_in)?;
            // The server copies the chunk out to publish it.
            Ok(chunk.to_dtype(DType::F32)?.to_vec2::<f32>()?)
        })?,
    );
    Ok(CandleRun {
        load_s,
        timings_ns,
        embeddings: to_f32_vec(&emb_all)?,
        eps: to_f32_vec(&eps)?,
        actions: to_f32_vec(&actions)?,
    })
}
