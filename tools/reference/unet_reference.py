"""The UNet fixtures the Rust crate `policy-model` is tested against, made with the peer code:
lerobot's `DiffusionConditionalUnet1d` (Diffusion Policy's UNet with FiLM scale and bias) and
diffusers' `DDPMScheduler` / `DDIMScheduler`, configured as the policy uses them (100 train steps,
squared-cosine betas, clip to [-1, 1], epsilon prediction, 16 DDIM steps with leading spacing and
`set_alpha_to_one`).

    python3 tools/reference/unet_reference.py tools/reference/fixtures/unet

Needs what tools/reference/requirements-lerobot.txt pins; the outputs are committed, CI does not
run this. The weights files hold lerobot's names (`conv1`/`conv2`, `down_modules.i.2.weight`);
the Rust tests map them to ours (`blocks.0`/`blocks.1`, `down_modules.i.2.conv.weight`).

`ConditionalUnet1D` below is our earlier plain-torch rewrite with our names. policy_reference.py
and tools/policy-bench still run it (the station's untrained checkpoint and the policy fixtures
were made with it); every fixture run here checks that it computes what lerobot's module computes
on the same weights. Other scripts import `ConditionalUnet1D`, `UnetConfig`, `make_ddim()`,
`make_ddpm()` and `lerobot_config()` from here; lerobot is imported only where it is used.
"""
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn


@dataclass
class UnetConfig:
    down_dims: list = field(default_factory=lambda: [256, 512, 1024])
    kernel_size: int = 5
    n_groups: int = 8
    diffusion_step_embed_dim: int = 128


