"""Writes the MJPEG decode fixture of services/camera: a small JPEG as a UVC camera would send it
(baseline, 4:2:2 chroma) and the RGB pixels an independent decoder (Pillow / libjpeg) makes of it.

    python3 tools/reference/make_mjpeg_fixture.py services/camera/tests/fixtures

Needs Pillow and NumPy (pip install pillow numpy); the outputs are committed, CI does not run this.
"""
import sys
from pathlib import Path

import numpy as np
from PIL import Image

W, H = 64, 48


def pattern() -> np.ndarray:
    """Colour gradients with a few hard edges, so both smooth areas and ringing are exercised."""
    y, x = np.mgrid[0:H, 0:W]
    img = np.zeros((H, W, 3), dtype=np.uint8)
    img[..., 0] = (x * 255 // (W - 1)).astype(np.uint8)
    img[..., 1] = (y * 255 // (H - 1)).astype(np.uint8)
    img[..., 2] = np.where((x // 8 + y // 8) % 2 == 0, 220, 30).astype(np.uint8)
    img[20:28, 24:40] = (255, 255, 255)
    return img


def main(out_dir: str) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    jpeg = out / "pattern_64x48.jpg"
    # subsampling=1 is 4:2:2, what UVC MJPEG cameras send; standard Huffman tables (no optimize).
    Image.fromarray(pattern(), "RGB").save(jpeg, "JPEG", quality=85, subsampling=1, optimize=False)
    decoded = np.asarray(Image.open(jpeg).convert("RGB"), dtype=np.uint8)
    assert decoded.shape == (H, W, 3)
    (out / "pattern_64x48.rgb").write_bytes(decoded.tobytes())
    print(f"wrote {jpeg} ({jpeg.stat().st_size} bytes) and its {W}x{H} RGB decode")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "services/camera/tests/fixtures")
