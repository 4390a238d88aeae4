"""Forward+backward time per frame of a config on 2 threads (numbers in models/README.md).

    .venv/bin/python models/scripts/time_lite.py --config lite [--frames 4]
"""
import argparse
import time

import numpy as np
import torch

from cumodels import pipeline
from cumodels.config import load_config
from cumodels.network import RPN, RCNN


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="lite")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    cfg = load_config(a.config)
    rng = np.random.default_rng(0)
    n = cfg.points.num_points
    rpn, B = RPN(cfg), a.batch
    rcnn = RCNN(cfg, rpn.cout)
    frames = [np.stack([rng.uniform(-20, 20, n), rng.uniform(-1, 2, n), rng.uniform(0, 60, n)], 1).astype(np.float32) for _ in range(B)]
    t0 = time.perf_counter()
    idx = [pipeline.rpn_indices(cfg, f) for f in frames]  # fast_ops (voxel grids)
    t_idx = (time.perf_counter() - t0) / B
    from unittest import mock
    from cumodels import fast_ops, index_ops
    t0 = time.perf_counter()
    with mock.patch.object(pipeline, "fast_ops", index_ops):  # the numpy reference
        ref = [pipeline.rpn_indices(cfg, f) for f in frames]
    t_ref = (time.perf_counter() - t0) / B
    same = all(np.array_equal(a, b) for d, e in zip(idx, ref) for (c1, g1), (c2, g2) in zip(d["sa"], e["sa"])
               for a, b in [(c1, c2)] + list(zip(g1, g2))) and all(
        np.array_equal(i1, i2) and np.array_equal(w1, w2) for d, e in zip(idx, ref) for (i1, w1), (i2, w2) in zip(d["fp"], e["fp"]))
    sa, fp = pipeline.collate_rpn(idx)
    pts = torch.as_tensor(np.stack(frames))
    opt = torch.optim.Adam(list(rpn.parameters()) + list(rcnn.parameters()))
    R = cfg.rcnn.roi_per_image
    P = cfg.rcnn.num_points
    rois = np.concatenate([frames[0][:R], np.tile([[1.5, 1.6, 3.9, 0.3]], (R, 1))], 1)
    rois[:, 1] += 0.75
    t0 = time.perf_counter()
    pooled, empty, rsa = pipeline.rcnn_inputs(cfg, frames[0], rois)
    t_ridx = time.perf_counter() - t0
    # ensure pooled indices are usable even for empty rois
    rsa_t = [(torch.as_tensor(c), torch.as_tensor(g)) for c, g in rsa]
    ts_rpn, ts_rcnn = [], []
    for rep in range(a.reps + 1):
        t0 = time.perf_counter()
        feat, cls, reg = rpn(pts, None, sa, fp)
        loss = cls.sum() * 0 + reg.square().mean() + cls.square().mean()
        opt.zero_grad(); loss.backward(); opt.step()
        t1 = time.perf_counter()
        f = feat[0].detach()
        out = rcnn(pts[0], f, torch.sigmoid(cls[0]).detach(), torch.as_tensor(rois, dtype=torch.float32), torch.as_tensor(pooled), rsa_t)
        l2 = sum(o.square().mean() for o in out[:3])
        opt.zero_grad(); l2.backward(); opt.step()
        t2 = time.perf_counter()
        if rep:
            ts_rpn.append((t1 - t0) / B); ts_rcnn.append(t2 - t1)
    print(f"config {a.config}: N={n}, batch {B}, {a.threads} threads")
    print(f"  RPN   fwd+bwd+step per frame: {np.median(ts_rpn):.3f} s   (index ops per frame: fast {t_idx:.3f} s, reference {t_ref:.3f} s, identical: {same})")
    print(f"  RCNN  fwd+bwd+step per frame ({R} ROIs x {P} pts): {np.median(ts_rcnn):.3f} s   (index ops {t_ridx:.3f} s)")
    print(f"  params: RPN {sum(p.numel() for p in rpn.parameters())}, RCNN {sum(p.numel() for p in rcnn.parameters())}")


if __name__ == "__main__":
    main()
