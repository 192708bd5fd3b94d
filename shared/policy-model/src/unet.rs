//! Diffusion Policy's `ConditionalUnet1D` (Chi et al.) with FiLM scale/bias conditioning.
//!
//! Tensor names are the PyTorch state_dict names of `tools/reference/unet_reference.py`, so a
//! torch-made safetensors file loads as is. The forward pass is written for CPU inference speed
//! with rewrites that are exact in real arithmetic (DESIGN section 11):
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
//! Fused kernels compute in f32 whatever the storage dtype. They run on CPU; other devices use the
//! same algorithm written with stock candle ops.

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Device, Layout, Result, Shape, Tensor,
    WithDType,
};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

const GROUP_NORM_EPS: f32 = 1e-5;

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

/// A matmul's constant left operand `[M, K]`. f32 on CPU is packed at load time into panels of
/// `PANEL` rows (`[M/PANEL][K][PANEL]`, zero-padded) for [`PanelMatmul`]: the UNet's products
/// have 12 to 48 columns, where a general GEMM spends more time packing the weight at every call
/// than multiplying.
struct Weight {
    dense: Option<Tensor>,
    packed: Option<Vec<f32>>,
    rows: usize,
    inner: usize,
}

const PANEL: usize = 8;

impl Weight {
    fn new(w: Tensor) -> Result<Self> {
        let (rows, inner) = w.dims2()?;
        if w.device().is_cpu() && w.dtype() == DType::F32 {
            let v = w.to_vec2::<f32>()?;
            let panels = rows.div_ceil(PANEL);
            let mut packed = vec![0f32; panels * PANEL * inner];
            for (r, row) in v.iter().enumerate() {
                let (p, l) = (r / PANEL, r % PANEL);
                for (k, &x) in row.iter().enumerate() {
                    packed[(p * inner + k) * PANEL + l] = x;
                }
            }
            return Ok(Self {
                dense: None,
                packed: Some(packed),
                rows,
                inner,
            });
        }
        Ok(Self {
            dense: Some(w.contiguous()?),
            packed: None,
            rows,
            inner,
        })
    }

    /// `self @ rhs`, `rhs` `[K, N]`.
    fn matmul(&self, rhs: &Tensor) -> Result<Tensor> {
        match (&self.packed, &self.dense) {
            (Some(w), _) if rhs.dtype() == DType::F32 && rhs.device().is_cpu() => {
                rhs.contiguous()?.apply_op1_no_bwd(&PanelMatmul {
                    w,
                    rows: self.rows,
                    inner: self.inner,
                })
            }
            (_, Some(d)) => d.matmul(&rhs.contiguous()?),
            _ => candle_core::bail!("packed f32 weight used with a {:?} operand", rhs.dtype()),
        }
    }
}

struct PanelMatmul<'a> {
    w: &'a [f32],
    rows: usize,
    inner: usize,
}

impl CustomOp1 for PanelMatmul<'_> {
    fn name(&self) -> &'static str {
        "unet-panel-matmul"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (k, n) = l.shape().dims2()?;
        if k != self.inner {
            candle_core::bail!("panel matmul: inner dims {} and {k}", self.inner);
        }
        let rhs = contiguous_slice::<f32>(s, l, "panel matmul")?;
        let mut out = vec![0f32; self.rows * n];
        let panels = self.rows.div_ceil(PANEL);
        // Splitting over panels; small products stay on one thread (a spawn costs ~20 us).
        let flops = 2 * self.rows * k * n;
        let threads = if flops < 4_000_000 {
            1
        } else {
            candle_core::utils::get_num_threads().clamp(1, panels)
        };
        let per = panels.div_ceil(threads);
        let run = |p0: usize, out: &mut [f32]| {
            let np = out.len().div_ceil(PANEL * n);
            panel_rows(
                &self.w[p0 * PANEL * k..(p0 + np) * PANEL * k],
                rhs,
                k,
                n,
                out,
            );
        };
        std::thread::scope(|sc| {
            let mut rest = out.as_mut_slice();
            let mut p0 = 0;
            let mut mine = None;
            while !rest.is_empty() {
                let take = (per * PANEL * n).min(rest.len());
                let (chunk, r) = rest.split_at_mut(take);
                rest = r;
                if mine.is_none() {
                    mine = Some((p0, chunk));
                } else {
                    let start = p0;
                    sc.spawn(move || run(start, chunk));
                }
                p0 += per;
            }
            if let Some((p, chunk)) = mine {
                run(p, chunk);
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((self.rows, n))))
    }
}

