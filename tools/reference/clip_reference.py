"""Writes the fixtures of policy-model's CLIP vision encoder and image preprocessing
(shared/policy-model/tests/vision_*.rs, preprocess_*.rs):

    python3 tools/reference/clip_reference.py tools/reference/fixtures/clip

Needs torch, transformers, safetensors and numpy (pip install torch transformers safetensors numpy);
the outputs are committed, CI does not run this.

Outputs:
- weights.safetensors: a tiny random CLIP vision tower (policy_model::VisionConfig::tiny()), f32,
  keys `vision_model.*` exactly as transformers' CLIPModel names them (and openai/clip-vit-base-patch16
  stores them). Note: transformers 5's CLIPVisionModel.state_dict() / save_pretrained() writes the
  same names WITHOUT the `vision_model.` prefix; the prefix is added here and the key set checked
  against CLIPModel's.
- frames.safetensors: uint8 HWC RGB frames.
- preprocessed.safetensors: what each frame becomes for a given output size (CHW f32).
- embeddings.safetensors: pooled output (post_layernorm of the CLS token) of CLIPVisionModel for the
  batch [a_224x224@224, b_224x224@224, small_160x120@224] of preprocessed.safetensors, with hidden_act
  quick_gelu (the config's) and with gelu.
- gradients.safetensors: d/dparameter of sum(pooled_quick_gelu * loss_weight), every parameter by
  its weights.safetensors name.

Preprocessing, the definition the Rust code matches:
1. x = frame / 255 as float32, CHW;
2. resize so the shorter side is `size`; the longer side becomes int(size * long / short) (truncated,
   as torchvision's Resize(int) does); with torch.nn.functional.interpolate(mode="bilinear",
   align_corners=False, antialias=True) (torchvision's tensor default: a triangle filter widened by the
   scale when shrinking, plain bilinear when enlarging); a frame whose size does not change is not
   resampled;
3. centre crop size x size, offsets int(round((resized - size) / 2)) (Python's round: ties to even,
   as torchvision's center_crop);
4. (x - mean) / std per channel, CLIP's mean and std.
"""
import sys
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from transformers import CLIPConfig, CLIPModel, CLIPVisionConfig, CLIPVisionModel

MEAN = [0.48145466, 0.4578275, 0.40821073]
STD = [0.26862954, 0.26130258, 0.27577711]

# policy_model::VisionConfig::tiny()
TINY = dict(
    image_size=224,
    patch_size=16,
    hidden_size=64,
    num_hidden_layers=2,
    num_attention_heads=4,
    intermediate_size=128,
    layer_norm_eps=1e-5,
    hidden_act="quick_gelu",
    num_channels=3,
)


def preprocess(frame: np.ndarray, size: int) -> torch.Tensor:
    """HWC uint8 RGB -> CHW float32, the definition in the module docstring."""
    h, w, _ = frame.shape
    x = torch.from_numpy(frame).permute(2, 0, 1).to(torch.float32) / 255.0
    if w <= h:
        rw, rh = size, int(size * h / w)
    else:
        rw, rh = int(size * w / h), size
    if (rh, rw) != (h, w):
        x = F.interpolate(x[None], size=(rh, rw), mode="bilinear", align_corners=False, antialias=True)[0]
    top = int(round((rh - size) / 2.0))
    left = int(round((rw - size) / 2.0))
    x = x[:, top : top + size, left : left + size]
    mean = torch.tensor(MEAN).view(3, 1, 1)
    std = torch.tensor(STD).view(3, 1, 1)
    return ((x - mean) / std).contiguous()


def frames(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Smooth gradients, hard edges and noise, so both interpolation and the encoder see structure."""

    def pattern(h: int, w: int, phase: float) -> np.ndarray:
        y, x = np.mgrid[0:h, 0:w].astype(np.float64)
        img = np.zeros((h, w, 3))
        img[..., 0] = 127 + 120 * np.sin(x / (7 + phase) + phase)
        img[..., 1] = 255 * y / (h - 1)
        img[..., 2] = np.where(((x + 3 * phase) // 9 + y // 11) % 2 == 0, 210, 40)
        img += rng.normal(0, 25, size=img.shape)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8)

    small = pattern(120, 160, 2.0)
    return {
        "a_224x224": pattern(224, 224, 0.0),
        "b_224x224": pattern(224, 224, 1.0),
        "small_160x120": small,
        "portrait_120x160": np.ascontiguousarray(small.transpose(1, 0, 2)),
    }


def randomise(model: CLIPVisionModel, gen: torch.Generator) -> None:
    """transformers' init leaves LayerNorm at 1/0 and biases at 0: perturb them so a swapped or
    missed tensor changes the output."""
    with torch.no_grad():
        for name, p in model.named_parameters():
            noise = torch.randn(p.shape, generator=gen)
            if "layer_norm" in name or "layrnorm" in name:
                p.copy_((1.0 if name.endswith("weight") else 0.0) + 0.2 * noise)
            elif name.endswith("bias"):
                p.copy_(0.05 * noise)


def main(out_dir: str) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(1)
    rng = np.random.default_rng(2)

    model = CLIPVisionModel(CLIPVisionConfig(**TINY)).eval()
    randomise(model, gen)
    state = {f"vision_model.{k}": v.contiguous() for k, v in model.state_dict().items()}
    text = dict(hidden_size=32, intermediate_size=64, num_hidden_layers=1, num_attention_heads=2)
    full = CLIPModel(CLIPConfig(vision_config=TINY, text_config=text))
    expected = {k: tuple(v.shape) for k, v in full.state_dict().items() if k.startswith("vision_model.")}
    got = {k: tuple(v.shape) for k, v in state.items()}
    assert got == expected, (sorted(set(got) ^ set(expected)), "key layout differs from CLIPModel")
    save_file(state, out / "weights.safetensors")

    imgs = frames(rng)
    save_file({k: torch.from_numpy(v) for k, v in imgs.items()}, out / "frames.safetensors")

    pre = {
        "a_224x224@224": preprocess(imgs["a_224x224"], 224),
        "b_224x224@224": preprocess(imgs["b_224x224"], 224),
        "small_160x120@224": preprocess(imgs["small_160x120"], 224),
        "small_160x120@64": preprocess(imgs["small_160x120"], 64),
        "portrait_120x160@64": preprocess(imgs["portrait_120x160"], 64),
    }
    save_file(pre, out / "preprocessed.safetensors")

    pixels = torch.stack([pre["a_224x224@224"], pre["b_224x224@224"], pre["small_160x120@224"]])
    with torch.no_grad():
        pooled = model(pixel_values=pixels).pooler_output
        gelu = CLIPVisionModel(CLIPVisionConfig(**{**TINY, "hidden_act": "gelu"})).eval()
        gelu.load_state_dict(model.state_dict())
        pooled_gelu = gelu(pixel_values=pixels).pooler_output
    save_file(
        {"pooled_quick_gelu": pooled.contiguous(), "pooled_gelu": pooled_gelu.contiguous()},
        out / "embeddings.safetensors",
    )
    # Gradients of a fixed linear function of the pooled output, for training through the encoder.
    weight = torch.randn(pooled.shape, generator=gen)
    model.zero_grad()
    (model(pixel_values=pixels).pooler_output * weight).sum().backward()
    grads = {f"vision_model.{k}": p.grad.contiguous() for k, p in model.named_parameters()}
    save_file({"loss_weight": weight, **grads}, out / "gradients.safetensors")
    n_params = sum(p.numel() for p in model.parameters())
    print(f"wrote {out}: {len(state)} tensors ({n_params} parameters), pooled {tuple(pooled.shape)}")


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
