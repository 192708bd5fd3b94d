//! Diffusion Policy's `ConditionalUnet1D` (Chi et al.) with FiLM scale/bias conditioning.
//!
//! Tensor names are ours (`blocks.0`/`blocks.1`, `down_modules.i.2.conv`); lerobot's
//! `DiffusionConditionalUnet1d` names the same tensors `conv1`/`conv2` and `down_modules.i.2`
//! (tools/reference/unet_reference.py writes lerobot's module's outputs, the tests map the
//! names). The forward pass is written for CPU inference speed with rewrites that are exact in
//! real arithmetic (docs/architecture.md section 9):
//! - activations live channel-major as `[C, B, T]`, so every convolution is one 2-D matmul of a
//!   weight laid out at load time as `[C_out, C_in*K + 1]` (bias folded in as the last column)
//!   with an im2col buffer `[C_in*K + 1, B*T]` (last row ones);
//! - the transposed convolution of the upsampling is a matmul followed by a col2im scatter, so
//!   candle's slow padded `conv_transpose1d` is never used;
//! - GroupNorm, Mish, FiLM and the residual add are one fused pass; Mish is
//!   `x * n / (n + 2)` with `n = e^x (e^x + 2)` (x clamped at 20): one exp;
//! - the FiLM projection `W [mish(t_emb); mish(g)] + b` is split into `W_t mish(t_emb)`, computed
//!   at every step for all blocks in one matmul, and `W_g mish(g) + b`, computed once per sample in
//!   [`ConditionalUnet1d::prepare`].
//!
//! The kernels live in `cpu_kernels`. Fused kernels compute in f32 whatever the storage dtype.
//! They run on CPU; other devices use the same algorithm written with stock candle ops.
//!
//! Built from variables (a `VarMap`), the same code trains: gradients flow to every tensor the
//! builder read, through `cpu_kernels`' backward-capable paths, and every matmul is 2-D (candle
//! 0.11.1's CPU matmul folds batches wrongly when the left operand is transposed). The derived
//! weights (bias-folded convolution matrices, the concatenated FiLM projections) are copies of
//! the variables made at build time, so a model built from variables must be built again after
//! each optimizer step.

mod cpu_kernels;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::VarBuilder;
use cpu_kernels::{Extra, Weight, col2im, im2col, mish, norm_mish};
use serde::{Deserialize, Serialize};

/// GroupNorm groups of the final Conv1d block: Diffusion Policy's `ConditionalUnet1D` and
/// lerobot's `DiffusionConditionalUnet1d` build it with the block's default of 8, whatever
/// `n_groups` says.
pub const FINAL_BLOCK_GROUPS: usize = 8;

/// Shape of the UNet; the action and global-condition sizes come from the policy config.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct UnetConfig {
    pub down_dims: Vec<usize>,
    pub kernel_size: usize,
    pub n_groups: usize,
    pub diffusion_step_embed_dim: usize,
}

impl Default for UnetConfig {
    fn default() -> Self {
        Self::mimic_one()
    }
}

impl UnetConfig {
    /// The mimic-one policy's UNet (Diffusion Policy's defaults with kernel 5 and step embed 128).
    pub fn mimic_one() -> Self {
        Self {
            down_dims: vec![256, 512, 1024],
            kernel_size: 5,
            n_groups: 8,
            diffusion_step_embed_dim: 128,
        }
    }

    /// A small UNet for tests and untrained checkpoints.
    pub fn tiny() -> Self {
        Self {
            down_dims: vec![32, 64],
            kernel_size: 5,
            n_groups: 8,
            diffusion_step_embed_dim: 128,
        }
    }

    /// The horizon must halve cleanly at every downsampling level for the skips to line up.
    pub fn horizon_multiple(&self) -> usize {
        1 << self.down_dims.len().saturating_sub(1)
    }
}

/// One residual block's place in the network: tensor prefix and channels.
struct BlockSpec {
    prefix: String,
    c_in: usize,
    c_out: usize,
}