/// Rows of `out` (`[rows, n]`, a multiple of PANEL rows except at the end) from their panels.
fn panel_rows(w: &[f32], rhs: &[f32], k: usize, n: usize, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has the features the function is compiled for.
            unsafe { panel_rows_avx2(w, rhs, k, n, out) };
            return;
        }
    }
    panel_rows_impl::<false>(w, rhs, k, n, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn panel_rows_avx2(w: &[f32], rhs: &[f32], k: usize, n: usize, out: &mut [f32]) {
    panel_rows_impl::<true>(w, rhs, k, n, out);
}

#[inline(always)]
fn panel_rows_impl<const FMA: bool>(w: &[f32], rhs: &[f32], k: usize, n: usize, out: &mut [f32]) {
    for (p, out_p) in out.chunks_mut(PANEL * n).enumerate() {
        let wp = &w[p * PANEL * k..(p + 1) * PANEL * k];
        let mut j0 = 0;
        while j0 + 12 <= n {
            tile::<FMA, 12>(wp, rhs, n, j0, out_p);
            j0 += 12;
        }
        while j0 + 4 <= n {
            tile::<FMA, 4>(wp, rhs, n, j0, out_p);
            j0 += 4;
        }
        while j0 < n {
            tile::<FMA, 1>(wp, rhs, n, j0, out_p);
            j0 += 1;
        }
    }
}

/// `out[l, j0 + j] = sum_k w[k][l] * rhs[k, j0 + j]` for one panel and NJ columns, the
/// accumulators (PANEL x NJ) held in registers across the whole inner dimension.
#[inline(always)]
fn tile<const FMA: bool, const NJ: usize>(
    wp: &[f32],
    rhs: &[f32],
    n: usize,
    j0: usize,
    out_p: &mut [f32],
) {
    let mut acc = [[0f32; PANEL]; NJ];
    for (wk, rk) in wp.chunks_exact(PANEL).zip(rhs.chunks_exact(n)) {
        let wv: &[f32; PANEL] = wk.try_into().expect("chunks_exact gives PANEL");
        let rv: &[f32; NJ] = rk[j0..j0 + NJ].try_into().expect("NJ columns");
        for j in 0..NJ {
            let c = rv[j];
            for l in 0..PANEL {
                acc[j][l] = if FMA {
                    wv[l].mul_add(c, acc[j][l])
                } else {
                    acc[j][l] + wv[l] * c
                };
            }
        }
    }
    let rows = out_p.len() / n;
    for l in 0..rows {
        for j in 0..NJ {
            out_p[l * n + j0 + j] = acc[j][l];
        }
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
    /// projection (`[1, N]`); the cond encoders' Mish is applied to the embedding first.
    fn step_film(&self, timestep: usize) -> Result<Tensor> {
        let d = self.cfg.diffusion_step_embed_dim;
        let half = d / 2;
        // f32 as torch computes it, so large timesteps round the same way.
        let scale = (10000f64.ln() / (half as f64 - 1.0)) as f32;
        let mut emb = vec![0f32; d];
        for i in 0..half {
            let arg = timestep as f32 * (i as f32 * -scale).exp();
            emb[i] = arg.sin();
            emb[half + i] = arg.cos();
        }
        let cpu = self.is_cpu();
        let e = Tensor::from_vec(emb, (1, d), &self.device)?.to_dtype(self.dtype)?;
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
        let (b, t, a) = sample.dims3()?;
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
        let film = cond.film.broadcast_add(&self.step_film(timestep)?)?;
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
        let h = norm_mish(&h, &self.final_norm, self.cfg.n_groups, Extra::None, cpu)?;
        self.final_out.forward(&h)?.permute((1, 2, 0))?.contiguous()
    }
}

// ---------------------------------------------------------------------------------------------
// Kernels. Each has a CPU implementation (generic over the storage dtype, f32 arithmetic) and a
// stock-candle fallback for other devices.

fn contiguous_slice<'a, T: WithDType>(
    s: &'a CpuStorage,
    l: &Layout,
    what: &str,
) -> Result<&'a [T]> {
    let (a, b) = l
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{what}: input must be contiguous")))?;
    Ok(&T::cpu_storage_as_slice(s)?[a..b])
}

