"""PyTorch side of train-bench: one training step of lerobot's `DiffusionModel` (its image encoder
replaced by transformers' CLIPVisionModel, pooled, as tools/reference/gradient_reference.py builds
it) on the weights of a policy-model checkpoint folder, timed the way the candle side times
`Trainer::train_step`.

The benchmark binary runs it; by hand:

    python3 tools/train-bench/torch_side.py --checkpoint DIR --inputs DIR/batch.safetensors \
        --threads 2 --reps 3 --warmup 1 --device cpu --json out.json

Needs torch, lerobot, transformers, diffusers and safetensors (tools/reference/requirements-lerobot.txt).

Timed parts (f32, `--threads` intra-op threads, one inter-op thread):
- policy: `DiffusionModel.compute_loss` on the batch (every image through the CLIP tower, the
  global conditioning, DDPM noise and timesteps drawn by compute_loss, the UNet's MSE), `loss.item()`,
  backward, `clip_grad_norm_` (10), `torch.optim.AdamW` (the recipe's), an EMA update of every
  parameter;
- unet: the same for the UNet alone on a given global conditioning (`--inputs`' `global_cond`),
  noise and timesteps from the inputs, AdamW and EMA over the UNet's parameters.

The checkpoint's tensors are mapped to lerobot's names (tools/reference/unet_reference.py's
`ours_from_lerobot`) and the FiLM projections' global-conditioning columns permuted from ours
(`[images, state]` per observation step) to lerobot's (`[state, images]`). `--json` holds the raw
timings in nanoseconds and the peak resident memory. When a package cannot be imported, `--json`
says so with `"ok": false` and the exit status is 3.
"""
import argparse
import json
import sys
import time
from pathlib import Path

REFERENCE = Path(__file__).resolve().parents[1] / "reference"
VISION_PREFIX = "vision_model."
UNET_PREFIX = "unet."
RECIPE_ADAMW = dict(lr=3e-4, betas=(0.9, 0.999), eps=1e-8, weight_decay=1e-6)
CLIP_NORM = 10.0
EMA_DECAY = 0.999


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--inputs", required=True, type=Path,
                   help="pixels, state, actions, noise, timesteps, global_cond (safetensors)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--parts", default="policy,unet")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    p.add_argument("--json", required=True, type=Path)
    return p.parse_args()


def peak_rss() -> int:
    """This process's peak resident memory so far (VmHWM; ru_maxrss would carry the parent's
    peak over the fork)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
    return 0


def film_permutation(ho: int, ncam: int, d: int, state: int):
    """Index into our global conditioning of each of lerobot's columns."""
    width = ncam * d + state
    idx = []
    for k in range(ho):
        idx += [k * width + ncam * d + p for p in range(state)]
        idx += [k * width + p for p in range(ncam * d)]
    return idx


def build(cfg: dict, weights: dict, torch):
    from lerobot.policies.diffusion.modeling_diffusion import DiffusionConditionalUnet1d, DiffusionModel
    from transformers import CLIPVisionConfig, CLIPVisionModel

    sys.path.insert(0, str(REFERENCE))
    from gradient_reference import ClipImageEncoder  # noqa: E402
    from unet_reference import lerobot_config, ours_from_lerobot  # noqa: E402

    if cfg.get("state_projection"):
        raise SystemExit("lerobot's DiffusionModel has no state projection; the config has one")
    ho, ncam = cfg["obs_horizon"], len(cfg["cameras"])
    v = cfg["vision"]
    s, d = v["image_size"], v["hidden_size"]
    lcfg = lerobot_config(cfg["unet"], cfg["action_dim"], cfg["state_dim"], cfg["action_horizon"], ho,
                          cameras=cfg["cameras"], image_shape=(3, s, s))
    lcfg.crop_shape = None  # our crop happens in batch assembly; the tower takes the batch as is
    model = DiffusionModel(lcfg)
    clip = CLIPVisionModel(CLIPVisionConfig(
        image_size=s, patch_size=v["patch_size"], hidden_size=d,
        num_hidden_layers=v["num_hidden_layers"], num_attention_heads=v["num_attention_heads"],
        intermediate_size=v["intermediate_size"], layer_norm_eps=v["layer_norm_eps"],
        hidden_act=v["hidden_act"], num_channels=v["num_channels"]))
    model.rgb_encoder = ClipImageEncoder(clip)
    gdim = ho * (cfg["state_dim"] + ncam * d)
    model.unet = DiffusionConditionalUnet1d(lcfg, global_cond_dim=gdim)

    tower = getattr(clip, "vision_model", clip)
    vision = {k[len(VISION_PREFIX):]: t.to(torch.float32) for k, t in weights.items()
              if k.startswith(VISION_PREFIX) and k != "vision_model.embeddings.position_ids"}
    missing, unexpected = tower.load_state_dict(vision, strict=False)
    if missing or unexpected:
        raise SystemExit(f"vision tower: missing {missing[:5]}, unexpected {unexpected[:5]}")
    perm = torch.tensor(film_permutation(ho, ncam, d, cfg["state_dim"]))
    step_dim = cfg["unet"]["diffusion_step_embed_dim"]
    unet = {}
    for name, _ in model.unet.named_parameters():
        ours = UNET_PREFIX + ours_from_lerobot(name)
        if ours not in weights:
            raise SystemExit(f"the checkpoint has no {ours} (lerobot's {name})")
        t = weights[ours].to(torch.float32)
        if name.endswith(".cond_encoder.1.weight"):
            t = torch.cat([t[:, :step_dim], t[:, step_dim:][:, perm]], dim=1)
        unet[name] = t
    model.unet.load_state_dict(unet, strict=True)
    # No dropout in either network; eval() keeps compute_loss's only randomness its draws.
    model.eval()
    return model


