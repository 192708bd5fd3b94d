"""Reference fixtures for the training image augmentation (shared/policy-samples, augment.rs).

torchvision's own functional adjustments on float tensors, the ones its ColorJitter applies:
adjust_brightness, adjust_contrast, adjust_saturation, adjust_hue, each alone and all four in a
given order, on a small image of [0, 1] floats with fixed factors.

Writes tools/reference/fixtures/augment/jitter.json. Needs: torch, torchvision (the versions of
requirements-lerobot.txt's lerobot).
Run from the repository root: python tools/reference/augment_reference.py
"""

import json
import pathlib

import torch
import torchvision
import torchvision.transforms.functional as F

OUT = pathlib.Path(__file__).parent / "fixtures" / "augment" / "jitter.json"
SEED = 20261220
H, W = 4, 5


def main():
    g = torch.Generator().manual_seed(SEED)
    image = torch.rand(3, H, W, generator=g, dtype=torch.float32)
    # A saturated pixel and a grey one: the clamps and hue's degenerate case.
    image[:, 0, 0] = torch.tensor([1.0, 0.0, 0.0])
    image[:, 0, 1] = torch.tensor([0.4, 0.4, 0.4])
    factors = {"brightness": 1.27, "contrast": 0.63, "saturation": 1.42, "hue": -0.061}
    ops = {
        "brightness": lambda x: F.adjust_brightness(x, factors["brightness"]),
        "contrast": lambda x: F.adjust_contrast(x, factors["contrast"]),
        "saturation": lambda x: F.adjust_saturation(x, factors["saturation"]),
        "hue": lambda x: F.adjust_hue(x, factors["hue"]),
    }
    cases = []
    for name, op in ops.items():
        cases.append({"order": [name], "output": op(image.clone()).flatten().tolist()})
    for order in (["hue", "contrast", "brightness", "saturation"], ["saturation", "brightness", "hue", "contrast"]):
        x = image.clone()
        for name in order:
            x = ops[name](x)
        cases.append({"order": order, "output": x.flatten().tolist()})
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        json.dumps(
            {
                "torchvision": torchvision.__version__,
                "height": H,
                "width": W,
                "factors": factors,
                "image": image.flatten().tolist(),
                "cases": cases,
            },
            separators=(",", ":"),
        )
        + "\n"
    )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
