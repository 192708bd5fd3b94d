//! CLIP ViT vision encoder (the image tower of Hugging Face's `CLIPVisionModel`), embedding =
//! `post_layernorm(last_hidden_state[:, 0])`, the pooled CLS token (docs/architecture.md section
//! 8).
//!
//! Written here rather than taken from `candle_transformers::models::clip`, which fixes the
//! LayerNorm epsilon and the activation, silently puts a random `class_embedding` in place of a
//! missing one, projects q, k and v with three matmuls, and whose patch convolution has no bf16
//! kernel on CPU ("unsupported dtype BF16 for op matmul"). This one reads the same tensors and:
//! - projects q, k and v with one fused matmul, the attention scale folded into the q rows (exact
//!   for the usual head sizes, whose scale is a power of two);
//! - embeds patches with one matmul over the unfolded image (the stride-p convolution it is);
//! - keeps the residual stream as a `[N * tokens, hidden]` matrix, so every Linear is one matmul;
//! - in the last layer computes only the CLS row past the key/value projection (nothing else is
//!   pooled);
//! - in bf16/f16 runs the weights' matmuls in that dtype and attention (scores, softmax, weighted
//!   sum) in f32; LayerNorm always accumulates in f32.
//!
//! candle's fused LayerNorm and softmax kernels have no backward pass: a graph that tracks
//! gradients (training from a `VarMap`) takes ours instead (`train_kernels`: LayerNorm, softmax
//! and QuickGELU with their backward, f32 on CPU), or the composed forms elsewhere. The composed
//! forms keep every intermediate tensor for the backward pass and walk it once per op: they made
//! the tower's training step slow and its memory about 1.6 times larger.

mod train_kernels;

use candle_core::{DType, IndexOp, Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder};
use serde::{Deserialize, Serialize};

/// Prefix of the vision tower in a Hugging Face CLIP file (CLIPModel, openai/clip-vit-base-patch16).
pub const VISION_PREFIX: &str = "vision_model";

/// The MLP activation, named as in Hugging Face's `hidden_act`.
#[derive(Serialize, Deserialize, Clone, Copy, Debug, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum VisionActivation {
    /// `x * sigmoid(1.702 x)`, what OpenAI's CLIP models use.
    QuickGelu,
    /// Exact (erf) GELU.
    Gelu,
}

/// Sizes of a CLIP vision tower (the `vision_config` of a Hugging Face CLIP config.json).
#[derive(Serialize, Deserialize, Clone, Debug, PartialEq)]
pub struct VisionConfig {
    pub image_size: usize,
    pub patch_size: usize,
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub intermediate_size: usize,
    pub layer_norm_eps: f64,
    pub hidden_act: VisionActivation,
    pub num_channels: usize,
}

impl VisionConfig {
    /// openai/clip-vit-base-patch16.
    pub fn vit_b16() -> Self {
        Self {
            image_size: 224,
            patch_size: 16,
            hidden_size: 768,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            intermediate_size: 3072,
            layer_norm_eps: 1e-5,
            hidden_act: VisionActivation::QuickGelu,
            num_channels: 3,
        }
    }

    /// A small tower with ViT-B/16's input geometry, for tests and untrained checkpoints.
    pub fn tiny() -> Self {
        Self {
            hidden_size: 64,
            num_hidden_layers: 2,
            num_attention_heads: 4,
            intermediate_size: 128,
            ..Self::vit_b16()
        }
    }

    /// Patches per image side.
    pub fn grid_size(&self) -> usize {
        self.image_size / self.patch_size
    }

    /// Tokens per image: one per patch plus the CLS token.
    pub fn num_positions(&self) -> usize {
        self.grid_size() * self.grid_size() + 1
    }

    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }

    /// Every parameter the tower reads (the 768 -> 512 `visual_projection` of CLIPModel is not part
    /// of it: ViT-B/16 has 85,799,424 here, 86,192,640 with the projection).
    pub fn num_parameters(&self) -> usize {
        expected_tensors(self)
            .iter()
            .map(|(_, shape)| shape.iter().product::<usize>())
            .sum()
    }

    /// Refuses sizes the tower cannot be built with.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("image_size", self.image_size),
            ("patch_size", self.patch_size),
            ("hidden_size", self.hidden_size),
            ("num_hidden_layers", self.num_hidden_layers),
            ("num_attention_heads", self.num_attention_heads),
            ("intermediate_size", self.intermediate_size),
            ("num_channels", self.num_channels),
        ];
        if let Some((name, _)) = positive.iter().find(|(_, v)| *v == 0) {
            candle_core::bail!("vision config: {name} must be positive");
        }
        if !self.image_size.is_multiple_of(self.patch_size) {
            candle_core::bail!(
                "vision config: image_size {} is not a multiple of patch_size {}",
                self.image_size,
                self.patch_size
            );
        }
        if !self.hidden_size.is_multiple_of(self.num_attention_heads) {
            candle_core::bail!(
                "vision config: hidden_size {} is not a multiple of num_attention_heads {}",
                self.hidden_size,
                self.num_attention_heads
            );
        }
        if !(self.layer_norm_eps.is_finite() && self.layer_norm_eps > 0.0) {
            candle_core::bail!(
                "vision config: layer_norm_eps {} must be positive",
                self.layer_norm_eps
            );
        }
        Ok(())
    }
}