/// Calls `$f(witness, args..)` with the element type of storage `$s`; the witness slice only
/// fixes the generic type.
macro_rules! dispatch {
    ($s:expr, $f:ident ( $($arg:expr),* )) => {
        match $s {
            CpuStorage::F32(w) => $f(&w[..0], $($arg),*),
            CpuStorage::F64(w) => $f(&w[..0], $($arg),*),
            CpuStorage::BF16(w) => $f(&w[..0], $($arg),*),
            CpuStorage::F16(w) => $f(&w[..0], $($arg),*),
            _ => candle_core::bail!("unsupported dtype for a UNet kernel"),
        }
    };
}

#[inline]
fn mish_f32(x: f32) -> f32 {
    let e = x.min(20.0).exp();
    let n = e * (e + 2.0);
    x * n / (n + 2.0)
}

struct Mish;

impl CustomOp1 for Mish {
    fn name(&self) -> &'static str {
        "unet-mish"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        fn run<T: WithDType>(_: &[T], s: &CpuStorage, l: &Layout) -> Result<CpuStorage> {
            let x = contiguous_slice::<T>(s, l, "mish")?;
            let y: Vec<T> = x
                .iter()
                .map(|&v| T::from_f64(mish_f32(v.to_f64() as f32) as f64))
                .collect();
            Ok(T::to_cpu_storage_owned(y))
        }
        Ok((dispatch!(s, run(s, l))?, l.shape().clone()))
    }
}

fn mish(x: &Tensor, cpu: bool) -> Result<Tensor> {
    if cpu {
        return x.contiguous()?.apply_op1_no_bwd(&Mish);
    }
    let e = x.clamp(f64::NEG_INFINITY, 20.0)?.exp()?;
    let n = (&e * (&e + 2.0)?)?;
    (x * &n)? / (&n + 2.0)?
}

/// `[C, B, T]` -> `[C*K + 1, B*T_out]`, row `c*K + k` holding the input shifted by `k - pad`
/// (zeros outside), the last row ones for the folded bias.
struct Im2Col {
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl Im2Col {
    fn t_out(&self, t: usize) -> usize {
        (t + 2 * self.pad - self.kernel) / self.stride + 1
    }
}

impl CustomOp1 for Im2Col {
    fn name(&self) -> &'static str {
        "unet-im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (c, b, t) = l.shape().dims3()?;
        let t_out = self.t_out(t);
        fn run<T: WithDType>(
            _: &[T],
            op: &Im2Col,
            s: &CpuStorage,
            l: &Layout,
            c: usize,
            b: usize,
            t: usize,
            t_out: usize,
        ) -> Result<CpuStorage> {
            let x = contiguous_slice::<T>(s, l, "im2col")?;
            let k = op.kernel;
            let row = b * t_out;
            let mut out = vec![T::zero(); (c * k + 1) * row];
            for ci in 0..c {
                for bi in 0..b {
                    let src = &x[(ci * b + bi) * t..(ci * b + bi + 1) * t];
                    for kk in 0..k {
                        let dst = &mut out[(ci * k + kk) * row + bi * t_out..][..t_out];
                        for (to, d) in dst.iter_mut().enumerate() {
                            let ti = (to * op.stride + kk) as isize - op.pad as isize;
                            if ti >= 0 && (ti as usize) < t {
                                *d = src[ti as usize];
                            }
                        }
                    }
                }
            }
            out[c * k * row..].fill(T::one());
            Ok(T::to_cpu_storage_owned(out))
        }
        let out = dispatch!(s, run(self, s, l, c, b, t, t_out))?;
        Ok((out, Shape::from((c * self.kernel + 1, b * t_out))))
    }
}

/// `fused` false forces the stock-candle path (it is what other devices run).
fn im2col(x: &Tensor, kernel: usize, stride: usize, pad: usize, fused: bool) -> Result<Tensor> {
    let op = Im2Col {
        kernel,
        stride,
        pad,
    };
    if fused && x.device().is_cpu() {
        return x.apply_op1_no_bwd(&op);
    }
    let (c, b, t) = x.dims3()?;
    let t_out = op.t_out(t);
    let xp = x.pad_with_zeros(2, pad, pad)?;
    let mut shifted = Vec::with_capacity(kernel);
    for k in 0..kernel {
        let s = xp.narrow(2, k, (t_out - 1) * stride + 1)?;
        let s = if stride > 1 {
            let idx = Tensor::arange_step(
                0u32,
                ((t_out - 1) * stride + 1) as u32,
                stride as u32,
                x.device(),
            )?;
            s.contiguous()?.index_select(&idx, 2)?
        } else {
            s
        };
        shifted.push(s);
    }
    // [C, K, B, T_out] -> [C*K, B*T_out], then the ones row.
    let cols = Tensor::stack(&shifted, 1)?.reshape((c * kernel, b * t_out))?;
    let ones = Tensor::ones((1, b * t_out), x.dtype(), x.device())?;
    Tensor::cat(&[cols, ones], 0)
}