def main() -> int:
    args = parse_args()
    try:
        import torch
        from safetensors.torch import load_file
        import lerobot  # noqa: F401
        import transformers  # noqa: F401
    except Exception as e:  # ImportError, or a broken install that fails on import
        args.json.write_text(json.dumps({"ok": False, "python": sys.executable,
                                         "error": f"{type(e).__name__}: {e}"}) + "\n")
        print(f"torch_side: cannot import the reference ({type(e).__name__}: {e})", file=sys.stderr)
        return 3

    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass
    dev = torch.device(args.device)
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)

    t_load = time.perf_counter()
    cfg = json.loads((args.checkpoint / "config.json").read_text())
    weights = load_file(str(args.checkpoint / "model.safetensors"))
    model = build(cfg, weights, torch).to(dev)
    load_s = time.perf_counter() - t_load

    inputs = {k: v.to(dev) for k, v in load_file(str(args.inputs)).items()}
    ho, ncam, s = cfg["obs_horizon"], len(cfg["cameras"]), cfg["vision"]["image_size"]
    b = inputs["actions"].shape[0]
    batch = {
        "observation.state": inputs["state"].float(),
        "observation.images": inputs["pixels"].float().reshape(b, ho, ncam, 3, s, s),
        "action": inputs["actions"].float(),
        "action_is_pad": torch.zeros(b, cfg["action_horizon"], dtype=torch.bool, device=dev),
    }
    noise, timesteps = inputs["noise"].float(), inputs["timesteps"].long()
    global_cond = inputs["global_cond"].float()

    def stepper(params, loss_fn):
        opt = torch.optim.AdamW(params, **RECIPE_ADAMW)
        shadow = [p.detach().clone() for p in params]

        def step():
            opt.zero_grad(set_to_none=True)
            loss = loss_fn()
            value = loss.item()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, CLIP_NORM)
            opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(shadow, [p.detach() for p in params], 1 - EMA_DECAY)
            sync()
            return value
        return step

    def unet_loss():
        noisy = model.noise_scheduler.add_noise(batch["action"], noise, timesteps)
        pred = model.unet(noisy, timesteps, global_cond=global_cond)
        return torch.nn.functional.mse_loss(pred, noise)

    parts = {
        "policy": lambda: stepper(list(model.parameters()), lambda: model.compute_loss(batch)),
        "unet": lambda: stepper(list(model.unet.parameters()), unet_loss),
    }
    timings, losses, rss = {}, {}, {}
    for name in args.parts.split(","):
        step = parts[name]()
        for _ in range(args.warmup):
            step()
        ns = []
        for _ in range(args.reps):
            start = time.perf_counter_ns()
            losses[name] = step()
            ns.append(time.perf_counter_ns() - start)
        timings[name] = ns
        rss[name] = peak_rss()

    args.json.write_text(json.dumps({
        "ok": True,
        "python": sys.executable,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "device": str(dev),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "attention": model.rgb_encoder.clip.config._attn_implementation,
        "load_s": load_s,
        "timings_ns": timings,
        "last_loss": losses,
        "peak_rss_bytes": rss,
    }, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