class SinusoidalPosEmb(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        half = self.dim // 2
        freq = torch.exp(torch.arange(half, device=x.device) * -(math.log(10000) / (half - 1)))
        arg = x.float()[:, None] * freq[None, :]
        return torch.cat((arg.sin(), arg.cos()), dim=-1)


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish."""

    def __init__(self, c_in: int, c_out: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.block = nn.Sequential(
            nn.Conv1d(c_in, c_out, kernel_size, padding=kernel_size // 2),
            nn.GroupNorm(n_groups, c_out),
            nn.Mish(),
        )

    def forward(self, x):
        return self.block(x)


class ConditionalResidualBlock1D(nn.Module):
    def __init__(self, c_in: int, c_out: int, cond_dim: int, kernel_size: int, n_groups: int):
        super().__init__()
        self.blocks = nn.ModuleList([
            Conv1dBlock(c_in, c_out, kernel_size, n_groups),
            Conv1dBlock(c_out, c_out, kernel_size, n_groups),
        ])
        self.out_channels = c_out
        # FiLM: first c_out outputs are the scale, the last c_out the bias.
        self.cond_encoder = nn.Sequential(nn.Mish(), nn.Linear(cond_dim, 2 * c_out))
        self.residual_conv = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x, cond):
        out = self.blocks[0](x)
        embed = self.cond_encoder(cond).reshape(cond.shape[0], 2, self.out_channels, 1)
        out = embed[:, 0] * out + embed[:, 1]
        out = self.blocks[1](out)
        return out + self.residual_conv(x)


class Downsample1d(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.Conv1d(dim, dim, 3, 2, 1)

    def forward(self, x):
        return self.conv(x)


class Upsample1d(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.conv = nn.ConvTranspose1d(dim, dim, 4, 2, 1)

    def forward(self, x):
        return self.conv(x)


class ConditionalUnet1D(nn.Module):
    """Input and output [B, T, action_dim]; timestep an int tensor [B]; global_cond [B, G]."""

    def __init__(self, cfg: UnetConfig, action_dim: int, global_cond_dim: int):
        super().__init__()
        dsed = cfg.diffusion_step_embed_dim
        k, g = cfg.kernel_size, cfg.n_groups
        all_dims = [action_dim] + list(cfg.down_dims)
        in_out = list(zip(all_dims[:-1], all_dims[1:]))
        cond_dim = dsed + global_cond_dim
        self.diffusion_step_encoder = nn.Sequential(
            SinusoidalPosEmb(dsed), nn.Linear(dsed, dsed * 4), nn.Mish(), nn.Linear(dsed * 4, dsed),
        )
        self.down_modules = nn.ModuleList()
        for i, (c_in, c_out) in enumerate(in_out):
            is_last = i >= len(in_out) - 1
            self.down_modules.append(nn.ModuleList([
                ConditionalResidualBlock1D(c_in, c_out, cond_dim, k, g),
                ConditionalResidualBlock1D(c_out, c_out, cond_dim, k, g),
                Downsample1d(c_out) if not is_last else nn.Identity(),
            ]))
        mid = all_dims[-1]
        self.mid_modules = nn.ModuleList([
            ConditionalResidualBlock1D(mid, mid, cond_dim, k, g),
            ConditionalResidualBlock1D(mid, mid, cond_dim, k, g),
        ])
        self.up_modules = nn.ModuleList()
        # As in Diffusion Policy: every up level upsamples (is_last is never true here).
        for i, (c_in, c_out) in enumerate(reversed(in_out[1:])):
            is_last = i >= len(in_out) - 1
            self.up_modules.append(nn.ModuleList([
                ConditionalResidualBlock1D(c_out * 2, c_in, cond_dim, k, g),
                ConditionalResidualBlock1D(c_in, c_in, cond_dim, k, g),
                Upsample1d(c_in) if not is_last else nn.Identity(),
            ]))
        start = cfg.down_dims[0]
        self.final_conv = nn.Sequential(
            Conv1dBlock(start, start, k, g), nn.Conv1d(start, action_dim, 1),
        )

    def forward(self, sample, timestep, global_cond):
        x = sample.transpose(1, 2)
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        timestep = timestep.expand(sample.shape[0])
        cond = torch.cat([self.diffusion_step_encoder(timestep), global_cond], dim=-1)
        skips = []
        for res1, res2, down in self.down_modules:
            x = res2(res1(x, cond), cond)
            skips.append(x)
            x = down(x)
        for m in self.mid_modules:
            x = m(x, cond)
        for res1, res2, up in self.up_modules:
            x = torch.cat((x, skips.pop()), dim=1)
            x = up(res2(res1(x, cond), cond))
        return self.final_conv(x).transpose(1, 2)


DIFFUSION = dict(
    num_train_timesteps=100,
    beta_schedule="squaredcos_cap_v2",
    clip_sample=True,
    clip_sample_range=1.0,
    prediction_type="epsilon",
)
NUM_INFERENCE_STEPS = 16


def make_ddpm():
    from diffusers import DDPMScheduler
    return DDPMScheduler(**DIFFUSION)


def make_ddim():
    from diffusers import DDIMScheduler
    s = DDIMScheduler(**DIFFUSION, set_alpha_to_one=True, steps_offset=0, timestep_spacing="leading")
    s.set_timesteps(NUM_INFERENCE_STEPS)
    return s


def lerobot_config(unet: dict, action_dim: int, state_dim: int, horizon: int, n_obs_steps: int,
                   cameras=(), image_shape=(3, 16, 16)):
    """lerobot's DiffusionConfig for a UNet of our shape (scale-and-bias FiLM, our schedule)."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
    inputs = {"observation.state": PolicyFeature(type=FeatureType.STATE, shape=(state_dim,))}
    for cam in cameras:
        inputs[f"observation.images.{cam}"] = PolicyFeature(type=FeatureType.VISUAL, shape=image_shape)
    if not cameras:
        inputs["observation.environment_state"] = PolicyFeature(type=FeatureType.ENV, shape=(1,))
    return DiffusionConfig(
        n_obs_steps=n_obs_steps, horizon=horizon, n_action_steps=1,
        input_features=inputs,
        output_features={"action": PolicyFeature(type=FeatureType.ACTION, shape=(action_dim,))},
        down_dims=tuple(unet["down_dims"]), kernel_size=unet["kernel_size"], n_groups=unet["n_groups"],
        diffusion_step_embed_dim=unet["diffusion_step_embed_dim"], use_film_scale_modulation=True,
        **DIFFUSION,
    )


def lerobot_unet(cfg: UnetConfig, action_dim: int, gdim: int) -> nn.Module:
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d
    # The config's horizon only has to pass lerobot's divisibility check; the module ignores it.
    config = lerobot_config(cfg.__dict__, action_dim, 1, 2 ** len(cfg.down_dims), 1)
    return DiffusionConditionalUnet1d(config, global_cond_dim=gdim)


def ours_from_lerobot(name: str) -> str:
    """Our name (ConditionalUnet1D's, the Rust crate's) of a lerobot UNet tensor."""
    parts = name.split(".")
    if len(parts) == 4 and parts[0] in ("down_modules", "up_modules") and parts[2] == "2":
        return f"{parts[0]}.{parts[1]}.2.conv.{parts[3]}"
    return ".".join({"conv1": "blocks.0", "conv2": "blocks.1"}.get(p, p) for p in parts)


def randomise(model: nn.Module, seed: int) -> None:
    """Default init leaves GroupNorm at identity; perturb it so the affine part is tested too."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, nn.GroupNorm):
                m.weight.copy_(1 + 0.2 * torch.randn(m.weight.shape, generator=g))
                m.bias.copy_(0.2 * torch.randn(m.bias.shape, generator=g))


def write_case(out: Path, name: str, cfg: UnetConfig, action_dim: int, gdim: int, batch: int,
               horizon: int, seed: int, timesteps, trajectory: bool) -> None:
    from safetensors.torch import save_file
    torch.manual_seed(seed)
    model = lerobot_unet(cfg, action_dim, gdim).eval()
    randomise(model, seed + 1)
    weights = {k: v.contiguous() for k, v in model.state_dict().items()}
    save_file(weights, str(out / f"{name}_weights.safetensors"))
    rewrite = ConditionalUnet1D(cfg, action_dim, gdim).eval()
    rewrite.load_state_dict({ours_from_lerobot(k): v for k, v in weights.items()})
    g = torch.Generator().manual_seed(seed + 2)
    sample = torch.randn(batch, horizon, action_dim, generator=g)
    gcond = torch.randn(batch, gdim, generator=g)
    io = {"sample": sample, "global_cond": gcond}

    def eps(x, t):
        # lerobot's forward takes one timestep per sample.
        out = model(x, torch.full((batch,), int(t)), gcond)
        same = (rewrite(x, torch.tensor([int(t)]), gcond) - out).abs().max().item()
        assert same < 1e-5, f"{name}: ConditionalUnet1D differs from lerobot's module by {same}"
        return out

    with torch.no_grad():
        for t in timesteps:
            io[f"out_t{t}"] = eps(sample, t)
        if trajectory:
            ddim = make_ddim()
            x = torch.randn(batch, horizon, action_dim, generator=g)
            io["traj_x0"] = x
            for i, t in enumerate(ddim.timesteps):
                e = eps(x, t)
                io[f"traj_eps{i}"] = e
                x = ddim.step(e, t, x).prev_sample
                io[f"traj_x{i + 1}"] = x
    save_file({k: v.contiguous() for k, v in io.items()}, str(out / f"{name}_io.safetensors"))
    meta = dict(
        down_dims=cfg.down_dims, kernel_size=cfg.kernel_size, n_groups=cfg.n_groups,
        diffusion_step_embed_dim=cfg.diffusion_step_embed_dim, action_dim=action_dim,
        global_cond_dim=gdim, batch=batch, horizon=horizon, timesteps=list(timesteps),
        tensors={k: list(v.shape) for k, v in weights.items()},
    )
    (out / f"{name}.json").write_text(json.dumps(meta, indent=1) + "\n")


def write_schedule(out: Path) -> None:
    ddpm, ddim = make_ddpm(), make_ddim()
    meta = dict(
        ddim_timesteps=[int(t) for t in ddim.timesteps],
        betas=[float(b) for b in ddpm.betas],
        alphas_cumprod=[float(a) for a in ddpm.alphas_cumprod],
    )
    # add_noise at a few timesteps, for the training path.
    from safetensors.torch import save_file
    g = torch.Generator().manual_seed(7)
    x0 = torch.randn(3, 4, 2, generator=g)
    noise = torch.randn(3, 4, 2, generator=g)
    t = torch.tensor([0, 42, 99])
    meta["add_noise_timesteps"] = t.tolist()
    save_file({"x0": x0, "noise": noise, "noisy": ddpm.add_noise(x0, noise, t)},
              str(out / "add_noise.safetensors"))
    (out / "schedule.json").write_text(json.dumps(meta, indent=1) + "\n")


def main(out_dir: str) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(2)
    # The crate's tiny config: two levels, so one up level.
    write_case(out, "tiny", UnetConfig(down_dims=[32, 64]), action_dim=5, gdim=12, batch=2,
               horizon=16, seed=0, timesteps=[0, 37, 99], trajectory=True)
    # Three levels (as mimic-one), small channels: exercises two up levels and an odd length.
    write_case(out, "three_level", UnetConfig(down_dims=[16, 32, 64]), action_dim=3, gdim=7,
               batch=1, horizon=12, seed=10, timesteps=[0, 50, 99], trajectory=False)
    write_schedule(out)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "tools/reference/fixtures/unet")