/// Every tensor [`VisionEncoder::new`] reads, full names from the file's root (`vision_model.*`) and
/// shapes, in the order Hugging Face writes them.
pub fn expected_tensors(cfg: &VisionConfig) -> Vec<(String, Vec<usize>)> {
    let h = cfg.hidden_size;
    let i = cfg.intermediate_size;
    let p = cfg.patch_size;
    let mut out: Vec<(String, Vec<usize>)> = Vec::new();
    let mut push =
        |name: String, shape: Vec<usize>| out.push((format!("{VISION_PREFIX}.{name}"), shape));
    push("embeddings.class_embedding".into(), vec![h]);
    push(
        "embeddings.patch_embedding.weight".into(),
        vec![h, cfg.num_channels, p, p],
    );
    push(
        "embeddings.position_embedding.weight".into(),
        vec![cfg.num_positions(), h],
    );
    push("pre_layrnorm.weight".into(), vec![h]);
    push("pre_layrnorm.bias".into(), vec![h]);
    for l in 0..cfg.num_hidden_layers {
        let layer = format!("encoder.layers.{l}");
        for proj in ["k_proj", "v_proj", "q_proj", "out_proj"] {
            push(format!("{layer}.self_attn.{proj}.weight"), vec![h, h]);
            push(format!("{layer}.self_attn.{proj}.bias"), vec![h]);
        }
        push(format!("{layer}.layer_norm1.weight"), vec![h]);
        push(format!("{layer}.layer_norm1.bias"), vec![h]);
        push(format!("{layer}.mlp.fc1.weight"), vec![i, h]);
        push(format!("{layer}.mlp.fc1.bias"), vec![i]);
        push(format!("{layer}.mlp.fc2.weight"), vec![h, i]);
        push(format!("{layer}.mlp.fc2.bias"), vec![h]);
        push(format!("{layer}.layer_norm2.weight"), vec![h]);
        push(format!("{layer}.layer_norm2.bias"), vec![h]);
    }
    push("post_layernorm.weight".into(), vec![h]);
    push("post_layernorm.bias".into(), vec![h]);
    out
}

/// The dtype attention and other sensitive reductions compute in.
fn compute_dtype(dtype: DType) -> DType {
    match dtype {
        DType::BF16 | DType::F16 => DType::F32,
        d => d,
    }
}

/// LayerNorm over the last dimension. candle's fused kernel has no backward pass, so a graph that
/// tracks gradients (training) takes `train_kernels`', which has one.
fn layer_norm(ln: &LayerNormParams, xs: &Tensor) -> Result<Tensor> {
    if xs.track_op() || ln.weight.track_op() {
        train_kernels::layer_norm(xs, &ln.weight, &ln.bias, ln.eps)
    } else {
        candle_nn::ops::layer_norm(xs, &ln.weight, &ln.bias, ln.eps)
    }
}

#[derive(Clone, Debug)]
struct LayerNormParams {
    weight: Tensor,
    bias: Tensor,
    eps: f32,
}

impl LayerNormParams {
    fn new(vb: VarBuilder, size: usize, eps: f64) -> Result<Self> {
        Ok(Self {
            weight: vb.get(size, "weight")?,
            bias: vb.get(size, "bias")?,
            eps: eps as f32,
        })
    }
}

fn linear(vb: VarBuilder, in_dim: usize, out_dim: usize) -> Result<Linear> {
    Ok(Linear::new(
        vb.get((out_dim, in_dim), "weight")?,
        Some(vb.get(out_dim, "bias")?),
    ))
}

#[derive(Clone, Debug)]
struct Attention {
    /// q, k and v stacked: `[3 hidden, hidden]`, q rows pre-scaled by `head_dim^-0.5`.
    qkv: Linear,
    out_proj: Linear,
    num_heads: usize,
    head_dim: usize,
}

