"""PyTorch reference of the whole policy (policy-model's DiffusionPolicy): CLIP vision tower ->
global conditioning with the normalised state -> DDIM over the ConditionalUnet1D -> de-normalised
action chunk. Writes the default station's untrained checkpoint and the fixtures of
shared/policy-model/tests/policy_*.rs:

    python3 tools/reference/policy_reference.py

Needs torch, transformers, diffusers, safetensors and numpy
(pip install torch transformers diffusers safetensors numpy); the outputs are committed, CI does
not run this.

Outputs:
- configs/policies/tiny-untrained/: config.json (PolicyConfig::tiny() named "tiny-untrained"),
  model.safetensors (torch-initialised, f32, keys vision_model.* / unet.*), normalization.json
  (plausible ranges of the station's 25 dims: translation +-0.15 m, 6D rotation +-1, hand joints
  0..1.6 rad).
- tools/reference/fixtures/policy/tiny_io.safetensors: inputs and outputs of the whole pipeline on
  that checkpoint: frames (uint8 [Ho*cams, 3, S, S], step-major; the model input is
  pixels = (frames / 255 - mean) / std in f32), state (raw [Ho, 25]), noise [1, Ha, 25],
  embeddings [Ho, cams, D], global_cond [1, G], actions (de-normalised [Ha, 25]).
- tools/reference/fixtures/policy/proj/: a second, very small checkpoint with a state projection
  (Linear(25, 8)), its vision tower in a separate Hugging Face style CLIP file (`clip.safetensors`,
  with text-tower tensors the policy must ignore), and proj_io.safetensors.

Normalisation, the definition the Rust code matches (Diffusion Policy's
SingleFieldLinearNormalizer): y = x * scale + offset with scale = 2 / (max - min) and
offset = -1 - scale * min; a dimension with max - min < 1e-4 gets scale 1 and offset -min.
"""
import copy
import json
import sys
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file
from torch import nn
from transformers import CLIPVisionConfig, CLIPVisionModel

sys.path.insert(0, str(Path(__file__).resolve().parent))
from unet_reference import ConditionalUnet1D, UnetConfig, make_ddim, randomise  # noqa: E402

MEAN = [0.48145466, 0.4578275, 0.40821073]
STD = [0.26862954, 0.26130258, 0.27577711]
RANGE_EPS = 1e-4
CAMERAS = ["wrist_top", "wrist_bottom", "overhead"]
DIFFUSION = dict(
    num_train_timesteps=100,
    beta_schedule="squaredcos_cap_v2",
    clip_sample=True,
    clip_sample_range=1.0,
    prediction_type="epsilon",
    num_inference_steps=16,
    set_alpha_to_one=True,
    timestep_spacing="leading",
)
# policy_model::VisionConfig::tiny() and UnetConfig::tiny()
TINY_VISION = dict(
    image_size=224, patch_size=16, hidden_size=64, num_hidden_layers=2, num_attention_heads=4,
    intermediate_size=128, layer_norm_eps=1e-5, hidden_act="quick_gelu", num_channels=3,
)
TINY_UNET = dict(down_dims=[32, 64], kernel_size=5, n_groups=8, diffusion_step_embed_dim=128)
# The projection case: as small as the structure allows.
PROJ_VISION = dict(
    image_size=32, patch_size=16, hidden_size=16, num_hidden_layers=1, num_attention_heads=2,
    intermediate_size=32, layer_norm_eps=1e-5, hidden_act="quick_gelu", num_channels=3,
)
PROJ_UNET = dict(down_dims=[16, 32], kernel_size=5, n_groups=8, diffusion_step_embed_dim=32)


def station_ranges() -> dict:
    lo = [-0.15] * 3 + [-1.0] * 6 + [0.0] * 16
    hi = [0.15] * 3 + [1.0] * 6 + [1.6] * 16
    return {"min": lo, "max": hi}


def affine(mm: dict):
    lo = torch.tensor(mm["min"], dtype=torch.float32)
    hi = torch.tensor(mm["max"], dtype=torch.float32)
    rng = hi - lo
    zero = rng < RANGE_EPS
    scale = torch.where(zero, torch.ones_like(rng), 2.0 / torch.where(zero, torch.ones_like(rng), rng))
    offset = torch.where(zero, -lo, -1.0 - scale * lo)
    return scale, offset


class Policy(nn.Module):
    def __init__(self, cfg: dict):
        super().__init__()
        self.cfg = cfg
        self.vision = CLIPVisionModel(CLIPVisionConfig(**cfg["vision"])).eval()
        d = cfg["vision"]["hidden_size"]
        proj = cfg["state_projection"]
        feat = proj if proj is not None else cfg["state_dim"]
        self.gdim = cfg["obs_horizon"] * (len(cfg["cameras"]) * d + feat)
        self.unet = ConditionalUnet1D(UnetConfig(**cfg["unet"]), cfg["action_dim"], self.gdim).eval()
        self.state_proj = nn.Linear(cfg["state_dim"], proj) if proj is not None else None

    def state_dict_rust(self) -> dict:
        """Key names as the Rust checkpoint holds them (transformers 5's CLIPVisionModel drops the
        `vision_model.` prefix that CLIPModel files have)."""
        out = {f"vision_model.{k}": v for k, v in self.vision.state_dict().items()}
        out.update({f"unet.{k}": v for k, v in self.unet.state_dict().items()})
        if self.state_proj is not None:
            out.update({f"state_proj.{k}": v for k, v in self.state_proj.state_dict().items()})
        return {k: v.detach().contiguous() for k, v in out.items()}

    @torch.no_grad()
    def run(self, pixels, state, noise, norm):
        cfg = self.cfg
        ho, ncam, d = cfg["obs_horizon"], len(cfg["cameras"]), cfg["vision"]["hidden_size"]
        emb = self.vision(pixel_values=pixels).pooler_output.reshape(ho, ncam, d)
        s_scale, s_off = affine(norm["state"])
        feats = state * s_scale + s_off
        if self.state_proj is not None:
            feats = self.state_proj(feats)
        gc = torch.cat([emb.reshape(ho, ncam * d), feats], dim=1).reshape(1, -1)
        ddim = make_ddim()
        assert len(ddim.timesteps) == cfg["diffusion"]["num_inference_steps"]
        x = noise
        for t in ddim.timesteps:
            eps = self.unet(x, t.reshape(1), gc)
            x = ddim.step(eps, t, x).prev_sample
        a_scale, a_off = affine(norm["action"])
        actions = (x[0] - a_off) / a_scale
        return emb, gc, actions


