#!/usr/bin/env python3
"""Loads a dataset made by `dataset export` with the real `lerobot` package (its LeRobotDataset,
CPU, PyAV video decoding) and compares what lerobot hands a trainer with the recording itself,
read independently from the episode's MCAP file with Foxglove's `mcap` reader:

- every frame's `observation.state`, `observation.arm_joints`, `observation.hand_joints` and
  `action` equal (as float32) the recorded sample nearest the frame's instant (the target: the
  newest stamped at or before the next frame's instant);
- every frame's `timestamp` is frame_index / fps and its `task` is the episode's task;
- every camera image lerobot decodes is the recorded frame exposed nearest the instant (PSNR
  against it, and closer to it than to the frames before and after where those differ);
- a `delta_timestamps` query (two observation steps, a 16-step action chunk) returns the rows
  at those offsets, clamped and flagged `_is_pad` at the episode's ends as lerobot does.

Usage: lerobot_export_check.py DATASET [--store DIR] [--stride N]
Prints a JSON summary; exits non-zero on the first mismatch, naming it.
Needs: lerobot==0.4.4, mcap==1.6.0, mcap-protobuf-support (tools/reference/requirements-lerobot.txt).
"""
import argparse
import bisect
import io
import json
import math
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from lerobot.datasets.lerobot_dataset import LeRobotDataset


def fail(msg):
    print(f"MISMATCH: {msg}", file=sys.stderr)
    sys.exit(1)


def pose7(p):
    return list(p["position_m"]) + list(p["orientation_xyzw"])


def read_mcap(path):
    """Every stream the export uses, by publish_time (the sample's own stamp, Unix ns)."""
    arm, hand, arm_t, hand_t, cams = [], [], [], [], {}
    factory, decoders = DecoderFactory(), {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            topic, t = channel.topic, message.publish_time
            if topic == "arm/state/v1":
                d = json.loads(message.data)
                arm.append((t, pose7(d["ee_in_base"]), d["q_rad"]))
            elif topic == "hand/state/v1":
                d = json.loads(message.data)
                hand.append((t, d["actuated_rad"], d["joints_rad"]))
            elif topic == "arm/target/v1":
                arm_t.append((t, pose7(json.loads(message.data)["ee_target_in_base"])))
            elif topic == "hand/target/v1":
                hand_t.append((t, json.loads(message.data)["actuated_rad"]))
            elif topic.startswith("camera/") and "/frame" in topic:
                name = topic.split("/")[1]
                if schema.id not in decoders:
                    decoders[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                cams.setdefault(name, []).append((t, schema.name, decoders[schema.id](message.data)))
    for s in (arm, hand, arm_t, hand_t):
        s.sort(key=lambda x: x[0])
    return arm, hand, arm_t, hand_t, cams


def image_rgb(schema, m):
    if schema == "foxglove.RawImage":
        a = np.frombuffer(m.data, dtype=np.uint8)
        if m.encoding in ("rgb8", "bgr8"):
            a = a.reshape(m.height, m.step)[:, : m.width * 3].reshape(m.height, m.width, 3)
            return a[:, :, ::-1] if m.encoding == "bgr8" else a
        if m.encoding == "mono8":
            a = a.reshape(m.height, m.step)[:, : m.width]
            return np.repeat(a[:, :, None], 3, axis=2)
        fail(f"image encoding {m.encoding}")
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(m.data)).convert("RGB"))


def nearest(times, t):
    i = bisect.bisect_left(times, t)
    if i == 0:
        return 0
    if i == len(times):
        return len(times) - 1
    return i - 1 if t - times[i - 1] <= times[i] - t else i


def at_or_before(times, t):
    i = bisect.bisect_right(times, t) - 1
    if i < 0:
        fail(f"no target at or before {t}")
    return i


