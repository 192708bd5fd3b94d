"""PyTorch side of policy-bench: loads a policy-model checkpoint folder into the PyTorch reference
of tools/reference (transformers' CLIPVisionModel + unet_reference.ConditionalUnet1D, diffusers'
DDIMScheduler), times the same pieces the candle side times, and writes what it computed on the
given inputs so that both sides can be compared number by number.

The benchmark binary runs it; by hand:

    python3 tools/policy-bench/torch_side.py --checkpoint DIR --inputs DIR/inputs.safetensors \
        --threads 2 --reps 10 --warmup 2 --json out.json --tensors out.safetensors [--device cuda]

Needs torch, transformers, diffusers, safetensors and numpy
(pip install torch transformers diffusers safetensors numpy).

Timed (batch 1, f32, `--threads` intra-op threads, one inter-op thread; `--device cuda`: on GPU 0,
each timed span ending with torch.cuda.synchronize(), TF32 off in matmuls and cuDNN convolutions so
that both sides compute in full f32):
- encode3: the vision tower on the newest frame of every camera ([n_cameras, 3, S, S]);
- encode1: the vision tower on one frame;
- step: one UNet forward at the first DDIM timestep (the reference UNet computes its FiLM
  conditioning inside every forward; it has no prepared-conditioning split);
- sample: normalised state + global conditioning + every DDIM step + de-normalisation;
- chunk: what the policy server does per chunk: encode the newest frame of every camera, join the
  embeddings cached from the previous chunk, sample.

Written to `--tensors`: `embeddings` [Ho * n_cameras, D] of all input frames in one batch, `eps`
(the UNet output at the first timestep from the input noise), `actions` [Ha, action_dim] (the chunk
sampled from those embeddings). `--json` holds the raw timings in nanoseconds. When torch (or
another package) cannot be imported, `--json` says so with `"ok": false` and the exit status is 3.
"""
import argparse
import json
import sys
import time
from pathlib import Path

REFERENCE = Path(__file__).resolve().parents[1] / "reference"
VISION_PREFIX = "vision_model."
UNET_PREFIX = "unet."
STATE_PROJ_PREFIX = "state_proj."


def parse_args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--inputs", required=True, type=Path, help="pixels, state, noise (safetensors)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    p.add_argument("--reps", type=int, default=10)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--json", required=True, type=Path)
    p.add_argument("--tensors", required=True, type=Path)
    return p.parse_args()


def split_weights(weights: dict, vision_file: dict | None):
    """Checkpoint tensors -> state dicts of the reference modules (CLIPVisionModel's keys have no
    `vision_model.` prefix in transformers 5)."""
    vision, unet, proj, other = {}, {}, {}, []
    if vision_file is not None:
        for k, v in vision_file.items():
            if k.startswith(VISION_PREFIX) and k != "vision_model.embeddings.position_ids":
                vision[k[len(VISION_PREFIX):]] = v
    for k, v in weights.items():
        if k.startswith(VISION_PREFIX) and vision_file is None:
            vision[k[len(VISION_PREFIX):]] = v
        elif k.startswith(UNET_PREFIX):
            unet[k[len(UNET_PREFIX):]] = v
        elif k.startswith(STATE_PROJ_PREFIX):
            proj[k[len(STATE_PROJ_PREFIX):]] = v
        else:
            other.append(k)
    if other:
        raise SystemExit(f"model.safetensors: tensors the reference has no place for: {other[:5]}")
    return vision, unet, proj


def load_module(module, state: dict, what: str, path: Path) -> None:
    # As strict loading, with a message that names the file.
    missing, unexpected = module.load_state_dict(state, strict=False)
    if missing or unexpected:
        raise SystemExit(f"{path}: {what}: missing {missing[:5]}, unexpected {unexpected[:5]}")