/// Scatter of a transposed convolution: `y` `[C*K, B*T]` -> `[C, B, T_out]`,
/// `out[c, b, s] = bias[c] + sum over t*stride + k - pad = s of y[c*K + k, b*T + t]`.
struct Col2Im {
    b: usize,
    t: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl Col2Im {
    fn t_out(&self) -> usize {
        (self.t - 1) * self.stride + self.kernel - 2 * self.pad
    }
}

impl CustomOp2 for Col2Im {
    fn name(&self) -> &'static str {
        "unet-col2im"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (ck, _) = l1.shape().dims2()?;
        let c = ck / self.kernel;
        fn run<T: WithDType>(
            _: &[T],
            op: &Col2Im,
            s1: &CpuStorage,
            l1: &Layout,
            s2: &CpuStorage,
            l2: &Layout,
            c: usize,
        ) -> Result<CpuStorage> {
            let y = contiguous_slice::<T>(s1, l1, "col2im")?;
            let bias = contiguous_slice::<T>(s2, l2, "col2im bias")?;
            let (b, t, k) = (op.b, op.t, op.kernel);
            let t_out = op.t_out();
            let mut out = vec![T::zero(); c * b * t_out];
            let mut acc = vec![0f32; t_out];
            for ci in 0..c {
                for bi in 0..b {
                    acc.fill(bias[ci].to_f64() as f32);
                    for kk in 0..k {
                        let src = &y[(ci * k + kk) * b * t + bi * t..][..t];
                        for (ti, v) in src.iter().enumerate() {
                            let s = (ti * op.stride + kk) as isize - op.pad as isize;
                            if s >= 0 && (s as usize) < t_out {
                                acc[s as usize] += v.to_f64() as f32;
                            }
                        }
                    }
                    let dst = &mut out[(ci * b + bi) * t_out..][..t_out];
                    for (d, a) in dst.iter_mut().zip(&acc) {
                        *d = T::from_f64(*a as f64);
                    }
                }
            }
            Ok(T::to_cpu_storage_owned(out))
        }
        let out = dispatch!(s1, run(self, s1, l1, s2, l2, c))?;
        Ok((out, Shape::from((c, self.b, self.t_out()))))
    }
}

fn col2im(
    y: &Tensor,
    bias: &Tensor,
    b: usize,
    t: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    fused: bool,
) -> Result<Tensor> {
    let op = Col2Im {
        b,
        t,
        kernel,
        stride,
        pad,
    };
    if fused && y.device().is_cpu() {
        return y.apply_op2_no_bwd(bias, &op);
    }
    let c = y.dim(0)? / kernel;
    let t_out = op.t_out();
    let full = (t - 1) * stride + kernel;
    let y = y.reshape((c, kernel, b, t))?;
    let mut out = Tensor::zeros((c, b, full), y.dtype(), y.device())?;
    for k in 0..kernel {
        // Place y[:, k, :, t] at position t*stride + k via interleaving with zeros.
        let yk = y.narrow(1, k, 1)?.squeeze(1)?;
        let spread = if stride > 1 {
            let z = Tensor::zeros((c, b, t, stride - 1), y.dtype(), y.device())?;
            Tensor::cat(&[yk.unsqueeze(3)?, z], 3)?
                .reshape((c, b, t * stride))?
                .narrow(2, 0, (t - 1) * stride + 1)?
        } else {
            yk
        };
        let spread = spread.pad_with_zeros(2, k, full - k - spread.dim(2)?)?;
        out = (out + spread)?;
    }
    out.narrow(2, pad, t_out)?
        .broadcast_add(&bias.reshape((c, 1, 1))?)
}

