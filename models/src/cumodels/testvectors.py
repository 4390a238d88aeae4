"""Shared test vectors of the index ops: ``python -m cumodels.testvectors --out PATH``
(``--check PATH`` verifies a file against the reference instead of writing).

Deterministic (fixed seeds, coordinates rounded to 1/64 m so every value is exact in float32
and in JSON), small, and with deliberate corner cases: exact FPS ties (integer grid), ball
queries with fewer than nsample neighbours and with none, three-NN ties, empty / sparse / dense
ROIs. Rust (cu-infer) reads the same file. The format: ``{"version", "rules", "cases": [...]}``
with each case ``{"op", "name", inputs..., "expected": ...}``; points are lists of [x, y, z].
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from . import index_ops

VERSION = 1


def _pts(rng, n, lo=-4.0, hi=4.0):
    return np.round(rng.uniform(lo, hi, (n, 3)) * 64) / 64


def build() -> dict:
    rng = np.random.default_rng(20240601)
    cases = []
    # --- FPS
    grid = np.array([[x, y, z] for x in range(3) for y in range(2) for z in range(2)], float)
    for name, xyz, m in [
        ("random_40_to_8", _pts(rng, 40), 8),
        ("grid_ties_12_to_6", grid, 6),
        ("duplicates_m_gt_n", np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [0, 2, 0]], float), 6),
    ]:
        cases.append({"op": "fps", "name": name, "xyz": xyz.tolist(), "m": m,
                      "expected": index_ops.fps(xyz.astype(np.float32), m).tolist()})
    # --- ball query
    xyz = _pts(rng, 30)
    cent = np.concatenate([xyz[[0, 5, 7]], [[20.0, 20.0, 20.0]]])
    for r, k in [(1.5, 4), (3.0, 8), (0.25, 3)]:
        cases.append({"op": "ball_query", "name": f"r{r}_k{k}", "xyz": xyz.tolist(), "centers": cent.tolist(),
                      "radius": r, "nsample": k,
                      "expected": index_ops.ball_query(xyz.astype(np.float32), cent.astype(np.float32), r, k).tolist()})
    # boundary: a point at exactly distance r is excluded (strict <)
    xb = np.array([[0, 0, 0], [1, 0, 0], [0.5, 0, 0], [0, 1, 0]], float)
    cases.append({"op": "ball_query", "name": "boundary_strict", "xyz": xb.tolist(), "centers": [[0, 0, 0]],
                  "radius": 1.0, "nsample": 4,
                  "expected": index_ops.ball_query(xb.astype(np.float32), np.zeros((1, 3), np.float32), 1.0, 4).tolist()})
    # --- three-NN
    known = _pts(rng, 10)
    unknown = np.concatenate([_pts(rng, 6), known[:2]])  # two exact hits (distance 0)
    i, w = index_ops.three_nn(unknown.astype(np.float32), known.astype(np.float32))
    cases.append({"op": "three_nn", "name": "random", "unknown": unknown.tolist(), "known": known.tolist(),
                  "expected_idx": i.tolist(), "expected_weight": w.astype(float).tolist(), "weight_atol": 1e-6})
    ku = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 2]], float)
    i, w = index_ops.three_nn(np.zeros((1, 3), np.float32), ku.astype(np.float32))
    cases.append({"op": "three_nn", "name": "ties", "unknown": [[0, 0, 0]], "known": ku.tolist(),
                  "expected_idx": i.tolist(), "expected_weight": w.astype(float).tolist(), "weight_atol": 1e-6})
    # --- ROI pooling
    pts = np.concatenate([_pts(rng, 200, -2, 2), [[10.0, 1.0, 10.0]]])
    p0 = pts[0]
    boxes = [
        ("dense", [0.0, 1.0, 0.0, 1.5, 1.6, 3.9, 0.3], 1.0, 16),
        ("sparse_repeat", [p0[0], p0[1] + 0.3, p0[2], 0.6, 0.8, 0.9, -1.2], 0.1, 16),
        ("empty", [30.0, 0.0, 30.0, 1.5, 1.6, 3.9, 0.0], 1.0, 8),
        ("no_extra", [0.0, 2.0, 0.0, 2.0, 2.0, 2.0, 0.7], 0.0, 32),
    ]
    for name, b, e, p in boxes:
        idx, empty = index_ops.roi_pool(pts.astype(np.float32), np.array(b), e, p)
        cases.append({"op": "roi_pool", "name": name, "xyz": pts.tolist(), "box": b, "extra_width": e,
                      "num_points": p, "expected": idx.tolist(), "expected_empty": bool(empty)})
    # --- point budget
    for n_in, n in [(10, 4), (3, 7), (16, 16)]:
        cases.append({"op": "subsample_points", "name": f"{n_in}_to_{n}", "n_in": n_in, "n": n,
                      "expected": index_ops.subsample_points(n_in, n).tolist()})
    # range-aware: near points thinned, far ones kept; far alone over budget; no near point
    depth = np.round(rng.uniform(0, 70, 40), 2)
    for name, d, n in [("mixed", depth, 16), ("far_fill", depth, 3), ("all_far", np.full(5, 50.0), 9),
                       ("all_near", np.arange(6, dtype=float), 4), ("short", depth[:10], 25)]:
        cases.append({"op": "subsample_points_range", "name": name, "depth": d.tolist(), "n": n,
                      "keep_beyond": 40.0, "expected": index_ops.subsample_points_range(d, n, 40.0).tolist()})
    return {"version": VERSION, "rules": index_ops.__doc__.strip(), "cases": cases}


def run_case(c: dict):
    """Recomputes one case with the reference; returns (got, expected) pairs."""
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    op = c["op"]
    if op == "fps":
        return [(index_ops.fps(f32(c["xyz"]), c["m"]).tolist(), c["expected"])]
    if op == "ball_query":
        return [(index_ops.ball_query(f32(c["xyz"]), f32(c["centers"]), c["radius"], c["nsample"]).tolist(), c["expected"])]
    if op == "three_nn":
        i, w = index_ops.three_nn(f32(c["unknown"]), f32(c["known"]))
        close = bool(np.allclose(w, c["expected_weight"], rtol=0, atol=c["weight_atol"]))
        return [(i.tolist(), c["expected_idx"]), (close, True)]
    if op == "roi_pool":
        i, e = index_ops.roi_pool(f32(c["xyz"]), np.array(c["box"]), c["extra_width"], c["num_points"])
        return [(i.tolist(), c["expected"]), (bool(e), c["expected_empty"])]
    if op == "subsample_points":
        return [(index_ops.subsample_points(c["n_in"], c["n"]).tolist(), c["expected"])]
    if op == "subsample_points_range":
        return [(index_ops.subsample_points_range(np.array(c["depth"]), c["n"], c["keep_beyond"]).tolist(), c["expected"])]
    raise ValueError(f"unknown op {op}")


#: Inputs of the angle vectors: both sides of +-pi and its multiples, ulps around them, zeros.
def _angle_inputs() -> list[float]:
    pi = math.pi
    xs = [0.0, -0.0, 0.5, -0.5, 1.0, -3.0, 3.0, 7.0, -7.0, 100.0, -100.0, 1e4 + 0.1]
    for k in (-3, -1, 1, 3):
        for d in (-1e-12, 0.0, 1e-12):
            xs.append(k * pi + d)
        xs += [math.nextafter(k * pi, math.inf), math.nextafter(k * pi, -math.inf)]
    xs += [2 * pi, -2 * pi, math.nextafter(pi, 0.0), math.nextafter(-pi, 0.0)]
    rng = np.random.default_rng(7)
    xs += rng.uniform(-20, 20, 24).tolist()
    return xs


def angle_vectors() -> dict:
    """``wrap_angle`` of :func:`_angle_inputs` in float64 and float32, as IEEE bit patterns
    (JSON integers), so that Rust (cu-core ``angle::wrap_angle``) can compare bit for bit."""
    import torch

    from . import geometry

    xs = _angle_inputs()
    f64 = np.array(xs, dtype=np.float64)
    f32 = torch.tensor(xs, dtype=torch.float32)
    w64 = geometry.wrap_angle(f64)
    w32 = geometry.wrap_angle(f32).numpy()
    return {
        "version": 1,
        "rule": "wrap_angle(a) = (a + pi) mod 2pi - pi, floor modulo, in [-pi, pi); float64 by numpy, float32 by torch",
        "made_by": "python -m cumodels.testvectors --angles models/testdata/angles.json",
        "f64": [[int(x), int(y)] for x, y in zip(f64.view(np.uint64), w64.view(np.uint64))],
        "f32": [[int(x), int(y)] for x, y in zip(f32.numpy().view(np.uint32), w32.view(np.uint32))],
    }


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m cumodels.testvectors")
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--out", type=Path)
    g.add_argument("--check", type=Path)
    g.add_argument("--angles", type=Path, help="write the angle-wrapping vectors")
    a = ap.parse_args(argv)
    if a.angles:
        a.angles.write_text(json.dumps(angle_vectors()) + "\n")
        print(f"wrote {a.angles}")
        return
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(build(), indent=1) + "\n")
        print(f"wrote {a.out}")
        return
    data = json.loads(a.check.read_text())
    bad = [c["name"] for c in data["cases"] if any(g != e for g, e in run_case(c))]
    if bad:
        print(f"mismatch: {bad}")
        sys.exit(1)
    print(f"{len(data['cases'])} cases match")


if __name__ == "__main__":
    main()
