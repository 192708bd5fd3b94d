"""Training fixtures of policy-model (shared/policy-model/tests/training_*.rs), made with the peer
code itself: lerobot's `DiffusionConditionalUnet1d` and `DiffusionModel.compute_loss`, diffusers'
`DDPMScheduler.add_noise`, transformers' `CLIPVisionModel`, `torch.optim.AdamW`.

    python3 tools/reference/gradient_reference.py tools/reference/fixtures/training

Needs what tools/reference/requirements-lerobot.txt pins (lerobot, transformers, diffusers, torch);
the outputs are committed, CI does not run this.

Every case is one safetensors file (`<case>.safetensors`) and its sizes (`<case>.json`). Keys:
`param.<name>` the weights before training, `grad.<name>` d loss / d parameter, in the policy case
`adamw.<name>` the parameter after one AdamW step from `param` with `grad`, plus the case's inputs
and `loss`.
Parameter names are the peer modules' own: lerobot's UNet (`conv1`/`conv2`, `down_modules.i.2`),
under `diffusion.unet.` in the policy case as in a lerobot DiffusionPolicy checkpoint, and
transformers' CLIP tower under `vision_model.`.

- unet: the UNet alone, epsilon-prediction MSE of `DiffusionConditionalUnet1d` on actions noised
  by `DDPMScheduler.add_noise` at per-sample timesteps, given a random global conditioning.
- policy: the whole loss of lerobot's `DiffusionModel.compute_loss` with its image encoder replaced
  by a shared CLIP vision tower (pooled output): the global conditioning is lerobot's
  `[state, camera 0, camera 1]` per observation step (ours is `[camera 0, camera 1, state]`, so
  the FiLM projections' input columns differ by that permutation). compute_loss draws the noise
  and timesteps itself; they are drawn again from the same seed, stored, and checked by
  recomputing the loss from them. The AdamW step is the recipe's (lr 3e-4, weight decay 1e-6,
  betas (0.9, 0.999), eps 1e-8) over every parameter.
- adamw_probe: three AdamW steps on small tensors with given gradients (some near eps, some zero)
  and a large weight decay (0.1, lr 1e-2), so the decoupled decay, both bias corrections and eps
  each show in the result: `param`, `grad<k>`, `after<k>` for k = 1, 2, 3.
"""
import json
import sys
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn

from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d, DiffusionModel
from transformers import CLIPVisionConfig, CLIPVisionModel

sys.path.insert(0, str(Path(__file__).resolve().parent))
from unet_reference import DIFFUSION, lerobot_config, make_ddpm  # noqa: E402
RECIPE_ADAMW = dict(lr=3e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=1e-6)
PROBE_ADAMW = dict(lr=1e-2, betas=(0.9, 0.999), eps=1e-8, weight_decay=0.1)

# Small enough to commit; GroupNorm groups of two or more channels (with one channel per group a
# conv bias has no gradient at all). The final block of lerobot's UNet (as Diffusion Policy's)
# keeps 8 groups whatever n_groups says, hence 16 channels at the first level. The UNet case
# has mimic-one's kernel of 5, a down and an up level; the policy case one level and a kernel of
# 3, its size going to the FiLM projections of the 82-wide global conditioning.
UNET_CASE = dict(
    unet=dict(down_dims=[16, 16], kernel_size=5, n_groups=8, diffusion_step_embed_dim=8),
    action_dim=3, global_cond_dim=5, batch=3, horizon=8, timesteps=[3, 42, 97],
)
POLICY_CASE = dict(
    # Two layers: the last computes the CLS row alone in our encoder, the first every token.
    vision=dict(
        image_size=16, patch_size=8, hidden_size=8, num_hidden_layers=2, num_attention_heads=2,
        intermediate_size=16, layer_norm_eps=1e-5, hidden_act="quick_gelu", num_channels=3,
    ),
    unet=dict(down_dims=[16], kernel_size=3, n_groups=8, diffusion_step_embed_dim=4),
    cameras=["cam0", "cam1"], obs_horizon=2, action_horizon=8, action_dim=25, state_dim=25,
    batch=2,
)


