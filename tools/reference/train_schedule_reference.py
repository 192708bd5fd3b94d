"""Reference fixtures for the trainer's learning-rate schedule and weight EMA (tools/train).

diffusers' own get_cosine_schedule_with_warmup (through torch's LambdaLR, read after each
optimizer step as a trainer does) and diffusers' EMAModel with use_ema_warmup (power 0.75,
inv_gamma 1, decay 0.9999, as Diffusion Policy averages): its decay per update, and the averaged
values of a small parameter updated with known values.

Writes tools/reference/fixtures/train/schedule_ema.json. Needs: torch, diffusers (the versions of
requirements-lerobot.txt's lerobot).
Run from the repository root: python tools/reference/train_schedule_reference.py
"""

import json
import pathlib

import diffusers
import torch
from diffusers.optimization import get_cosine_schedule_with_warmup
from diffusers.training_utils import EMAModel

OUT = pathlib.Path(__file__).parent / "fixtures" / "train" / "schedule_ema.json"
BASE_LR, WARMUP, TOTAL = 3e-4, 20, 100


def lr_per_step():
    param = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.AdamW([param], lr=BASE_LR)
    sched = get_cosine_schedule_with_warmup(opt, WARMUP, TOTAL)
    lrs = []
    for _ in range(TOTAL + 5):
        # The rate this optimizer step runs with, then the scheduler advances.
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    return lrs


def ema_trace():
    param = torch.nn.Parameter(torch.tensor([1.0, -2.0, 0.5]))
    ema = EMAModel([param], decay=0.9999, min_decay=0.0, update_after_step=0, use_ema_warmup=True, inv_gamma=1.0, power=0.75)
    decays, values, shadows = [], [], []
    g = torch.Generator().manual_seed(20261220)
    for n in range(1, 41):
        with torch.no_grad():
            param.copy_(torch.randn(3, generator=g))
        values.append(param.detach().tolist())
        decays.append(ema.get_decay(ema.optimization_step + 1))
        ema.step([param])
        shadows.append(ema.shadow_params[0].tolist())
    big = [ema.get_decay(n) for n in (100, 1000, 10_000, 100_000, 10_000_000)]
    return decays, values, shadows, big


def main():
    decays, values, shadows, big = ema_trace()
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        json.dumps(
            {
                "diffusers": diffusers.__version__,
                "schedule": {"base_lr": BASE_LR, "warmup_steps": WARMUP, "total_steps": TOTAL, "lr": lr_per_step()},
                "ema": {
                    "decay": decays,
                    "params": values,
                    "shadow": shadows,
                    "decay_at": {"updates": [100, 1000, 10_000, 100_000, 10_000_000], "decay": big},
                },
            },
            separators=(",", ":"),
        )
        + "\n"
    )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
