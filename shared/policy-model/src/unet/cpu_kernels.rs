//! The UNet's kernels: the packed panel matmul of constant weights (AVX2 + FMA where the CPU has
//! them), im2col and col2im for the convolutions, Mish, and the fused GroupNorm + Mish + FiLM or
//! residual pass. Each has a CPU implementation (generic over the storage dtype, f32 arithmetic);
//! all but the panel matmul also have a stock-candle fallback for other devices.
//!
//! Training: when an input tracks gradients (weights from a `VarMap`), weights stay dense
//! tensors, im2col and col2im run with their explicit backward (each is the other's adjoint), and
//! Mish and the GroupNorm pass take the stock-candle path, whose ops all have one. candle's own
//! `conv1d` (wrong kernel gradient on CPU: its backward passes a non-contiguous kernel, which the
//! CPU kernel copies and then does not read) and `conv_transpose1d` (no backward) are never used.

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType,
};

const GROUP_NORM_EPS: f32 = 1e-5;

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

/// A matmul's constant left operand `[M, K]`. f32 on CPU is packed at load time into panels of
/// `PANEL` rows (`[M/PANEL][K][PANEL]`, zero-padded) for [`PanelMatmul`]: the UNet's products
/// have 12 to 48 columns, where a general GEMM spends more time packing the weight at every call
/// than multiplying.
pub(super) struct Weight {
    dense: Option<Tensor>,
    packed: Option<Vec<f32>>,
    pub(super) rows: usize,
    inner: usize,
}

const PANEL: usize = 8;