/// What follows GroupNorm + Mish in a fused pass.
enum Extra<'a> {
    None,
    /// `[B, 2C]` (scale then bias): `scale * y + bias`.
    Film(&'a Tensor),
    /// `[C, B, T]`: `y + residual`.
    Residual(&'a Tensor),
}

/// GroupNorm over `[C, B, T]` (groups of channels, per batch element), then Mish, then `Extra`.
struct NormMish {
    groups: usize,
    mode: u8,
}

const MODE_FILM: u8 = 1;
const MODE_RESIDUAL: u8 = 2;

fn norm_mish_cpu<T: WithDType>(
    _: &[T],
    op: &NormMish,
    x: &CpuStorage,
    lx: &Layout,
    p: &CpuStorage,
    lp: &Layout,
    extra: Option<(&CpuStorage, &Layout)>,
) -> Result<CpuStorage> {
    let (c, b, t) = lx.shape().dims3()?;
    let x = contiguous_slice::<T>(x, lx, "group norm")?;
    let params = contiguous_slice::<T>(p, lp, "group norm params")?;
    let (gamma, beta) = params.split_at(c);
    let cg = c / op.groups;
    let n = (cg * t) as f32;
    let mut out = vec![T::zero(); c * b * t];
    // FiLM rows may be a strided view of the concatenated projection.
    let film = match (op.mode, extra) {
        (MODE_FILM, Some((s, l))) => {
            let (fb, f2c) = l.shape().dims2()?;
            if fb != b || f2c != 2 * c || l.stride()[1] != 1 {
                candle_core::bail!("FiLM input must be [B, 2C] with unit column stride");
            }
            Some((T::cpu_storage_as_slice(s)?, l.start_offset(), l.stride()[0]))
        }
        _ => None,
    };
    let residual = match (op.mode, extra) {
        (MODE_RESIDUAL, Some((s, l))) => Some(contiguous_slice::<T>(s, l, "residual")?),
        _ => None,
    };
    for bi in 0..b {
        for g in 0..op.groups {
            let rows = || (g * cg..(g + 1) * cg).map(|ci| (ci, (ci * b + bi) * t));
            let mut sum = 0f32;
            for (_, o) in rows() {
                sum += x[o..o + t].iter().map(|v| v.to_f64() as f32).sum::<f32>();
            }
            let mean = sum / n;
            let mut var = 0f32;
            for (_, o) in rows() {
                var += x[o..o + t]
                    .iter()
                    .map(|v| (v.to_f64() as f32 - mean).powi(2))
                    .sum::<f32>();
            }
            let rstd = 1.0 / (var / n + GROUP_NORM_EPS).sqrt();
            for (ci, o) in rows() {
                let a = rstd * gamma[ci].to_f64() as f32;
                let bb = beta[ci].to_f64() as f32 - mean * a;
                let (fs, fbias) = match film {
                    Some((f, off, s0)) => {
                        let row = off + bi * s0;
                        (f[row + ci].to_f64() as f32, f[row + c + ci].to_f64() as f32)
                    }
                    None => (1.0, 0.0),
                };
                for i in 0..t {
                    let mut y = mish_f32(x[o + i].to_f64() as f32 * a + bb);
                    y = fs * y + fbias;
                    if let Some(r) = residual {
                        y += r[o + i].to_f64() as f32;
                    }
                    out[o + i] = T::from_f64(y as f64);
                }
            }
        }
    }
    Ok(T::to_cpu_storage_owned(out))
}

impl CustomOp2 for NormMish {
    fn name(&self) -> &'static str {
        "unet-group-norm-mish"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let out = dispatch!(s1, norm_mish_cpu(self, s1, l1, s2, l2, None))?;
        Ok((out, l1.shape().clone()))
    }
}

impl CustomOp3 for NormMish {
    fn name(&self) -> &'static str {
        "unet-group-norm-mish-film"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let out = dispatch!(s1, norm_mish_cpu(self, s1, l1, s2, l2, Some((s3, l3))))?;
        Ok((out, l1.shape().clone()))
    }
}

