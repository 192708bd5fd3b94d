//! Fused CPU kernels with a backward pass for training the vision tower: softmax over the last
//! dimension, LayerNorm and QuickGELU. candle's own fused kernels have none, and their composed forms (five
//! to nine tensor ops, most of them broadcasting) walk the attention scores and the residual
//! stream many times forwards and backwards. f32 on CPU only; other dtypes and devices keep the
//! composed forms. The arithmetic is that of the composed forms (`exp(x - max) / sum`;
//! `(x - mean) / sqrt(var + eps) * w + b` with the two-pass variance), rows split over candle's
//! threads.

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Result, Shape, Tensor,
};

fn slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> Result<&'a [f32]> {
    let (a, b) = l
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{what}: input must be contiguous")))?;
    match s {
        CpuStorage::F32(v) => Ok(&v[a..b]),
        _ => candle_core::bail!("{what}: f32 only"),
    }
}

/// Runs `f(first_row, rows_in, rows_out)` over `out` (rows of `out_width`) and `input` (rows of
/// `in_width`) split into one contiguous block of rows per thread.
fn par_rows(
    input_rows: usize,
    out: &mut [f32],
    out_width: usize,
    f: impl Fn(usize, &mut [f32]) + Sync,
) {
    let threads = candle_core::utils::get_num_threads().clamp(1, input_rows.max(1));
    let per = input_rows.div_ceil(threads).max(1);
    if threads == 1 || out_width == 0 {
        f(0, out);
        return;
    }
    std::thread::scope(|s| {
        for (i, chunk) in out.chunks_mut(per * out_width).enumerate() {
            let f = &f;
            s.spawn(move || f(i * per, chunk));
        }
    });
}

fn softmax_row(x: &[f32], y: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0f32;
    for (o, &v) in y.iter_mut().zip(x) {
        *o = (v - max).exp();
        sum += *o;
    }
    for o in y.iter_mut() {
        *o /= sum;
    }
}

/// `softmax(x)` over the last dimension.
struct Softmax;

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "vision-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "softmax")?;
        let d = l.dims().last().copied().unwrap_or(1);
        let rows = x.len() / d.max(1);
        let mut out = vec![0f32; x.len()];
        par_rows(rows, &mut out, d, |r0, ys| {
            for (i, y) in ys.chunks_mut(d).enumerate() {
                let r = r0 + i;
                softmax_row(&x[r * d..(r + 1) * d], y);
            }
        });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    /// `dx = y * (g - sum(g * y))` per row, in one pass.
    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            res.apply_op2_no_bwd(&grad.contiguous()?, &SoftmaxGrad)?,
        ))
    }
}

/// The softmax's input gradient from its output `y` and the output gradient `g`.
struct SoftmaxGrad;