impl Attention {
    fn new(vb: VarBuilder, cfg: &VisionConfig) -> Result<Self> {
        let h = cfg.hidden_size;
        let q = linear(vb.pp("q_proj"), h, h)?;
        let k = linear(vb.pp("k_proj"), h, h)?;
        let v = linear(vb.pp("v_proj"), h, h)?;
        let scale = (cfg.head_dim() as f64).powf(-0.5);
        let bias = |l: &Linear| {
            l.bias()
                .cloned()
                .ok_or_else(|| candle_core::Error::Msg("no bias".into()))
        };
        let weight = Tensor::cat(
            &[
                (q.weight() * scale)?,
                k.weight().clone(),
                v.weight().clone(),
            ],
            0,
        )?;
        let b = Tensor::cat(&[(bias(&q)? * scale)?, bias(&k)?, bias(&v)?], 0)?;
        Ok(Self {
            qkv: Linear::new(weight, Some(b)),
            out_proj: linear(vb.pp("out_proj"), h, h)?,
            num_heads: cfg.num_attention_heads,
            head_dim: cfg.head_dim(),
        })
    }

    /// `xs`: `[n * seq, hidden]`. Returns `[n * seq, hidden]`, or with `cls_only` the CLS query
    /// rows alone, `[n, hidden]`.
    fn forward(&self, xs: &Tensor, n: usize, seq: usize, cls_only: bool) -> Result<Tensor> {
        let dtype = xs.dtype();
        let (heads, d) = (self.num_heads, self.head_dim);
        // [n*seq, 3h] -> [3, n, heads, seq, d]: one copy gives q, k and v each contiguous.
        let qkv = self
            .qkv
            .forward(xs)?
            .reshape((n, seq, 3, heads, d))?
            .permute((2, 0, 3, 1, 4))?
            .to_dtype(compute_dtype(dtype))?
            .contiguous()?;
        let q = qkv.i(0)?;
        let (q, q_rows) = if cls_only {
            (q.narrow(2, 0, 1)?, 1)
        } else {
            (q, seq)
        };
        let q = q.reshape((n * heads, q_rows, d))?;
        let k = qkv.i(1)?.reshape((n * heads, seq, d))?;
        let v = qkv.i(2)?.reshape((n * heads, seq, d))?;
        // k^T as the right operand: a strided view the matmul reads directly.
        let scores = q.matmul(&k.t()?)?;
        let probs = if scores.track_op() {
            train_kernels::softmax_last_dim(&scores)?
        } else {
            candle_nn::ops::softmax_last_dim(&scores)?
        };
        let ctx = probs
            .matmul(&v)?
            .reshape((n, heads, q_rows, d))?
            .transpose(1, 2)?
            .to_dtype(dtype)?
            .reshape((n * q_rows, heads * d))?;
        self.out_proj.forward(&ctx)
    }
}

#[derive(Clone, Debug)]
struct EncoderLayer {
    layer_norm1: LayerNormParams,
    attn: Attention,
    layer_norm2: LayerNormParams,
    fc1: Linear,
    fc2: Linear,
    act: VisionActivation,
}

impl EncoderLayer {
    fn new(vb: VarBuilder, cfg: &VisionConfig) -> Result<Self> {
        let (h, i) = (cfg.hidden_size, cfg.intermediate_size);
        Ok(Self {
            layer_norm1: LayerNormParams::new(vb.pp("layer_norm1"), h, cfg.layer_norm_eps)?,
            attn: Attention::new(vb.pp("self_attn"), cfg)?,
            layer_norm2: LayerNormParams::new(vb.pp("layer_norm2"), h, cfg.layer_norm_eps)?,
            fc1: linear(vb.pp("mlp.fc1"), h, i)?,
            fc2: linear(vb.pp("mlp.fc2"), i, h)?,
            act: cfg.hidden_act,
        })
    }

    /// `cls_only`: compute only what the CLS token's output needs (the last layer, whose other
    /// tokens are not pooled): keys and values of every token, the rest for the CLS row.
    fn forward(&self, xs: &Tensor, n: usize, seq: usize, cls_only: bool) -> Result<Tensor> {
        let attn = self
            .attn
            .forward(&layer_norm(&self.layer_norm1, xs)?, n, seq, cls_only)?;
        let residual = if cls_only {
            xs.reshape((n, seq, xs.dim(1)?))?
                .i((.., 0, ..))?
                .contiguous()?
        } else {
            xs.clone()
        };
        let xs = (attn + residual)?;
        let hidden = self.fc1.forward(&layer_norm(&self.layer_norm2, &xs)?)?;
        let hidden = match self.act {
            VisionActivation::QuickGelu if hidden.track_op() => train_kernels::quick_gelu(&hidden)?,
            VisionActivation::QuickGelu => {
                (&hidden * candle_nn::ops::sigmoid(&(&hidden * 1.702)?)?)?
            }
            VisionActivation::Gelu => hidden.gelu_erf()?,
        };
        self.fc2.forward(&hidden)? + xs
    }
}