def perturb_layer_norms(model: nn.Module, gen: torch.Generator) -> None:
    """transformers' init leaves LayerNorm at 1/0: perturb so a swapped tensor shows."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.LayerNorm):
                m.weight.copy_(1 + 0.2 * torch.randn(m.weight.shape, generator=gen))
                m.bias.copy_(0.2 * torch.randn(m.bias.shape, generator=gen))


def config(name, vision, unet, state_projection=None, action_horizon=48, vision_weights=None):
    cfg = dict(
        name=name, vision=vision, unet=unet, diffusion=DIFFUSION, cameras=CAMERAS, obs_horizon=2,
        action_horizon=action_horizon, action_dim=25, state_dim=25,
        state_projection=state_projection, image=dict(out_size=vision["image_size"], mean=MEAN, std=STD),
        vision_weights=vision_weights,
    )
    return copy.deepcopy(cfg)


def inputs(cfg: dict, seed: int):
    """Smooth uint8 frames (small in git), a state inside the ranges."""
    g = torch.Generator().manual_seed(seed)
    n = cfg["obs_horizon"] * len(cfg["cameras"])
    s = cfg["vision"]["image_size"]
    yy, xx = torch.meshgrid(torch.arange(s), torch.arange(s), indexing="ij")
    frames = torch.empty(n, 3, s, s, dtype=torch.uint8)
    for i in range(n):
        for c in range(3):
            f = 127 + 100 * torch.sin(xx * (0.05 + 0.01 * i) + yy * 0.03 * (c + 1) + i)
            frames[i, c] = f.clamp(0, 255).to(torch.uint8)
    mean = torch.tensor(MEAN).reshape(1, 3, 1, 1)
    std = torch.tensor(STD).reshape(1, 3, 1, 1)
    pixels = (frames.float() / 255.0 - mean) / std
    r = station_ranges()
    lo, hi = torch.tensor(r["min"]), torch.tensor(r["max"])
    state = lo + (hi - lo) * torch.rand(cfg["obs_horizon"], 25, generator=g)
    noise = torch.randn(1, cfg["action_horizon"], 25, generator=g)
    return frames, pixels, state, noise


def write_checkpoint(dir_: Path, cfg: dict, policy: Policy, norm: dict, vision_file=None):
    dir_.mkdir(parents=True, exist_ok=True)
    (dir_ / "config.json").write_text(json.dumps(cfg, indent=2) + "\n")
    (dir_ / "normalization.json").write_text(json.dumps(norm, indent=2) + "\n")
    weights = policy.state_dict_rust()
    if vision_file is not None:
        vision = {k: v for k, v in weights.items() if k.startswith("vision_model.")}
        weights = {k: v for k, v in weights.items() if not k.startswith("vision_model.")}
        # What else a full CLIPModel file holds; the policy ignores it.
        vision["text_model.embeddings.token_embedding.weight"] = torch.zeros(10, 8)
        vision["logit_scale"] = torch.tensor(2.6592)
        save_file(vision, str(dir_ / vision_file))
    save_file(weights, str(dir_ / "model.safetensors"))
    return sum(v.numel() for v in policy.state_dict_rust().values())


def case(cfg: dict, ckpt_dir: Path, io_path: Path, seed: int, vision_file=None):
    torch.manual_seed(seed)
    policy = Policy(cfg)
    gen = torch.Generator().manual_seed(seed + 1)
    perturb_layer_norms(policy.vision, gen)
    randomise(policy.unet, seed + 2)
    norm = {"state": station_ranges(), "action": station_ranges()}
    n_params = write_checkpoint(ckpt_dir, cfg, policy, norm, vision_file)
    frames, pixels, state, noise = inputs(cfg, seed + 3)
    emb, gc, actions = policy.run(pixels, state, noise, norm)
    save_file({
        "frames": frames, "state": state, "noise": noise,
        "embeddings": emb.contiguous(), "global_cond": gc.contiguous(), "actions": actions.contiguous(),
    }, str(io_path))
    print(f"{ckpt_dir}: {n_params} parameters; actions {tuple(actions.shape)} "
          f"in [{actions.min():.3f}, {actions.max():.3f}]")


def main() -> None:
    root = Path(__file__).resolve().parents[2]
    fixtures = root / "tools/reference/fixtures/policy"
    fixtures.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    case(config("tiny-untrained", TINY_VISION, TINY_UNET), root / "configs/policies/tiny-untrained",
         fixtures / "tiny_io.safetensors", seed=100)
    case(config("proj-test", PROJ_VISION, PROJ_UNET, state_projection=8, action_horizon=16,
                vision_weights="clip.safetensors"),
         fixtures / "proj", fixtures / "proj_io.safetensors", seed=200, vision_file="clip.safetensors")


if __name__ == "__main__":
    main()