def main() -> int:
    args = parse_args()
    try:
        import torch
        from safetensors.torch import load_file, save_file

        sys.path.insert(0, str(REFERENCE))
        from policy_reference import Policy, affine  # transformers
        from unet_reference import NUM_INFERENCE_STEPS, make_ddim  # diffusers
        make_ddim()
    except Exception as e:  # ImportError, or a broken install that fails on import
        args.json.write_text(json.dumps({
            "ok": False, "python": sys.executable,
            "error": f"{type(e).__name__}: {e}",
        }) + "\n")
        print(f"torch_side: cannot import the reference ({type(e).__name__}: {e})", file=sys.stderr)
        return 3

    dev = torch.device(args.device)
    if args.device == "cuda":
        if not torch.cuda.is_available():
            raise SystemExit("torch_side: --device cuda, but torch sees no CUDA device")
        # PyTorch's defaults let cuDNN convolutions use TF32 (10-bit mantissa); candle's f32 does not.
        torch.backends.cuda.matmul.allow_tf32 = False
        torch.backends.cudnn.allow_tf32 = False
        sync = torch.cuda.synchronize
        device_name = f"cuda ({torch.cuda.get_device_name(0)})"
    else:
        sync = lambda: None  # noqa: E731
        device_name = "cpu"

    torch.set_num_threads(args.threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # already set by an earlier parallel region; intra-op threads are what count

    t_load = time.perf_counter()
    ckpt = args.checkpoint
    cfg = json.loads((ckpt / "config.json").read_text())
    norm = json.loads((ckpt / "normalization.json").read_text())
    if cfg["diffusion"]["num_inference_steps"] != NUM_INFERENCE_STEPS:
        raise SystemExit(f"the reference sampler runs {NUM_INFERENCE_STEPS} steps, "
                         f"{ckpt}/config.json asks for {cfg['diffusion']['num_inference_steps']}")
    policy = Policy(cfg).eval()
    weights_path = ckpt / "model.safetensors"
    weights = load_file(str(weights_path))
    vision_path = ckpt / cfg["vision_weights"] if cfg.get("vision_weights") else weights_path
    vision_file = load_file(str(vision_path)) if cfg.get("vision_weights") else None
    vision, unet, proj = split_weights(weights, vision_file)
    # Random-init weights may be held in another dtype than f32; the reference runs in f32.
    to32 = lambda d: {k: v.to(torch.float32) for k, v in d.items()}  # noqa: E731
    load_module(policy.vision, to32(vision), "vision tower", vision_path)
    load_module(policy.unet, to32(unet), "UNet", weights_path)
    if policy.state_proj is not None:
        load_module(policy.state_proj, to32(proj), "state projection", weights_path)
    elif proj:
        raise SystemExit(f"{weights_path}: state_proj.* present but config has no state_projection")
    policy.to(dev)
    sync()
    load_s = time.perf_counter() - t_load

    inputs = load_file(str(args.inputs))
    pixels = inputs["pixels"].to(dev, torch.float32)
    state = inputs["state"].to(dev, torch.float32)
    noise = inputs["noise"].to(dev, torch.float32)
    ho, ncam, d = cfg["obs_horizon"], len(cfg["cameras"]), cfg["vision"]["hidden_size"]
    s_scale, s_off = (v.to(dev) for v in affine(norm["state"]))
    a_scale, a_off = (v.to(dev) for v in affine(norm["action"]))
    ddim = make_ddim()

    def encode(px):
        return policy.vision(pixel_values=px).pooler_output

    def global_cond(emb, st):
        feats = st * s_scale + s_off
        if policy.state_proj is not None:
            feats = policy.state_proj(feats)
        return torch.cat([emb.reshape(ho, ncam * d), feats], dim=1).reshape(1, -1)

    def sample(emb, st, x):
        gc = global_cond(emb, st)
        for t in ddim.timesteps:
            eps = policy.unet(x, t.reshape(1).to(dev), gc)
            x = ddim.step(eps, t, x).prev_sample
        return (x[0] - a_off) / a_scale

    newest = pixels[-ncam:].contiguous()
    one = pixels[-1:].contiguous()
    t0 = ddim.timesteps[0].reshape(1).to(dev)

    with torch.inference_mode():
        emb_all = encode(pixels)
        cached = emb_all[: (ho - 1) * ncam].clone()  # the older steps' embeddings, as the server caches
        gc_all = global_cond(emb_all, state)
        eps0 = policy.unet(noise, t0, gc_all)
        actions = sample(emb_all, state, noise)

        def chunk():
            new = encode(newest)
            # The server copies the chunk out to publish it.
            return sample(torch.cat([cached, new]).reshape(ho, ncam, d), state, noise).tolist()

        cases = {
            "encode3": lambda: encode(newest),
            "encode1": lambda: encode(one),
            "step": lambda: policy.unet(noise, t0, gc_all),
            "sample": lambda: sample(emb_all, state, noise),
            "chunk": chunk,
        }
        timings = {}
        for name, fn in cases.items():
            for _ in range(args.warmup):
                fn()
                sync()
            ns = []
            for _ in range(args.reps):
                start = time.perf_counter_ns()
                fn()
                sync()
                ns.append(time.perf_counter_ns() - start)
            timings[name] = ns

    save_file({
        "embeddings": emb_all.contiguous().cpu(), "eps": eps0.contiguous().cpu(),
        "actions": actions.contiguous().cpu(),
    }, str(args.tensors))
    args.json.write_text(json.dumps({
        "ok": True,
        "python": sys.executable,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "device": device_name,
        "mkl": torch.backends.mkl.is_available(),
        "mkldnn": torch.backends.mkldnn.is_available(),
        "attention": policy.vision.config._attn_implementation,
        "load_s": load_s,
        "timings_ns": timings,
    }, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