fn norm_mish(
    x: &Tensor,
    params: &Tensor,
    groups: usize,
    extra: Extra,
    cpu: bool,
) -> Result<Tensor> {
    let (c, b, t) = x.dims3()?;
    if cpu {
        return match extra {
            Extra::None => x.apply_op2_no_bwd(params, &NormMish { groups, mode: 0 }),
            Extra::Film(f) => x.apply_op3_no_bwd(
                params,
                f,
                &NormMish {
                    groups,
                    mode: MODE_FILM,
                },
            ),
            Extra::Residual(r) => x.apply_op3_no_bwd(
                params,
                &r.contiguous()?,
                &NormMish {
                    groups,
                    mode: MODE_RESIDUAL,
                },
            ),
        };
    }
    let dtype = x.dtype();
    let xf = x
        .to_dtype(DType::F32)?
        .reshape((groups, c / groups, b, t))?;
    let mean = xf.mean_keepdim(1)?.mean_keepdim(3)?;
    let xc = xf.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(1)?.mean_keepdim(3)?;
    let xn = xc
        .broadcast_div(&(var + GROUP_NORM_EPS as f64)?.sqrt()?)?
        .reshape((c, b, t))?;
    let p = params.to_dtype(DType::F32)?;
    let y = xn
        .broadcast_mul(&p.get(0)?.reshape((c, 1, 1))?)?
        .broadcast_add(&p.get(1)?.reshape((c, 1, 1))?)?;
    let mut y = mish(&y, false)?;
    match extra {
        Extra::None => {}
        Extra::Film(f) => {
            let f = f.to_dtype(DType::F32)?.t()?; // [2C, B]
            let scale = f.narrow(0, 0, c)?.unsqueeze(2)?;
            let bias = f.narrow(0, c, c)?.unsqueeze(2)?;
            y = y.broadcast_mul(&scale)?.broadcast_add(&bias)?;
        }
        Extra::Residual(r) => y = (y + r.to_dtype(DType::F32)?)?,
    }
    y.to_dtype(dtype)
}

#[cfg(test)]
mod tests {
    //! The fused CPU kernels against the stock-candle path that other devices run.
    use super::*;

    fn rand(shape: &[usize], seed: u64) -> Tensor {
        // Small LCG: deterministic, no rand dependency.
        let n: usize = shape.iter().product();
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let v: Vec<f32> = (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 4.0 - 2.0
            })
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        assert_eq!(a.dims(), b.dims());
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn im2col_fused_equals_stock() {
        let x = rand(&[6, 2, 12], 1);
        for (k, s, p) in [(5, 1, 2), (3, 2, 1), (1, 1, 0)] {
            let a = im2col(&x, k, s, p, true).unwrap();
            let b = im2col(&x, k, s, p, false).unwrap();
            assert_eq!(max_diff(&a, &b), 0.0, "k {k} s {s} p {p}");
        }
    }

    #[test]
    fn col2im_fused_equals_stock() {
        let y = rand(&[4 * 4, 2 * 6], 2);
        let bias = rand(&[4], 3);
        let a = col2im(&y, &bias, 2, 6, 4, 2, 1, true).unwrap();
        let b = col2im(&y, &bias, 2, 6, 4, 2, 1, false).unwrap();
        assert_eq!(a.dims(), &[4, 2, 12]);
        assert!(max_diff(&a, &b) < 1e-6);
    }

    #[test]
    fn norm_mish_fused_equals_stock() {
        let x = rand(&[16, 2, 10], 4);
        let params = rand(&[2, 16], 5);
        let film_all = rand(&[2, 40], 6);
        let film = film_all.narrow(1, 4, 32).unwrap();
        let res = rand(&[16, 2, 10], 7);
        for (name, extra) in [
            ("none", Extra::None),
            ("film", Extra::Film(&film)),
            ("residual", Extra::Residual(&res)),
        ] {
            let e2 = match &extra {
                Extra::None => Extra::None,
                Extra::Film(f) => Extra::Film(f),
                Extra::Residual(r) => Extra::Residual(r),
            };
            let a = norm_mish(&x, &params, 4, extra, true).unwrap();
            let b = norm_mish(&x, &params, 4, e2, false).unwrap();
            assert!(max_diff(&a, &b) < 1e-5, "{name}");
        }
    }

    #[test]
    fn mish_matches_its_definition() {
        let x = (rand(&[1000], 8) * 15.0).unwrap();
        let a = mish(&x, true).unwrap();
        let sp = (x.exp().unwrap() + 1.0).unwrap().log().unwrap();
        let b = (&x * sp.tanh().unwrap()).unwrap();
        assert!(max_diff(&a, &b) < 1e-5);
        assert!(max_diff(&mish(&x, false).unwrap(), &a) < 1e-5);
    }

    #[test]
    fn panel_matmul_equals_dense() {
        // Rows not a multiple of the panel, columns over several tile widths, big enough to split
        // over threads.
        for (m, k, n) in [(13, 7, 17), (300, 257, 48), (25, 1281, 12)] {
            let w = rand(&[m, k], 9);
            let x = rand(&[k, n], 10);
            let packed = Weight::new(w.clone()).unwrap();
            assert!(packed.packed.is_some());
            let a = packed.matmul(&x).unwrap();
            let b = w.matmul(&x).unwrap();
            let scale = b
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(max_diff(&a, &b) < 1e-5 * scale, "{m}x{k}x{n}");
        }
    }
}
