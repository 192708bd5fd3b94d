"""Reference fixtures for the relative pose / 6D rotation representation (shared/action-repr).

An independent NumPy implementation of docs/architecture.md section 7:
  T_rel = R_t^T (T_k - T_t), R_rel = R_t^T R_k; back T = T_t + R_t T_rel, R = R_t R_rel;
  6D = the first two columns of R, [r1, r2]; back by Gram-Schmidt (r3 = r1 x r2).
Rows are [t_rel (3), rot6d (6), hand (16)].

Writes tools/reference/fixtures/poses/poses.json. Needs: numpy.
Run from the repository root: python tools/reference/pose_reference.py
"""

import json
import pathlib

import numpy as np

OUT = pathlib.Path(__file__).parent / "fixtures" / "poses" / "poses.json"
SEED = 20261215


def quat_xyzw_to_matrix(q):
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def random_quat_xyzw(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    # Messages may carry either sign; keep both in the fixtures.
    return q


def rot6d(r):
    return np.concatenate([r[:, 0], r[:, 1]])


def gram_schmidt(d):
    a1, a2 = np.asarray(d[:3], np.float64), np.asarray(d[3:], np.float64)
    b1 = a1 / np.linalg.norm(a1)
    u2 = a2 - np.dot(b1, a2) * b1
    b2 = u2 / np.linalg.norm(u2)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=1)


def random_pose(rng):
    p = rng.uniform([0.2, -0.5, 0.05], [0.8, 0.5, 0.8])
    return p, random_quat_xyzw(rng)


def main():
    rng = np.random.default_rng(SEED)
    state_cases = []
    for _ in range(24):
        (tb, qb), (tk, qk) = random_pose(rng), random_pose(rng)
        rb, rk = quat_xyzw_to_matrix(qb), quat_xyzw_to_matrix(qk)
        hand = rng.uniform(-0.3, 1.6, size=16)
        t_rel = rb.T @ (tk - tb)
        r_rel = rb.T @ rk
        row = np.concatenate([t_rel, rot6d(r_rel), hand])
        state_cases.append(
            {
                "base_position_m": tb.tolist(),
                "base_orientation_xyzw": qb.tolist(),
                "pose_position_m": tk.tolist(),
                "pose_orientation_xyzw": qk.tolist(),
                "hand_rad": hand.tolist(),
                "row": row.tolist(),
            }
        )

    action_cases = []
    for _ in range(24):
        tb, qb = random_pose(rng)
        rb = quat_xyzw_to_matrix(qb)
        # A small relative motion, as a chunk carries, plus network-like noise on the 6D.
        t_rel = rng.normal(scale=0.05, size=3)
        r_rel = quat_xyzw_to_matrix(np.concatenate([rng.normal(scale=0.2, size=3), [1.0]]))
        d = rot6d(r_rel) + rng.normal(scale=0.02, size=6)
        hand = rng.uniform(-0.3, 1.6, size=16)
        row = np.concatenate([t_rel, d, hand]).astype(np.float32)
        wide = row.astype(np.float64)
        r_abs = rb @ gram_schmidt(wide[3:9])
        t_abs = tb + rb @ wide[:3]
        action_cases.append(
            {
                "base_position_m": tb.tolist(),
                "base_orientation_xyzw": qb.tolist(),
                "row": [float(v) for v in row],
                "position_m": t_abs.tolist(),
                "rotation_row_major": r_abs.reshape(-1).tolist(),
                "hand_rad": wide[9:].tolist(),
            }
        )

    gs_cases = []
    for _ in range(16):
        d = rot6d(quat_xyzw_to_matrix(random_quat_xyzw(rng)))
        d = d * rng.uniform(0.5, 2.0) + rng.normal(scale=0.1, size=6)
        gs_cases.append(
            {"rot6d": d.tolist(), "rotation_row_major": gram_schmidt(d).reshape(-1).tolist()}
        )

    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(
        json.dumps(
            {"seed": SEED, "state": state_cases, "action": action_cases, "gram_schmidt": gs_cases},
            indent=1,
        )
        + "\n"
    )
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