/// Everything that carries weights, in forward order.
struct Arch {
    down: Vec<(BlockSpec, BlockSpec, Option<String>)>,
    mid: Vec<BlockSpec>,
    up: Vec<(BlockSpec, BlockSpec, String, usize)>,
}

fn arch(cfg: &UnetConfig, action_dim: usize) -> Arch {
    let mut all = vec![action_dim];
    all.extend_from_slice(&cfg.down_dims);
    let in_out: Vec<(usize, usize)> = all.windows(2).map(|w| (w[0], w[1])).collect();
    let n = in_out.len();
    let block = |prefix: String, c_in, c_out| BlockSpec {
        prefix,
        c_in,
        c_out,
    };
    let down = in_out
        .iter()
        .enumerate()
        .map(|(i, &(c_in, c_out))| {
            let p = format!("down_modules.{i}");
            // The last level does not downsample (Diffusion Policy's `is_last`).
            let ds = (i + 1 < n).then(|| format!("{p}.2.conv"));
            (
                block(format!("{p}.0"), c_in, c_out),
                block(format!("{p}.1"), c_out, c_out),
                ds,
            )
        })
        .collect();
    let mid_dim = *all.last().unwrap_or(&action_dim);
    let mid = (0..2)
        .map(|i| block(format!("mid_modules.{i}"), mid_dim, mid_dim))
        .collect();
    // Every up level upsamples: Diffusion Policy's `is_last` is never true over in_out[1:].
    let up = in_out[1..]
        .iter()
        .rev()
        .enumerate()
        .map(|(i, &(c_in, c_out))| {
            let p = format!("up_modules.{i}");
            (
                block(format!("{p}.0"), 2 * c_out, c_in),
                block(format!("{p}.1"), c_in, c_in),
                format!("{p}.2.conv"),
                c_in,
            )
        })
        .collect();
    Arch { down, mid, up }
}

/// Every tensor the UNet reads, with its shape (names without the `unet.` prefix).
pub fn expected_tensors(
    cfg: &UnetConfig,
    action_dim: usize,
    global_cond_dim: usize,
) -> Vec<(String, Vec<usize>)> {
    let d = cfg.diffusion_step_embed_dim;
    let k = cfg.kernel_size;
    let cond_dim = d + global_cond_dim;
    let mut v: Vec<(String, Vec<usize>)> = vec![
        ("diffusion_step_encoder.1.weight".into(), vec![4 * d, d]),
        ("diffusion_step_encoder.1.bias".into(), vec![4 * d]),
        ("diffusion_step_encoder.3.weight".into(), vec![d, 4 * d]),
        ("diffusion_step_encoder.3.bias".into(), vec![d]),
    ];
    let conv_block =
        |v: &mut Vec<(String, Vec<usize>)>, p: &str, c_in: usize, c_out: usize, k: usize| {
            v.push((format!("{p}.block.0.weight"), vec![c_out, c_in, k]));
            v.push((format!("{p}.block.0.bias"), vec![c_out]));
            v.push((format!("{p}.block.1.weight"), vec![c_out]));
            v.push((format!("{p}.block.1.bias"), vec![c_out]));
        };
    let res_block = |v: &mut Vec<(String, Vec<usize>)>, b: &BlockSpec| {
        let p = &b.prefix;
        conv_block(v, &format!("{p}.blocks.0"), b.c_in, b.c_out, k);
        conv_block(v, &format!("{p}.blocks.1"), b.c_out, b.c_out, k);
        v.push((
            format!("{p}.cond_encoder.1.weight"),
            vec![2 * b.c_out, cond_dim],
        ));
        v.push((format!("{p}.cond_encoder.1.bias"), vec![2 * b.c_out]));
        if b.c_in != b.c_out {
            v.push((
                format!("{p}.residual_conv.weight"),
                vec![b.c_out, b.c_in, 1],
            ));
            v.push((format!("{p}.residual_conv.bias"), vec![b.c_out]));
        }
    };
    let a = arch(cfg, action_dim);
    for (b1, b2, ds) in &a.down {
        res_block(&mut v, b1);
        res_block(&mut v, b2);
        if let Some(p) = ds {
            v.push((format!("{p}.weight"), vec![b2.c_out, b2.c_out, 3]));
            v.push((format!("{p}.bias"), vec![b2.c_out]));
        }
    }
    for b in &a.mid {
        res_block(&mut v, b);
    }
    for (b1, b2, us, c) in &a.up {
        res_block(&mut v, b1);
        res_block(&mut v, b2);
        // ConvTranspose1d weight is [C_in, C_out, K].
        v.push((format!("{us}.weight"), vec![*c, *c, 4]));
        v.push((format!("{us}.bias"), vec![*c]));
    }
    let start = cfg.down_dims[0];
    conv_block(&mut v, "final_conv.0", start, start, k);
    v.push(("final_conv.1.weight".into(), vec![action_dim, start, 1]));
    v.push(("final_conv.1.bias".into(), vec![action_dim]));
    v
}