def perturb_norms(model: nn.Module, gen: torch.Generator) -> None:
    """Default init leaves GroupNorm and LayerNorm at identity and CLIP's biases at zero: perturb
    them so that a swapped or missed tensor shows in the loss and its gradient."""
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (nn.GroupNorm, nn.LayerNorm)):
                m.weight.copy_(1 + 0.2 * torch.randn(m.weight.shape, generator=gen))
                m.bias.copy_(0.2 * torch.randn(m.bias.shape, generator=gen))
            elif isinstance(m, nn.Linear) and m.bias is not None and not m.bias.any():
                m.bias.copy_(0.05 * torch.randn(m.bias.shape, generator=gen))


def named(prefix: str, module: nn.Module) -> dict:
    return {f"{prefix}{k}": p for k, p in module.named_parameters()}


def adamw_step(params: dict) -> dict:
    opt = torch.optim.AdamW(list(params.values()), **RECIPE_ADAMW)
    opt.step()
    return {k: p.detach().clone() for k, p in params.items()}


def save_case(out: Path, name: str, meta: dict, params_before: dict, params: dict, loss, extra: dict,
              with_adamw: bool):
    tensors = {f"param.{k}": v for k, v in params_before.items()}
    tensors.update({f"grad.{k}": p.grad for k, p in params.items()})
    if with_adamw:
        after = adamw_step(params)
        tensors.update({f"adamw.{k}": v for k, v in after.items()})
        meta = {**meta, "adamw": RECIPE_ADAMW}
    tensors["loss"] = loss.detach().reshape(1)
    tensors.update(extra)
    tensors = {k: v.detach().contiguous() for k, v in tensors.items()}
    save_file(tensors, str(out / f"{name}.safetensors"))
    meta = {**meta, "parameters": sum(v.numel() for v in params_before.values())}
    (out / f"{name}.json").write_text(json.dumps(meta, indent=1) + "\n")
    size = (out / f"{name}.safetensors").stat().st_size
    print(f"{name}: loss {loss.item():.6f}, {meta['parameters']} parameters, {size} bytes")


def unet_case(out: Path) -> None:
    c = UNET_CASE
    torch.manual_seed(0)
    cfg = lerobot_config(c["unet"], c["action_dim"], 1, c["horizon"], 1)
    unet = DiffusionConditionalUnet1d(cfg, global_cond_dim=c["global_cond_dim"])
    perturb_norms(unet, torch.Generator().manual_seed(1))
    g = torch.Generator().manual_seed(2)
    actions = torch.rand(c["batch"], c["horizon"], c["action_dim"], generator=g) * 2 - 1
    noise = torch.randn(actions.shape, generator=g)
    global_cond = torch.randn(c["batch"], c["global_cond_dim"], generator=g)
    timesteps = torch.tensor(c["timesteps"], dtype=torch.long)
    params = named("", unet)
    before = {k: p.detach().clone() for k, p in params.items()}
    noisy = make_ddpm().add_noise(actions, noise, timesteps)
    loss = F.mse_loss(unet(noisy, timesteps, global_cond=global_cond), noise)
    loss.backward()
    extra = dict(actions=actions, noise=noise, global_cond=global_cond, timesteps=timesteps,
                 noisy=noisy)
    save_case(out, "unet", c, before, params, loss, extra, with_adamw=False)


class ClipImageEncoder(nn.Module):
    """In place of lerobot's DiffusionRgbEncoder: one CLIP tower shared by every camera, its
    pooled output (post_layernorm of the CLS token) the image feature."""

    def __init__(self, clip: CLIPVisionModel):
        super().__init__()
        self.clip = clip

    def forward(self, x):
        return self.clip(pixel_values=x).pooler_output