impl CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "vision-softmax-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let y = slice(s1, l1, "softmax grad")?;
        let g = slice(s2, l2, "softmax grad")?;
        if l1.shape() != l2.shape() {
            candle_core::bail!("softmax grad: shapes {:?} and {:?}", l1.shape(), l2.shape());
        }
        let d = l1.dims().last().copied().unwrap_or(1);
        let rows = y.len() / d.max(1);
        let mut out = vec![0f32; y.len()];
        par_rows(rows, &mut out, d, |r0, dxs| {
            for (i, dx) in dxs.chunks_mut(d).enumerate() {
                let r = r0 + i;
                let (yr, gr) = (&y[r * d..(r + 1) * d], &g[r * d..(r + 1) * d]);
                let dot: f32 = yr.iter().zip(gr).map(|(a, b)| a * b).sum();
                for ((o, &a), &b) in dx.iter_mut().zip(yr).zip(gr) {
                    *o = a * (b - dot);
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// Softmax over the last dimension of a tensor that tracks gradients, on the fused kernel when it
/// is f32 on CPU.
pub(super) fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        x.contiguous()?.apply_op1(Softmax)
    } else {
        candle_nn::ops::softmax(x, candle_core::D::Minus1)
    }
}

/// Mean and `sqrt(var + eps)` of a row, as `layer_norm_slow` computes them (its division by the
/// width is a multiplication by the reciprocal).
fn moments(x: &[f32], eps: f32) -> (f32, f32) {
    let inv_h = 1.0 / x.len() as f32;
    let mean = x.iter().sum::<f32>() * inv_h;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() * inv_h;
    (mean, (var + eps).sqrt())
}

/// LayerNorm over the last dimension: `(x, weight, bias)`.
struct LayerNorm {
    eps: f32,
}

impl CustomOp3 for LayerNorm {
    fn name(&self) -> &'static str {
        "vision-layer-norm"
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
        let x = slice(s1, l1, "layer norm")?;
        let w = slice(s2, l2, "layer norm")?;
        let b = slice(s3, l3, "layer norm")?;
        let h = w.len();
        if b.len() != h || l1.dims().last() != Some(&h) {
            candle_core::bail!(
                "layer norm: input {:?}, weight {h}, bias {}",
                l1.dims(),
                b.len()
            );
        }
        let rows = x.len() / h;
        let mut out = vec![0f32; x.len()];
        let eps = self.eps;
        par_rows(rows, &mut out, h, |r0, ys| {
            for (i, y) in ys.chunks_mut(h).enumerate() {
                let xr = &x[(r0 + i) * h..(r0 + i + 1) * h];
                let (mean, std) = moments(xr, eps);
                for (((o, &v), &wi), &bi) in y.iter_mut().zip(xr).zip(w).zip(b) {
                    *o = (v - mean) / std * wi + bi;
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let dx = x.apply_op3_no_bwd(w, &grad, &LayerNormInputGrad { eps: self.eps })?;
        let wb = x.apply_op2_no_bwd(&grad, &LayerNormParamGrad { eps: self.eps })?;
        Ok((Some(dx), Some(wb.get(0)?), Some(wb.get(1)?)))
    }
}

/// `dx = rstd * (g w - mean(g w) - x̂ mean(g w x̂))` per row, from `(x, weight, g)`.
struct LayerNormInputGrad {
    eps: f32,
}

impl CustomOp3 for LayerNormInputGrad {
    fn name(&self) -> &'static str {
        "vision-layer-norm-input-grad"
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
        let x = slice(s1, l1, "layer norm grad")?;
        let w = slice(s2, l2, "layer norm grad")?;
        let g = slice(s3, l3, "layer norm grad")?;
        let h = w.len();
        let rows = x.len() / h;
        let mut out = vec![0f32; x.len()];
        let eps = self.eps;
        par_rows(rows, &mut out, h, |r0, dxs| {
            let mut gw = vec![0f32; h];
            for (i, dx) in dxs.chunks_mut(h).enumerate() {
                let r = r0 + i;
                let (xr, gr) = (&x[r * h..(r + 1) * h], &g[r * h..(r + 1) * h]);
                let (mean, std) = moments(xr, eps);
                let rstd = 1.0 / std;
                let (mut sum_gw, mut sum_gwx) = (0f32, 0f32);
                for j in 0..h {
                    gw[j] = gr[j] * w[j];
                    sum_gw += gw[j];
                    sum_gwx += gw[j] * (xr[j] - mean) * rstd;
                }
                let (m1, m2) = (sum_gw / h as f32, sum_gwx / h as f32);
                for j in 0..h {
                    let xhat = (xr[j] - mean) * rstd;
                    dx[j] = rstd * (gw[j] - m1 - xhat * m2);
                }
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// `[sum over rows of g x̂; sum over rows of g]`, `[2, hidden]`, from `(x, g)`.
struct LayerNormParamGrad {
    eps: f32,
}

impl CustomOp2 for LayerNormParamGrad {
    fn name(&self) -> &'static str {
        "vision-layer-norm-param-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = slice(s1, l1, "layer norm grad")?;
        let g = slice(s2, l2, "layer norm grad")?;
        let h = l1.dims().last().copied().unwrap_or(1);
        let rows = x.len() / h.max(1);
        let threads = candle_core::utils::get_num_threads().clamp(1, rows.max(1));
        let per = rows.div_ceil(threads).max(1);
        // One partial sum per block of rows, added in block order: the same result whatever
        // thread finishes first.
        let mut partial = vec![0f32; threads * 2 * h];
        std::thread::scope(|s| {
            for (t, acc) in partial.chunks_mut(2 * h).enumerate() {
                s.spawn(move || {
                    let (dw, db) = acc.split_at_mut(h);
                    for r in (t * per)..((t + 1) * per).min(rows) {
                        let (xr, gr) = (&x[r * h..(r + 1) * h], &g[r * h..(r + 1) * h]);
                        let (mean, std) = moments(xr, self.eps);
                        for j in 0..h {
                            dw[j] += gr[j] * ((xr[j] - mean) / std);
                            db[j] += gr[j];
                        }
                    }
                });
            }
        });
        let mut out = vec![0f32; 2 * h];
        for acc in partial.chunks(2 * h) {
            for (o, a) in out.iter_mut().zip(acc) {
                *o += a;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((2, h))))
    }
}

/// LayerNorm over the last dimension of a tensor that tracks gradients, on the fused kernels when
/// everything is f32 on CPU.
pub(super) fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f32) -> Result<Tensor> {
    let f32_cpu = |t: &Tensor| t.device().is_cpu() && t.dtype() == DType::F32;
    if f32_cpu(x) && f32_cpu(weight) && f32_cpu(bias) {
        x.contiguous()?.apply_op3(
            &weight.contiguous()?,
            &bias.contiguous()?,
            LayerNorm { eps },
        )
    } else {
        candle_nn::ops::layer_norm_slow(x, weight, bias, eps)
    }
}

/// `x * sigmoid(1.702 x)`, the sigmoid as candle's (`1 / (1 + exp(-v))`).
#[inline]
fn quick_gelu_parts(x: f32) -> (f32, f32) {
    let s = 1.0 / (1.0 + (-(x * 1.702)).exp());
    (x * s, s)
}

/// QuickGELU, `x * sigmoid(1.702 x)`.
struct QuickGelu;

impl CustomOp1 for QuickGelu {
    fn name(&self) -> &'static str {
        "vision-quick-gelu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = slice(s, l, "quick gelu")?;
        let d = l.dims().last().copied().unwrap_or(1).max(1);
        let mut out = vec![0f32; x.len()];
        par_rows(x.len() / d, &mut out, d, |r0, ys| {
            let xs = &x[r0 * d..r0 * d + ys.len()];
            for (o, &v) in ys.iter_mut().zip(xs) {
                *o = quick_gelu_parts(v).0;
            }
        });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            arg.apply_op2_no_bwd(&grad.contiguous()?, &QuickGeluGrad)?,
        ))
    }
}

/// `g * (s + 1.702 x s (1 - s))` from `(x, g)`.
struct QuickGeluGrad;

impl CustomOp2 for QuickGeluGrad {
    fn name(&self) -> &'static str {
        "vision-quick-gelu-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let x = slice(s1, l1, "quick gelu grad")?;
        let g = slice(s2, l2, "quick gelu grad")?;
        if l1.shape() != l2.shape() {
            candle_core::bail!(
                "quick gelu grad: shapes {:?} and {:?}",
                l1.shape(),
                l2.shape()
            );
        }
        let d = l1.dims().last().copied().unwrap_or(1).max(1);
        let mut out = vec![0f32; x.len()];
        par_rows(x.len() / d, &mut out, d, |r0, dxs| {
            let (xs, gs) = (
                &x[r0 * d..r0 * d + dxs.len()],
                &g[r0 * d..r0 * d + dxs.len()],
            );
            for ((o, &v), &gv) in dxs.iter_mut().zip(xs).zip(gs) {
                let (_, s) = quick_gelu_parts(v);
                *o = gv * (s + 1.702 * v * s * (1.0 - s));
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }
}

/// QuickGELU of a tensor that tracks gradients, on the fused kernel when it is f32 on CPU.
pub(super) fn quick_gelu(x: &Tensor) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        x.contiguous()?.apply_op1(QuickGelu)
    } else {
        x * candle_nn::ops::sigmoid(&(x * 1.702)?)?
    }
}

#[cfg(test)]
mod tests {
    use candle_core::Var;

    use super::*;

    use crate::test_util::{max_diff, rand};

    /// The fused kernels against the composed forms they replace: outputs and every gradient of a
    /// weighted sum of the output (so each output element has its own gradient).
    #[test]
    fn fused_equal_composed() {
        // More rows than threads, and a width that is no multiple of a vector.
        let x = Var::from_tensor(&rand(&[3, 5, 37], 1)).unwrap();
        let w = Var::from_tensor(&rand(&[37], 2).affine(0.3, 1.0).unwrap()).unwrap();
        let b = Var::from_tensor(&rand(&[37], 3)).unwrap();
        let probe = rand(&[3, 5, 37], 4);
        let loss = |y: Tensor| (y * &probe).unwrap().sum_all().unwrap();

        let fused = softmax_last_dim(x.as_tensor()).unwrap();
        let stock = candle_nn::ops::softmax(x.as_tensor(), candle_core::D::Minus1).unwrap();
        assert!(max_diff(&fused, &stock) < 1e-6);
        let gf = loss(fused).backward().unwrap();
        let gs = loss(stock).backward().unwrap();
        assert!(max_diff(gf.get(&x).unwrap(), gs.get(&x).unwrap()) < 1e-5);

        let fused = quick_gelu(x.as_tensor()).unwrap();
        let xs = x.as_tensor();
        let stock = (xs * candle_nn::ops::sigmoid(&(xs * 1.702).unwrap()).unwrap()).unwrap();
        assert!(max_diff(&fused, &stock) < 1e-6);
        let gf = loss(fused).backward().unwrap();
        let gs = loss(stock).backward().unwrap();
        assert!(max_diff(gf.get(&x).unwrap(), gs.get(&x).unwrap()) < 1e-5);

        let fused = layer_norm(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap();
        let stock =
            candle_nn::ops::layer_norm_slow(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5)
                .unwrap();
        assert!(max_diff(&fused, &stock) < 1e-5);
        let gf = loss(fused).backward().unwrap();
        let gs = loss(stock).backward().unwrap();
        for v in [&x, &w, &b] {
            let (a, e) = (gf.get(v).unwrap(), gs.get(v).unwrap());
            assert!(max_diff(a, e) < 1e-4, "{}", max_diff(a, e));
        }
    }
}
