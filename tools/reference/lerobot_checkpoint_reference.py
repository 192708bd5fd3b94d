"""A lerobot 0.4.4 `DiffusionPolicy` checkpoint and the action chunk lerobot computes with it, for
the checkpoint interop of policy-model (shared/policy-model/tests/lerobot_checkpoint.rs,
`policy-checkpoint import-lerobot` / `export-lerobot`).

    python3 tools/reference/lerobot_checkpoint_reference.py write tools/reference/fixtures/lerobot_checkpoint
    python3 tools/reference/lerobot_checkpoint_reference.py check EXPORTED_DIR [FIXTURE_DIR]

Needs what tools/reference/requirements-lerobot.txt pins (lerobot, transformers, diffusers, torch);
the outputs are committed, CI does not run this.

`write` builds lerobot's real `DiffusionPolicy` at a tiny size (2 cameras, 2 observation steps,
25-wide state and action, a two-level UNet, horizon 16, DDIM with 10 steps), its image encoder
replaced by a transformers `CLIPVisionModel` whose pooled output is the image feature (as
gradient_reference.py does; the replacement's parameters are `diffusion.rgb_encoder.clip.*`, so
the CLIP tower is `diffusion.rgb_encoder.clip.vision_model.*`), random weights with perturbed
norms, and MIN_MAX statistics for state and action that are not trivial (per-dimension ranges,
one exactly constant dimension in each, one state range below 1e-4). It saves the policy with
lerobot's own `save_pretrained` and the pre/post-processors with theirs, into `checkpoint/`:

    config.json, model.safetensors                          DiffusionPolicy.save_pretrained
    policy_preprocessor.json, policy_preprocessor_step_3_normalizer_processor.safetensors
    policy_postprocessor.json, policy_postprocessor_step_0_unnormalizer_processor.safetensors
    clip_vision_config.json                                 the replacement's CLIPVisionConfig

It then loads that folder again with `DiffusionPolicy.from_pretrained(strict=True)` (the encoder
replaced the same way, by patching `DiffusionRgbEncoder` while lerobot builds the model) and the
processors with `PolicyProcessorPipeline.from_pretrained`, and runs lerobot's own inference path
on fixed inputs: the preprocessor (MIN_MAX normalisation of the state; images pass unchanged,
VISUAL is IDENTITY, they are already CLIP-normalised pixels), `DiffusionModel.generate_actions`
and `conditional_sample` with diffusers' `DDIMScheduler`, the postprocessor (unnormalisation).
The initial noise is injected deterministically: drawn from `torch.Generator().manual_seed(3)`
and passed as `noise=` to `generate_actions` / `conditional_sample`, which use it in place of
`torch.randn`; DDIM with eta 0 draws nothing else. `io.safetensors` holds:

    pixels [Ho * cameras, 3, S, S]   step-major (all cameras of the oldest step first)
    state  [Ho, 25]                  raw, oldest first
    noise  [1, horizon, 25]
    chunk  [horizon, 25]             conditional_sample, unnormalised: the whole chunk
    played [n_action_steps, 25]      generate_actions, unnormalised: rows n_obs_steps - 1 ..

`check DIR` loads a folder written by `policy-checkpoint export-lerobot` the same way (strict
loading: every tensor name must match lerobot's module) and prints the largest difference of its
chunk from the fixture's on the fixture's inputs.
"""
import json
import sys
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn
from transformers import CLIPVisionConfig, CLIPVisionModel

sys.path.insert(0, str(Path(__file__).resolve().parent))
from gradient_reference import perturb_norms  # noqa: E402

from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature  # noqa: E402
from lerobot.policies.diffusion import modeling_diffusion  # noqa: E402
from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig  # noqa: E402
from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy  # noqa: E402
from lerobot.policies.diffusion.processor_diffusion import make_diffusion_pre_post_processors  # noqa: E402
from lerobot.processor import PolicyProcessorPipeline  # noqa: E402
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action  # noqa: E402

VISION = dict(
    image_size=16, patch_size=8, hidden_size=8, num_hidden_layers=2, num_attention_heads=2,
    intermediate_size=16, layer_norm_eps=1e-5, hidden_act="quick_gelu", num_channels=3,
)
CAMERAS = ["wrist_top", "overhead"]
DIM = 25
N_OBS, HORIZON, N_ACTION_STEPS = 2, 16, 8
VISION_CONFIG_FILE = "clip_vision_config.json"


class ClipImageEncoder(nn.Module):
    """In place of lerobot's DiffusionRgbEncoder: one CLIP tower shared by every camera, its
    pooled output (post_layernorm of the CLS token) the image feature."""

    def __init__(self, clip: CLIPVisionModel):
        super().__init__()
        self.clip = clip
        self.feature_dim = clip.config.hidden_size

    def forward(self, x):
        return self.clip(pixel_values=x).pooler_output


class replaced_encoder:
    """While active, lerobot's DiffusionModel builds a ClipImageEncoder of `vision` where it
    would build its ResNet encoder."""

    def __init__(self, vision: CLIPVisionConfig):
        self.vision = vision

    def __enter__(self):
        self.saved = modeling_diffusion.DiffusionRgbEncoder
        modeling_diffusion.DiffusionRgbEncoder = lambda _cfg: ClipImageEncoder(CLIPVisionModel(self.vision))

    def __exit__(self, *exc):
        modeling_diffusion.DiffusionRgbEncoder = self.saved