def policy_case(out: Path) -> None:
    c = POLICY_CASE
    b, ho, ncam = c["batch"], c["obs_horizon"], len(c["cameras"])
    s, d = c["vision"]["image_size"], c["vision"]["hidden_size"]
    torch.manual_seed(10)
    cfg = lerobot_config(c["unet"], c["action_dim"], c["state_dim"], c["action_horizon"], ho,
                         cameras=c["cameras"], image_shape=(3, s, s))
    model = DiffusionModel(cfg)
    clip = CLIPVisionModel(CLIPVisionConfig(**c["vision"]))
    model.rgb_encoder = ClipImageEncoder(clip)
    model.unet = DiffusionConditionalUnet1d(cfg, global_cond_dim=ho * (c["state_dim"] + ncam * d))
    perturb_norms(model, torch.Generator().manual_seed(11))
    # No dropout in either network; eval() also keeps any RNG use out of the forward pass, so the
    # draws below are compute_loss's.
    model.eval()

    g = torch.Generator().manual_seed(12)
    batch = {
        "observation.state": torch.rand(b, ho, c["state_dim"], generator=g) * 2 - 1,
        "observation.images": torch.randn(b, ho, ncam, 3, s, s, generator=g),
        "action": torch.rand(b, c["action_horizon"], c["action_dim"], generator=g) * 2 - 1,
        "action_is_pad": torch.zeros(b, c["action_horizon"], dtype=torch.bool),
    }
    vision = {f"vision_model.{k.removeprefix('vision_model.')}": p for k, p in clip.named_parameters()}
    params = {**vision, **named("diffusion.unet.", model.unet)}
    before = {k: p.detach().clone() for k, p in params.items()}

    torch.manual_seed(13)
    loss = model.compute_loss(batch)
    torch.manual_seed(13)
    noise = torch.randn(batch["action"].shape)
    timesteps = torch.randint(0, DIFFUSION["num_train_timesteps"], (b,)).long()
    with torch.no_grad():
        global_cond = model._prepare_global_conditioning(batch)
        noisy = model.noise_scheduler.add_noise(batch["action"], noise, timesteps)
        again = F.mse_loss(model.unet(noisy, timesteps, global_cond=global_cond), noise)
    assert torch.equal(again, loss.detach()), (again, loss)
    loss.backward()
    assert set(params.values()) == set(model.parameters()), "a parameter outside the fixture"

    extra = {
        "state": batch["observation.state"], "actions": batch["action"], "noise": noise,
        "timesteps": timesteps,
        # [B * Ho * cameras, 3, S, S], sample-major, then observation step, then camera.
        "pixels": batch["observation.images"].reshape(b * ho * ncam, 3, s, s),
        # lerobot's layout, [state, camera 0, camera 1] per observation step.
        "global_cond": global_cond,
    }
    save_case(out, "policy", {**c, "timesteps": timesteps.tolist()}, before, params, loss, extra,
              with_adamw=True)


def adamw_probe(out: Path) -> None:
    g = torch.Generator().manual_seed(20)
    p = {"a": torch.randn(7, generator=g), "b": torch.randn(3, 5, generator=g)}
    grads = []
    for step in range(3):
        step_grads = {k: torch.randn(v.shape, generator=g) * 10.0 ** (-step) for k, v in p.items()}
        # Gradients at the scale of eps and exact zeros.
        step_grads["a"][0] = 3e-9 * (step + 1)
        step_grads["a"][1] = 0.0
        step_grads["b"][0, 0] = -1e-8
        grads.append(step_grads)
    params = {k: nn.Parameter(v.clone()) for k, v in p.items()}
    opt = torch.optim.AdamW(list(params.values()), **PROBE_ADAMW)
    tensors = {f"param.{k}": v for k, v in p.items()}
    for step, step_grads in enumerate(grads, start=1):
        for k, v in params.items():
            v.grad = step_grads[k].clone()
        opt.step()
        tensors.update({f"grad{step}.{k}": v for k, v in step_grads.items()})
        tensors.update({f"after{step}.{k}": v.detach().clone() for k, v in params.items()})
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(out / "adamw_probe.safetensors"))
    (out / "adamw_probe.json").write_text(json.dumps({"adamw": PROBE_ADAMW, "steps": 3}, indent=1) + "\n")


def main(out_dir: str) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    unet_case(out)
    policy_case(out)
    adamw_probe(out)


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