def psnr(a, b):
    mse = np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2)
    return float("inf") if mse == 0 else 10 * math.log10(255.0**2 / mse)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dataset")
    ap.add_argument("--store", help="the episode folder (default: the one the export names)")
    ap.add_argument("--stride", type=int, default=1, help="check every N-th frame's images")
    ap.add_argument("--min-psnr", type=float, default=30.0)
    args = ap.parse_args()
    root = Path(args.dataset)
    note = json.loads((root / "meta/station_export.json").read_text())
    store = Path(args.store or note["source"])

    ds = LeRobotDataset("local/station-export", root=root, video_backend="pyav")
    fps = ds.fps
    cams = [k for k in ds.meta.video_keys]
    summary = {"lerobot_frames": len(ds), "episodes": [], "fps": fps, "cameras": cams}
    if len(ds) != sum(e["frames"] for e in note["episodes"]):
        fail(f"lerobot sees {len(ds)} frames, the export wrote {sum(e['frames'] for e in note['episodes'])}")

    period = 1e9 / fps
    for ep in note["episodes"]:
        e = ep["episode_index"]
        arm, hand, arm_t, hand_t, frames = read_mcap(store / ep["source_file"])
        at, ht = [x[0] for x in arm], [x[0] for x in hand]
        att, htt = [x[0] for x in arm_t], [x[0] for x in hand_t]
        meta = json.loads((store / ep["source_file"]).with_suffix(".json").read_text())
        start = ds.meta.episodes[e]["dataset_from_index"]
        n = ds.meta.episodes[e]["length"]
        if n != ep["frames"]:
            fail(f"episode {e}: lerobot length {n}, export {ep['frames']}")
        t0 = ep["t0_unix_ns"]
        worst_psnr = float("inf")
        for k in range(n):
            item = ds[start + k]
            t = t0 + round(k * period)
            t_next = t0 + round((k + 1) * period)
            a, h = arm[nearest(at, t)], hand[nearest(ht, t)]
            want = {
                "observation.state": np.float32(a[1] + h[1]),
                "observation.arm_joints": np.float32(a[2]),
                "observation.hand_joints": np.float32(h[2]),
                "action": np.float32(arm_t[at_or_before(att, t_next)][1] + hand_t[at_or_before(htt, t_next)][1]),
            }
            for key, w in want.items():
                got = item[key].numpy()
                if got.dtype != np.float32 or not np.array_equal(got, w):
                    fail(f"episode {e} frame {k} {key}: lerobot {got.tolist()} != recorded {w.tolist()}")
            if abs(item["timestamp"].item() - k / fps) > 1e-5 or item["frame_index"].item() != k:
                fail(f"episode {e} frame {k}: timestamp {item['timestamp'].item()} frame_index {item['frame_index'].item()}")
            if item["task"] != meta["task"]:
                fail(f"episode {e} frame {k}: task {item['task']!r}, recorded {meta['task']!r}")
            if k % args.stride:
                continue
            for key in cams:
                name = key.removeprefix("observation.images.")
                track = frames[name]
                times = [x[0] for x in track]
                j = nearest(times, t)
                img = (item[key].numpy().transpose(1, 2, 0) * 255.0).round().astype(np.uint8)
                ref = image_rgb(track[j][1], track[j][2])
                p = psnr(img, ref)
                worst_psnr = min(worst_psnr, p)
                if p < args.min_psnr:
                    fail(f"episode {e} frame {k} {key}: PSNR {p:.1f} dB against recorded frame {j}")
                for jj in (j - 1, j + 1):
                    if 0 <= jj < len(track):
                        other = image_rgb(track[jj][1], track[jj][2])
                        if psnr(other, ref) < p - 3 and psnr(img, other) > p:
                            fail(f"episode {e} frame {k} {key}: closer to recorded frame {jj} than to {j}")
        summary["episodes"].append({"episode_index": e, "frames": n, "worst_psnr_db": round(worst_psnr, 2)})

    # A delta_timestamps query as a diffusion policy trainer makes it.
    obs = [-1 / fps, 0.0]
    act = [i / fps for i in range(16)]
    delta = {"observation.state": obs, "action": act}
    delta.update({k: obs for k in cams})
    dq = LeRobotDataset("local/station-export", root=root, video_backend="pyav", delta_timestamps=delta)
    checked = 0
    for ep in note["episodes"]:
        e = ep["episode_index"]
        start, n = ds.meta.episodes[e]["dataset_from_index"], ds.meta.episodes[e]["length"]
        for k in sorted({0, 1, n // 2, n - 8, n - 1}):
            if not 0 <= k < n:
                continue
            item = dq[start + k]
            for key, offsets in (("observation.state", obs), ("action", act)):
                for i, off in enumerate(offsets):
                    kk = k + round(off * fps)
                    pad = kk < 0 or kk >= n
                    row = ds[start + min(max(kk, 0), n - 1)][key].numpy()
                    if not np.array_equal(item[key][i].numpy(), row):
                        fail(f"delta query episode {e} frame {k} {key}[{i}] != row {kk}")
                    if bool(item[f"{key}_is_pad"][i]) != pad:
                        fail(f"delta query episode {e} frame {k} {key}_is_pad[{i}] should be {pad}")
            for key in cams:
                if tuple(item[key].shape[:1]) != (2,):
                    fail(f"delta query {key} shape {tuple(item[key].shape)}")
            checked += 1
    summary["delta_queries_checked"] = checked
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