def lerobot_config() -> DiffusionConfig:
    s = VISION["image_size"]
    inputs = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(DIM,))}
    for cam in CAMERAS:
        inputs[f"observation.images.{cam}"] = PolicyFeature(type=FeatureType.VISUAL, shape=(3, s, s))
    return DiffusionConfig(
        n_obs_steps=N_OBS, horizon=HORIZON, n_action_steps=N_ACTION_STEPS,
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(DIM,))},
        normalization_mapping={
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": NormalizationMode.MIN_MAX,
            "ACTION": NormalizationMode.MIN_MAX,
        },
        down_dims=(16, 32), kernel_size=3, n_groups=8, diffusion_step_embed_dim=8,
        use_film_scale_modulation=True, noise_scheduler_type="DDIM", num_train_timesteps=100,
        beta_schedule="squaredcos_cap_v2", clip_sample=True, clip_sample_range=1.0,
        prediction_type="epsilon", num_inference_steps=10, device="cpu",
    )


def stats(g: torch.Generator) -> dict:
    def ranges(constant: int, small: int | None):
        lo = torch.rand(DIM, generator=g) * 2 - 1.5
        width = 0.1 + 2 * torch.rand(DIM, generator=g)
        lo[constant] = 0.3
        width[constant] = 0.0
        if small is not None:
            width[small] = 5e-5
        return {"min": lo, "max": lo + width}
    return {"observation.state": ranges(5, 11), "action": ranges(7, None)}


def inputs(st: dict) -> dict:
    g = torch.Generator().manual_seed(2)
    s = VISION["image_size"]
    lo, hi = st["observation.state"]["min"], st["observation.state"]["max"]
    # Inside the ranges (the constant dimension at its value), one row slightly outside.
    state = lo + (hi - lo) * (torch.rand(N_OBS, DIM, generator=g) * 1.1 - 0.05)
    state[:, 5] = lo[5]
    state[:, 11] = lo[11] + 2e-5
    pixels = torch.randn(N_OBS * len(CAMERAS), 3, s, s, generator=g)
    noise = torch.randn(1, HORIZON, DIM, generator=torch.Generator().manual_seed(3))
    return {"pixels": pixels, "state": state, "noise": noise}


def load(folder: Path):
    vision = CLIPVisionConfig.from_json_file(str(folder / VISION_CONFIG_FILE))
    with replaced_encoder(vision):
        policy = DiffusionPolicy.from_pretrained(str(folder), strict=True)
    policy.eval()
    pre = PolicyProcessorPipeline.from_pretrained(str(folder), config_filename="policy_preprocessor.json")
    post = PolicyProcessorPipeline.from_pretrained(
        str(folder), config_filename="policy_postprocessor.json",
        to_transition=policy_action_to_transition, to_output=transition_to_policy_action,
    )
    return policy, pre, post


@torch.no_grad()
def run(policy: DiffusionPolicy, pre, post, io: dict) -> dict:
    cfg = policy.config
    s = VISION["image_size"]
    pixels = io["pixels"].reshape(N_OBS, len(CAMERAS), 3, s, s)
    batch = {"observation.state": io["state"].unsqueeze(0)}
    for c, cam in enumerate(CAMERAS):
        batch[f"observation.images.{cam}"] = pixels[:, c].unsqueeze(0)
    batch = pre(batch)
    # As DiffusionPolicy.select_action stacks the cameras: [B, Ho, cameras, 3, S, S].
    batch["observation.images"] = torch.stack([batch[k] for k in cfg.image_features], dim=-4)
    played = post(policy.diffusion.generate_actions(batch, noise=io["noise"].clone()))
    gc = policy.diffusion._prepare_global_conditioning(batch)
    chunk = post(policy.diffusion.conditional_sample(1, global_cond=gc, noise=io["noise"].clone()))
    start = cfg.n_obs_steps - 1
    assert torch.equal(chunk[:, start:start + cfg.n_action_steps], played), "played rows"
    return {"chunk": chunk[0], "played": played[0]}


def write(out: Path) -> None:
    ckpt = out / "checkpoint"
    ckpt.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    torch.manual_seed(0)
    vision = CLIPVisionConfig(**VISION)
    cfg = lerobot_config()
    with replaced_encoder(vision):
        policy = DiffusionPolicy(cfg)
    perturb_norms(policy, torch.Generator().manual_seed(1))
    st = stats(torch.Generator().manual_seed(4))
    pre, post = make_diffusion_pre_post_processors(cfg, dataset_stats=st)
    policy.save_pretrained(str(ckpt))
    pre.save_pretrained(str(ckpt))
    post.save_pretrained(str(ckpt))
    vision.to_json_file(str(ckpt / VISION_CONFIG_FILE))

    policy, pre, post = load(ckpt)
    io = inputs(st)
    io.update(run(policy, pre, post, io))
    save_file({k: v.contiguous() for k, v in io.items()}, str(out / "io.safetensors"))
    total = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    print(f"{sum(p.numel() for p in policy.parameters())} parameters, {total} bytes in {out}")
    print("chunk rows 0, 1:", io["chunk"][:2, :4].tolist())


def check(folder: Path, fixture: Path) -> None:
    torch.set_num_threads(2)
    policy, pre, post = load(folder)
    want = load_file(str(fixture / "io.safetensors"))
    got = run(policy, pre, post, want)
    for k in ("chunk", "played"):
        d = (got[k] - want[k]).abs().max().item()
        print(f"{folder}: {k} max abs difference from the fixture {d:.3e}")


if __name__ == "__main__":
    here = Path(__file__).resolve().parent / "fixtures" / "lerobot_checkpoint"
    if len(sys.argv) >= 3 and sys.argv[1] == "write":
        write(Path(sys.argv[2]))
    elif len(sys.argv) >= 3 and sys.argv[1] == "check":
        check(Path(sys.argv[2]), Path(sys.argv[3]) if len(sys.argv) > 3 else here)
    else:
        sys.exit(__doc__)
