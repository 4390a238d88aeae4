"""The RPN's and RCNN's index ops per frame, three implementations side by side on the same
frames and thread: the numpy reference (``cumodels.index_ops``), ``cumodels.fast_ops``' numpy
voxel grids (``fast_ops.native(False)``) and what training runs, ``fast_ops`` calling cu-infer's
Rust, the code ``cu detect`` runs, through ``cu_kitti.index_ops``. Every output is checked equal
to the reference first.

    .venv/bin/python models/scripts/bench_index_ops.py [--data ../shared/kitti-real-train] [--frames 8] [--reps 3]

Per frame: the config's point budget (``lite8k-roisize``: 8192 points), FPS + ball query of the
RPN's SA levels and three-NN of its FP levels; then the RCNN's FPS + ball query on the points
pooled in the frame's ground-truth boxes (``roi_pool`` per box, ``rcnn.num_points`` each).
Prints ms per frame (median of the repetitions, interleaved) and the ratios.
"""
import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from cumodels import fast_ops, index_ops, pipeline
from cumodels.config import load_config
from cumodels.data import KittiDataset


IMPLS = {"reference": (index_ops, True), "numpy grids": (fast_ops, False), "rust": (fast_ops, True)}


def frame_ops(cfg, pts, boxes, impl):
    ops, native = impl
    pipeline_ops = pipeline.fast_ops
    pipeline.fast_ops = ops
    try:
        with fast_ops.native(native):
            rpn = pipeline.rpn_indices(cfg, pts)
            rcnn = pipeline.rcnn_inputs(cfg, pts, boxes) if len(boxes) else None
    finally:
        pipeline.fast_ops = pipeline_ops
    return rpn, rcnn


def flat(x):
    if isinstance(x, (list, tuple)):
        return [y for e in x for y in flat(e)]
    if isinstance(x, dict):
        return [y for k in sorted(x) for y in flat(x[k])]
    return [np.asarray(x)] if x is not None else []


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=Path("../shared/kitti-real-train"))
    ap.add_argument("--split", default="train")
    ap.add_argument("--config", default="lite8k-roisize")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    if not (a.data / "ImageSets" / f"{a.split}.txt").is_file():
        raise SystemExit(f"bench_index_ops: no split {a.split} under {a.data} (give --data ROOT)")
    cfg = load_config(a.config)
    ds = KittiDataset(a.data, a.split, cfg)
    frames = []
    for i in range(min(a.frames, len(ds))):
        f = ds.load(i)
        sel = pipeline.sample_points(len(f.points), cfg.points.num_points, None, f.points[:, 2], cfg.points.keep_beyond)
        frames.append((f.points[sel], f.boxes[: cfg.rcnn.roi_per_image]))
    if not fast_ops.rust_available():
        raise SystemExit("bench_index_ops: cu_kitti is not installed (make wheel)")
    print(f"{len(frames)} frames of {a.data}:{a.split}, {cfg.points.num_points} points, config {a.config}")
    for pts, boxes in frames:
        want = flat(frame_ops(cfg, pts, boxes, IMPLS["reference"]))
        for name in ("numpy grids", "rust"):
            got = flat(frame_ops(cfg, pts, boxes, IMPLS[name]))
            assert len(got) == len(want) and all(
                g.shape == w.shape and (np.array_equal(g, w) if g.dtype.kind != "f" else np.allclose(g, w, atol=1e-6, rtol=0))
                for g, w in zip(got, want)), f"{name} differs from the reference"
    times = {n: [] for n in IMPLS}
    for _ in range(a.reps):
        for name, impl in IMPLS.items():
            t0 = time.perf_counter()
            for pts, boxes in frames:
                frame_ops(cfg, pts, boxes, impl)
            times[name].append((time.perf_counter() - t0) / len(frames) * 1e3)
    ms = {n: statistics.median(t) for n, t in times.items()}
    print("outputs equal to the reference: yes (indices exactly, weights within 1e-6)")
    print(f"{'implementation':16s} {'ms/frame':>9s}  {'vs reference':>12s}  {'vs numpy grids':>14s}")
    for n, v in ms.items():
        print(f"{n:16s} {v:9.1f}  {ms['reference'] / v:11.2f}x  {ms['numpy grids'] / v:13.2f}x")


if __name__ == "__main__":
    main()