/// The CLIP vision tower; see the module docs.
#[derive(Clone, Debug)]
pub struct VisionEncoder {
    cfg: VisionConfig,
    /// Patch embedding as a matrix: `[hidden, channels * patch * patch]`.
    patch_weight: Tensor,
    /// `class_embedding + position_embedding[0]`: `[1, hidden]`.
    cls_token: Tensor,
    /// `position_embedding[1..]`: `[patches, hidden]`.
    patch_positions: Tensor,
    pre_layrnorm: LayerNormParams,
    layers: Vec<EncoderLayer>,
    post_layernorm: LayerNormParams,
}

impl VisionEncoder {
    /// `vb` is the root of a Hugging Face CLIP file; the tower is read from `vision_model.*`
    /// ([`expected_tensors`]), in `vb`'s dtype and on its device.
    pub fn new(vb: VarBuilder, cfg: &VisionConfig) -> Result<Self> {
        cfg.validate()?;
        let vb = vb.pp(VISION_PREFIX);
        let (h, c, p) = (cfg.hidden_size, cfg.num_channels, cfg.patch_size);
        let emb = vb.pp("embeddings");
        let class_embedding = emb.get(h, "class_embedding")?;
        let patch_weight = emb
            .get((h, c, p, p), "patch_embedding.weight")?
            .reshape((h, c * p * p))?;
        let positions = emb.get((cfg.num_positions(), h), "position_embedding.weight")?;
        let cls_token = (class_embedding.unsqueeze(0)? + positions.narrow(0, 0, 1)?)?;
        let patch_positions = positions.narrow(0, 1, cfg.num_positions() - 1)?;
        let layers = (0..cfg.num_hidden_layers)
            .map(|l| EncoderLayer::new(vb.pp(format!("encoder.layers.{l}")), cfg))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            cfg: cfg.clone(),
            patch_weight,
            cls_token,
            patch_positions,
            pre_layrnorm: LayerNormParams::new(vb.pp("pre_layrnorm"), h, cfg.layer_norm_eps)?,
            layers,
            post_layernorm: LayerNormParams::new(vb.pp("post_layernorm"), h, cfg.layer_norm_eps)?,
        })
    }

    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// The dtype of the weights, and of [`forward`](Self::forward)'s output.
    pub fn dtype(&self) -> DType {
        self.patch_weight.dtype()
    }

    /// `pixels`: `[N, channels, image_size, image_size]`, preprocessed (any float dtype; converted to
    /// the weights' dtype). Returns the pooled CLS embeddings `[N, hidden]` in the weights' dtype.
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let cfg = &self.cfg;
        let (n, c, height, width) = pixels.dims4()?;
        if c != cfg.num_channels || height != cfg.image_size || width != cfg.image_size {
            candle_core::bail!(
                "vision encoder: pixels {:?}, expected [N, {}, {}, {}]",
                pixels.dims(),
                cfg.num_channels,
                cfg.image_size,
                cfg.image_size
            );
        }
        let (p, g, h) = (cfg.patch_size, cfg.grid_size(), cfg.hidden_size);
        let seq = cfg.num_positions();
        // Unfold into [n * patches, c*p*p] rows in (channel, row, column) order, the order of the
        // convolution kernel's flattened weights.
        let patches = pixels
            .to_dtype(self.dtype())?
            .reshape((n, c, g, p, g, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((n * g * g, c * p * p))?;
        let patch_embeds = patches
            .matmul(&self.patch_weight.t()?)?
            .reshape((n, g * g, h))?
            .broadcast_add(&self.patch_positions)?;
        let cls = self.cls_token.unsqueeze(0)?.broadcast_as((n, 1, h))?;
        let tokens = Tensor::cat(&[&cls, &patch_embeds], 1)?.reshape((n * seq, h))?;
        let mut xs = layer_norm(&self.pre_layrnorm, &tokens)?;
        let last = self.layers.len() - 1;
        for (l, layer) in self.layers.iter().enumerate() {
            // Only the CLS token is pooled: the last layer computes its row alone.
            xs = layer.forward(&xs, n, seq, l == last)?;
        }
        layer_norm(&self.post_layernorm, &xs)
    }
}