// ---------------------------------------------------------------------------------------------
// Layers

/// A Conv1d as im2col + one matmul; `weight` is `[C_out, C_in*K + 1]`, bias in the last column.
struct Conv {
    weight: Weight,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl Conv {
    fn load(
        vb: &VarBuilder,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        pad: usize,
    ) -> Result<Self> {
        let w = vb
            .get((c_out, c_in, kernel), "weight")?
            .reshape((c_out, c_in * kernel))?;
        let b = vb.get(c_out, "bias")?.reshape((c_out, 1))?;
        let weight = Weight::new(Tensor::cat(&[w, b], 1)?)?;
        Ok(Self {
            weight,
            kernel,
            stride,
            pad,
        })
    }

    /// `x`: `[C_in, B, T]` contiguous -> `[C_out, B, T_out]`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (_, b, _) = x.dims3()?;
        let cols = im2col(x, self.kernel, self.stride, self.pad, true)?;
        let t_out = cols.dim(1)? / b;
        let y = self.weight.matmul(&cols)?;
        y.reshape((self.weight.rows, b, t_out))
    }
}

/// ConvTranspose1d(C, C, 4, stride 2, padding 1) as matmul + col2im.
struct ConvTranspose {
    /// `[C_out*K, C_in]`: row `co*K + k`, column `ci` = torch weight `[ci, co, k]`.
    weight: Weight,
    bias: Tensor,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl ConvTranspose {
    fn load(vb: &VarBuilder, c: usize) -> Result<Self> {
        let (kernel, stride, pad) = (4, 2, 1);
        let w = vb.get((c, c, kernel), "weight")?;
        let weight = Weight::new(w.permute((1, 2, 0))?.reshape((c * kernel, c))?)?;
        let bias = vb.get(c, "bias")?.contiguous()?;
        Ok(Self {
            weight,
            bias,
            kernel,
            stride,
            pad,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (c_in, b, t) = x.dims3()?;
        let y = self.weight.matmul(&x.reshape((c_in, b * t))?)?;
        col2im(
            &y,
            &self.bias,
            b,
            t,
            self.kernel,
            self.stride,
            self.pad,
            true,
        )
    }
}

/// GroupNorm affine parameters as one `[2, C]` tensor: gamma row, beta row.
fn load_group_norm(vb: &VarBuilder, c: usize) -> Result<Tensor> {
    Tensor::stack(&[vb.get(c, "weight")?, vb.get(c, "bias")?], 0)?.contiguous()
}

struct ResBlock {
    conv1: Conv,
    norm1: Tensor,
    conv2: Conv,
    norm2: Tensor,
    residual: Option<Conv>,
    c_out: usize,
    groups: usize,
    /// Column range of this block in the concatenated FiLM projection.
    film_offset: usize,
}

impl ResBlock {
    fn forward(&self, x: &Tensor, film: &Tensor, cpu: bool) -> Result<Tensor> {
        let film = film.narrow(1, self.film_offset, 2 * self.c_out)?;
        let h = self.conv1.forward(x)?;
        let h = norm_mish(&h, &self.norm1, self.groups, Extra::Film(&film), cpu)?;
        let h = self.conv2.forward(&h)?;
        let res = match &self.residual {
            Some(c) => c.forward(x)?,
            None => x.clone(),
        };
        norm_mish(&h, &self.norm2, self.groups, Extra::Residual(&res), cpu)
    }
}

/// The global-condition half of every FiLM projection, `W_g mish(g) + b` for all residual blocks
/// side by side (`[B, sum of 2*C_out]`), computed once per sample.
#[derive(Clone, Debug)]
pub struct GlobalCond {
    film: Tensor,
}

impl GlobalCond {
    pub fn batch_size(&self) -> usize {
        self.film.dims()[0]
    }
}

pub struct ConditionalUnet1d {
    step_fc1: (Tensor, Tensor),
    step_fc2: (Tensor, Tensor),
    /// `[step_dim, N]`: the step-embedding columns of all cond encoders, transposed.
    film_step_t: Tensor,
    /// `[N, G]`: the global-condition columns (read once per sample: 67 M weights for mimic-one,
    /// so it goes through the streaming panel matmul on CPU).
    film_global: Weight,
    /// `[1, N]`.
    film_bias: Tensor,
    down: Vec<(ResBlock, ResBlock, Option<Conv>)>,
    mid: Vec<ResBlock>,
    up: Vec<(ResBlock, ResBlock, ConvTranspose)>,
    final_conv: Conv,
    final_norm: Tensor,
    final_out: Conv,
    cfg: UnetConfig,
    action_dim: usize,
    global_cond_dim: usize,
    device: Device,
    dtype: DType,
}

impl ConditionalUnet1d {
    pub fn new(
        vb: VarBuilder,
        cfg: &UnetConfig,
        action_dim: usize,
        global_cond_dim: usize,
    ) -> Result<Self> {
        let d = cfg.diffusion_step_embed_dim;
        let k = cfg.kernel_size;
        if cfg.down_dims.is_empty() {
            candle_core::bail!("UnetConfig.down_dims must not be empty");
        }
        for &c in &cfg.down_dims {
            if c % cfg.n_groups != 0 {
                candle_core::bail!(
                    "UnetConfig: n_groups {} does not divide channel count {c}",
                    cfg.n_groups
                );
            }
        }
        if cfg.down_dims[0] % FINAL_BLOCK_GROUPS != 0 {
            candle_core::bail!(
                "UnetConfig: the final block's {FINAL_BLOCK_GROUPS} groups do not divide down_dims[0] {}",
                cfg.down_dims[0]
            );
        }
        let cond_dim = d + global_cond_dim;
        let linear = |p: &str, i: usize, o: usize| -> Result<(Tensor, Tensor)> {
            let vb = vb.pp(p);
            let w = vb.get((o, i), "weight")?.t()?.contiguous()?;
            Ok((w, vb.get(o, "bias")?.reshape((1, o))?))
        };
        let step_fc1 = linear("diffusion_step_encoder.1", d, 4 * d)?;
        let step_fc2 = linear("diffusion_step_encoder.3", 4 * d, d)?;

        let a = arch(cfg, action_dim);
        let mut film_w = Vec::new();
        let mut film_b = Vec::new();
        let mut offset = 0;
        let mut res_block = |b: &BlockSpec| -> Result<ResBlock> {
            let vb = vb.pp(&b.prefix);
            let cw = vb.pp("cond_encoder.1");
            film_w.push(cw.get((2 * b.c_out, cond_dim), "weight")?);
            film_b.push(cw.get(2 * b.c_out, "bias")?);
            let pad = k / 2;
            let blk = ResBlock {
                conv1: Conv::load(&vb.pp("blocks.0.block.0"), b.c_in, b.c_out, k, 1, pad)?,
                norm1: load_group_norm(&vb.pp("blocks.0.block.1"), b.c_out)?,
                conv2: Conv::load(&vb.pp("blocks.1.block.0"), b.c_out, b.c_out, k, 1, pad)?,
                norm2: load_group_norm(&vb.pp("blocks.1.block.1"), b.c_out)?,
                residual: if b.c_in != b.c_out {
                    Some(Conv::load(
                        &vb.pp("residual_conv"),
                        b.c_in,
                        b.c_out,
                        1,
                        1,
                        0,
                    )?)
                } else {
                    None
                },
                c_out: b.c_out,
                groups: cfg.n_groups,
                film_offset: offset,
            };
            offset += 2 * b.c_out;
            Ok(blk)
        };
        let mut down = Vec::new();
        for (b1, b2, ds) in &a.down {
            let r1 = res_block(b1)?;
            let r2 = res_block(b2)?;
            let ds = match ds {
                Some(p) => Some(Conv::load(&vb.pp(p), b2.c_out, b2.c_out, 3, 2, 1)?),
                None => None,
            };
            down.push((r1, r2, ds));
        }
        let mut mid = Vec::new();
        for b in &a.mid {
            mid.push(res_block(b)?);
        }
        let mut up = Vec::new();
        for (b1, b2, us, c) in &a.up {
            let r1 = res_block(b1)?;
            let r2 = res_block(b2)?;
            up.push((r1, r2, ConvTranspose::load(&vb.pp(us), *c)?));
        }
        drop(res_block);
        let film_w = Tensor::cat(&film_w, 0)?;
        let film_step_t = film_w.narrow(1, 0, d)?.t()?.contiguous()?;
        let film_global = Weight::new(film_w.narrow(1, d, global_cond_dim)?)?;
        drop(film_w);
        let film_bias = Tensor::cat(&film_b, 0)?.reshape((1, offset))?;

        let start = cfg.down_dims[0];
        let final_conv = Conv::load(&vb.pp("final_conv.0.block.0"), start, start, k, 1, k / 2)?;
        let final_norm = load_group_norm(&vb.pp("final_conv.0.block.1"), start)?;
        let final_out = Conv::load(&vb.pp("final_conv.1"), start, action_dim, 1, 1, 0)?;
        Ok(Self {
            step_fc1,
            step_fc2,
            film_step_t,
            film_global,
            film_bias,
            down,
            mid,
            up,
            final_conv,
            final_norm,
            final_out,
            cfg: cfg.clone(),
            action_dim,
            global_cond_dim,
            device: vb.device().clone(),
            dtype: vb.dtype(),
        })
    }

    pub fn config(&self) -> &UnetConfig {
        &self.cfg
    }

    pub fn dtype(&self) -> DType {
        self.dtype
    }

    /// `W_g mish(g) + b` of every FiLM projection; `global_cond`: `[B, G]`.
    pub fn prepare(&self, global_cond: &Tensor) -> Result<GlobalCond> {
        let (b, g) = global_cond.dims2()?;
        if g != self.global_cond_dim {
            candle_core::bail!(
                "global_cond has {g} features, the UNet expects {}",
                self.global_cond_dim
            );
        }
        let film = if g == 0 {
            self.film_bias.repeat((b, 1))?
        } else {
            let m = mish(
                &global_cond.to_dtype(self.dtype)?.contiguous()?,
                self.is_cpu(),
            )?;
            // [N, G] @ [G, B] -> [B, N]
            self.film_global
                .matmul(&m.t()?.contiguous()?)?
                .t()?
                .broadcast_add(&self.film_bias)?
                .contiguous()?
        };
        Ok(GlobalCond { film })
    }

    fn is_cpu(&self) -> bool {
        self.device.is_cpu()
    }

    /// Sinusoidal embedding -> Linear -> Mish -> Linear, then the step half of every FiLM
    /// projection (`[timesteps, N]`); the cond encoders' Mish is applied to the embedding first.
    fn step_film(&self, timesteps: &[usize]) -> Result<Tensor> {
        let d = self.cfg.diffusion_step_embed_dim;
        let half = d / 2;
        // f32 as torch computes it, so large timesteps round the same way.
        let scale = (10000f64.ln() / (half as f64 - 1.0)) as f32;
        let mut emb = vec![0f32; timesteps.len() * d];
        for (row, &timestep) in emb.chunks_exact_mut(d).zip(timesteps) {
            for i in 0..half {
                let arg = timestep as f32 * (i as f32 * -scale).exp();
                row[i] = arg.sin();
                row[half + i] = arg.cos();
            }
        }
        let cpu = self.is_cpu();
        let e = Tensor::from_vec(emb, (timesteps.len(), d), &self.device)?.to_dtype(self.dtype)?;
        let h = e
            .matmul(&self.step_fc1.0)?
            .broadcast_add(&self.step_fc1.1)?;
        let h = mish(&h, cpu)?;
        let h = h
            .matmul(&self.step_fc2.0)?
            .broadcast_add(&self.step_fc2.1)?;
        mish(&h, cpu)?.matmul(&self.film_step_t)
    }

    /// Predicted noise for `sample` (`[B, T, action_dim]`) at `timestep`.
    pub fn forward(&self, sample: &Tensor, timestep: usize, cond: &GlobalCond) -> Result<Tensor> {
        self.forward_timesteps(sample, &[timestep], cond)
    }

    /// Predicted noise for `sample` (`[B, T, action_dim]`) with one timestep per batch element,
    /// or one for all (training noises every sample at its own timestep).
    pub fn forward_timesteps(
        &self,
        sample: &Tensor,
        timesteps: &[usize],
        cond: &GlobalCond,
    ) -> Result<Tensor> {
        let (b, t, a) = sample.dims3()?;
        if timesteps.len() != 1 && timesteps.len() != b {
            candle_core::bail!(
                "{} timesteps for a batch of {b} (give one, or one per sample)",
                timesteps.len()
            );
        }
        if a != self.action_dim {
            candle_core::bail!(
                "sample has {a} action dims, the UNet expects {}",
                self.action_dim
            );
        }
        if b != cond.batch_size() {
            candle_core::bail!(
                "sample batch {b} differs from the global condition's {}",
                cond.batch_size()
            );
        }
        let m = self.cfg.horizon_multiple();
        if t % m != 0 {
            candle_core::bail!("horizon {t} is not a multiple of {m}");
        }
        let cpu = self.is_cpu();
        let film = cond.film.broadcast_add(&self.step_film(timesteps)?)?;
        let mut x = sample
            .to_dtype(self.dtype)?
            .permute((2, 0, 1))?
            .contiguous()?;
        let mut skips = Vec::with_capacity(self.down.len());
        for (r1, r2, ds) in &self.down {
            x = r2.forward(&r1.forward(&x, &film, cpu)?, &film, cpu)?;
            skips.push(x.clone());
            if let Some(ds) = ds {
                x = ds.forward(&x)?;
            }
        }
        for r in &self.mid {
            x = r.forward(&x, &film, cpu)?;
        }
        for (r1, r2, us) in &self.up {
            let skip = skips
                .pop()
                .ok_or_else(|| candle_core::Error::Msg("UNet skip stack empty".into()))?;
            x = Tensor::cat(&[&x, &skip], 0)?;
            x = r2.forward(&r1.forward(&x, &film, cpu)?, &film, cpu)?;
            x = us.forward(&x)?;
        }
        let h = self.final_conv.forward(&x)?;
        let h = norm_mish(&h, &self.final_norm, FINAL_BLOCK_GROUPS, Extra::None, cpu)?;
        self.final_out.forward(&h)?.permute((1, 2, 0))?.contiguous()
    }
}
