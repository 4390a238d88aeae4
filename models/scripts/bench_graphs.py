"""The two ONNX graphs of bundles timed alone, alternately in one process, for an A/B of graph
rewrites (``cumodels.fuse``) with less noise than the end-to-end bench:

    .venv/bin/python models/scripts/bench_graphs.py BUNDLE_A BUNDLE_B [--runs 40] [--threads 2]

Feeds are random values with every index input inside its range, from each bundle's
model.json (the RPN's point budget and SA levels; the RCNN with ``rpn.nms_test.post`` ROIs of
``rcnn.num_points`` points). Prints, per graph, the median ms per run of each bundle and the
ratio B / A (A and B must have the same config).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort


def index_ranges(cfg: dict) -> dict[str, int]:
    """The exclusive upper bound of every index input of both graphs."""
    n = cfg["points"]["num_points"]
    levels = [n] + [sa["npoint"] for sa in cfg["rpn"]["sa"]]
    hi = {}
    for l, sa in enumerate(cfg["rpn"]["sa"]):
        hi[f"sa{l}_centers"] = levels[l]
        for s in range(len(sa["nsample"])):
            hi[f"sa{l}_group{s}"] = levels[l]
    for k in range(len(cfg["rpn"]["fp"])):
        hi[f"fp{k}_idx"] = levels[k + 1]
    hi["pooled_idx"] = n
    prev = cfg["rcnn"]["num_points"]
    for l, sa in enumerate(cfg["rcnn"]["sa"]):
        if sa["npoint"] == -1:
            break
        hi[f"rsa{l}_centers"] = hi[f"rsa{l}_group"] = prev
        prev = sa["npoint"]
    return hi


def feeds(sess: ort.InferenceSession, cfg: dict, rois: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    hi = index_ranges(cfg)
    out = {}
    for i in sess.get_inputs():
        shape = [d if isinstance(d, int) else rois for d in i.shape]
        if "int" in i.type:
            out[i.name] = rng.integers(0, hi[i.name], shape).astype(np.int64)
        elif i.name == "rois":  # positive sizes (the graph takes their log)
            r = rng.standard_normal(shape).astype(np.float32)
            r[:, 3:6] = np.abs(r[:, 3:6]) + 1.0
            out[i.name] = r
        else:
            out[i.name] = rng.standard_normal(shape).astype(np.float32)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args(argv)
    cfgs = [json.loads((d / "model.json").read_text())["config"] for d in (a.a, a.b)]
    if index_ranges(cfgs[0]) != index_ranges(cfgs[1]):
        ap.error("the two bundles' graphs take different inputs")
    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = a.threads, 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    rois = cfgs[0]["rpn"]["nms_test"]["post"]
    print(f"{a.a} (A) against {a.b} (B), {a.threads} threads, {a.runs} runs each, alternately, {rois} ROIs")
    for g in ("rpn", "rcnn"):
        ss = [ort.InferenceSession(str(d / f"{g}.onnx"), so, providers=["CPUExecutionProvider"]) for d in (a.a, a.b)]
        fs = [feeds(s, c, rois) for s, c in zip(ss, cfgs)]
        t: list[list[float]] = [[], []]
        for s, f in zip(ss, fs):
            s.run(None, f)
        for _ in range(a.runs):
            for k, (s, f) in enumerate(zip(ss, fs)):
                t0 = time.perf_counter()
                s.run(None, f)
                t[k].append(time.perf_counter() - t0)
        ma, mb = (1e3 * float(np.median(x)) for x in t)
        print(f"  {g}: A {ma:.2f} ms, B {mb:.2f} ms, B / A {mb / ma:.3f}")


if __name__ == "__main__":
    main()