impl Weight {
    /// A weight that tracks gradients stays the dense tensor, so the graph reaches it.
    pub(super) fn new(w: Tensor) -> Result<Self> {
        let (rows, inner) = w.dims2()?;
        if w.device().is_cpu() && w.dtype() == DType::F32 && !w.track_op() {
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
    pub(super) fn matmul(&self, rhs: &Tensor) -> Result<Tensor> {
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

pub(super) fn mish(x: &Tensor, cpu: bool) -> Result<Tensor> {
    if cpu && !x.track_op() {
        return x.contiguous()?.apply_op1_no_bwd(&Mish);
    }
    let e = x.clamp(f64::NEG_INFINITY, 20.0)?.exp()?;
    let n = (&e * (&e + 2.0)?)?;
    (x * &n)? / (&n + 2.0)?
}

/// `[C, B, T]` -> `[C*K (+ 1), B*T_out]`, row `c*K + k` holding the input shifted by `k - pad`
/// (zeros outside); with `ones_row`, a last row of ones for the folded bias.
struct Im2Col {
    kernel: usize,
    stride: usize,
    pad: usize,
    ones_row: bool,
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
        let extra = usize::from(self.ones_row);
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
            let mut out = vec![T::zero(); (c * k + usize::from(op.ones_row)) * row];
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
        Ok((out, Shape::from((c * self.kernel + extra, b * t_out))))
    }

    /// The adjoint of the gather is the scatter-add of [`Col2Im`]; the ones row is a constant.
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let (c, b, t) = arg.dims3()?;
        let t_cols = self.t_out(t);
        let grad = grad.narrow(0, 0, c * self.kernel)?.contiguous()?;
        let zero_bias = Tensor::zeros(c, grad.dtype(), grad.device())?;
        let op = Col2Im {
            b,
            t: t_cols,
            t_out: t,
            kernel: self.kernel,
            stride: self.stride,
            pad: self.pad,
        };
        Ok(Some(grad.apply_op2_no_bwd(&zero_bias, &op)?))
    }
}

/// `fused` false forces the stock-candle path (it is what other devices run).
pub(super) fn im2col(
    x: &Tensor,
    kernel: usize,
    stride: usize,
    pad: usize,
    fused: bool,
) -> Result<Tensor> {
    let op = Im2Col {
        kernel,
        stride,
        pad,
        ones_row: true,
    };
    if fused && x.device().is_cpu() {
        return if x.track_op() {
            x.contiguous()?.apply_op1(op)
        } else {
            x.apply_op1_no_bwd(&op)
        };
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
/// With the same kernel, stride and padding it is the adjoint of [`Im2Col`] (without ones row).
struct Col2Im {
    b: usize,
    t: usize,
    t_out: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
}

impl Col2Im {
    /// The transposed convolution's output length (no output padding).
    fn transposed_len(t: usize, kernel: usize, stride: usize, pad: usize) -> usize {
        (t - 1) * stride + kernel - 2 * pad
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
            let (b, t, k, t_out) = (op.b, op.t, op.kernel, op.t_out);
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
        Ok((out, Shape::from((c, self.b, self.t_out))))
    }

    /// `y`'s gradient is the gather of [`Im2Col`] (the scatter's adjoint), the bias's the sum
    /// over batch and time.
    fn bwd(
        &self,
        _y: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let gather = Im2Col {
            kernel: self.kernel,
            stride: self.stride,
            pad: self.pad,
            ones_row: false,
        };
        if gather.t_out(self.t_out) != self.t {
            candle_core::bail!(
                "col2im backward: {} output steps do not gather back to {}",
                self.t_out,
                self.t
            );
        }
        let grad = grad.contiguous()?;
        let grad_y = grad.apply_op1_no_bwd(&gather)?;
        let grad_bias = grad.sum((1, 2))?;
        Ok((Some(grad_y), Some(grad_bias)))
    }
}

pub(super) fn col2im(
    y: &Tensor,
    bias: &Tensor,
    b: usize,
    t: usize,
    kernel: usize,
    stride: usize,
    pad: usize,
    fused: bool,
) -> Result<Tensor> {
    let t_out = Col2Im::transposed_len(t, kernel, stride, pad);
    let op = Col2Im {
        b,
        t,
        t_out,
        kernel,
        stride,
        pad,
    };
    if fused && y.device().is_cpu() {
        return if y.track_op() || bias.track_op() {
            y.contiguous()?.apply_op2(&bias.contiguous()?, op)
        } else {
            y.apply_op2_no_bwd(bias, &op)
        };
    }
    let c = y.dim(0)? / kernel;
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
pub(super) enum Extra<'a> {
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

pub(super) fn norm_mish(
    x: &Tensor,
    params: &Tensor,
    groups: usize,
    extra: Extra,
    cpu: bool,
) -> Result<Tensor> {
    let (c, b, t) = x.dims3()?;
    let tracked = x.track_op()
        || params.track_op()
        || match &extra {
            Extra::None => false,
            Extra::Film(f) => f.track_op(),
            Extra::Residual(r) => r.track_op(),
        };
    // The fused pass has no backward: training takes the stock ops below.
    if cpu && !tracked {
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

    use crate::test_util::{max_diff, rand};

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

    /// Gradient of `sum(f(x) * w)` with respect to `x`: the backward of `f` applied to `w`.
    fn input_grad(x: &Tensor, w: &Tensor, f: impl Fn(&Tensor) -> Tensor) -> Tensor {
        let v = candle_core::Var::from_tensor(x).unwrap();
        let loss = (f(v.as_tensor()) * w).unwrap().sum_all().unwrap();
        loss.backward().unwrap().get(v.as_tensor()).unwrap().clone()
    }

    #[test]
    fn im2col_backward_equals_stock() {
        let x = rand(&[6, 2, 12], 11);
        for (k, s, p) in [(5, 1, 2), (3, 2, 1), (1, 1, 0)] {
            let t_out = (12 + 2 * p - k) / s + 1;
            let w = rand(&[6 * k + 1, 2 * t_out], 12);
            let a = input_grad(&x, &w, |x| im2col(x, k, s, p, true).unwrap());
            let b = input_grad(&x, &w, |x| im2col(x, k, s, p, false).unwrap());
            assert!(max_diff(&a, &b) < 1e-5, "k {k} s {s} p {p}");
        }
    }

    #[test]
    fn col2im_backward_equals_stock() {
        let y = rand(&[4 * 4, 2 * 6], 13);
        let w = rand(&[4, 2, 12], 14);
        let bias = rand(&[4], 15);
        let a = input_grad(&y, &w, |y| col2im(y, &bias, 2, 6, 4, 2, 1, true).unwrap());
        let b = input_grad(&y, &w, |y| col2im(y, &bias, 2, 6, 4, 2, 1, false).unwrap());
        assert!(max_diff(&a, &b) < 1e-5);
        let a = input_grad(&bias, &w, |bias| {
            col2im(&y, bias, 2, 6, 4, 2, 1, true).unwrap()
        });
        let b = input_grad(&bias, &w, |bias| {
            col2im(&y, bias, 2, 6, 4, 2, 1, false).unwrap()
        });
        assert!(max_diff(&a, &b) < 1e-5);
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
