"""Glue between frames, index ops and the torch modules (what cu-infer does in Rust).

RPN indices are computed on the frame's sampled points (camera rect, float32). RCNN indices are
computed per ROI on the pooled points' *camera-frame* coordinates (FPS and ball query depend only
on distances, which the canonical transform preserves).

FPS, ball query, three-NN and ROI pooling use :mod:`fast_ops` (its C kernels where a compiler
is there, else voxel grids in numpy; results identical to the reference :mod:`index_ops`, checked
by ``tests/test_fast_ops.py`` and ``tests/test_bench_fastpath.py``).
"""

from __future__ import annotations

import numpy as np
import torch

from . import fast_ops, index_ops
from .config import NetConfig


def rpn_indices(cfg: NetConfig, xyz: np.ndarray) -> dict:
    """Index inputs of the RPN for one frame's points ``[N, 3]``."""
    out: dict = {"sa": [], "fp": []}
    levels = [np.asarray(xyz, dtype=np.float32)]
    for sa in cfg.rpn.sa:
        cur = levels[-1]
        c = fast_ops.fps(cur, sa.npoint)
        new = cur[c]
        groups = [fast_ops.ball_query(cur, new, r, k) for r, k in zip(sa.radius, sa.nsample)]
        out["sa"].append((c, groups))
        levels.append(new)
    for k in range(len(cfg.rpn.fp)):
        out["fp"].append(fast_ops.three_nn(levels[k], levels[k + 1]))
    return out


def collate_rpn(idx_list: list[dict], device="cpu"):
    """Stacks per-frame RPN indices into batched tensors (sa_idx, fp_idx)."""
    t = lambda a: torch.as_tensor(np.stack(a), device=device)  # noqa: E731
    n_sa = len(idx_list[0]["sa"])
    sa_idx = []
    for l in range(n_sa):
        c = t([d["sa"][l][0] for d in idx_list])
        gs = [t([d["sa"][l][1][s] for d in idx_list]) for s in range(len(idx_list[0]["sa"][l][1]))]
        sa_idx.append((c, gs))
    fp_idx = []
    for k in range(len(idx_list[0]["fp"])):
        fp_idx.append((t([d["fp"][k][0] for d in idx_list]), t([d["fp"][k][1] for d in idx_list])))
    return sa_idx, fp_idx


def rcnn_indices(cfg: NetConfig, pooled_xyz: np.ndarray) -> list:
    """Index inputs of the RCNN's SA layers for pooled points ``[R, P, 3]`` (batched over R)."""
    out = []
    cur = np.asarray(pooled_xyz, dtype=np.float32)
    for sa in cfg.rcnn.sa:
        if sa.npoint == -1:
            break
        c = fast_ops.fps(cur, sa.npoint)
        new = np.take_along_axis(cur, c[..., None], axis=1)
        g = fast_ops.ball_query(cur, new, sa.radius, sa.nsample)
        out.append((c, g))
        cur = new
    return out


def rcnn_inputs(cfg: NetConfig, points: np.ndarray, rois: np.ndarray):
    """Pooling + SA indices for ROIs of one frame: (pooled_idx [R,P], empty [R], sa_idx)."""
    r = cfg.rcnn
    pooled, empty = fast_ops.roi_pool_many(points, rois, r.pool_extra_width, r.num_points)
    sa = rcnn_indices(cfg, np.asarray(points, dtype=np.float32)[pooled])
    return pooled, empty, sa


def sample_points(n_in: int, n: int, rng: np.random.Generator | None, depth: np.ndarray | None = None,
                  keep_beyond: float | None = None) -> np.ndarray:
    """Point budget: random without replacement (training, ``rng`` given; padded with a random
    choice with replacement when short) or ``index_ops.subsample_points`` (inference).

    With ``keep_beyond`` (config ``points.keep_beyond``; ``depth``: the points' camera z) every
    point at ``depth >= keep_beyond`` is kept and only the nearer ones are sampled, as PointRCNN
    does beyond 40 m: randomly in training, by ``index_ops.subsample_points_range`` in inference."""
    if keep_beyond is not None:
        if depth is None or len(depth) != n_in:
            raise ValueError("sample_points: keep_beyond needs the depth of every point")
        if rng is None:
            return index_ops.subsample_points_range(depth, n, keep_beyond)
        depth = np.asarray(depth, dtype=np.float64)
        far = np.flatnonzero(depth >= keep_beyond)
        near = np.flatnonzero(~(depth >= keep_beyond))
        if len(far) >= n or len(near) == 0:  # no near point: the far ones, repeated when short
            return np.sort(rng.choice(far, n, replace=len(far) < n))
        m = n - len(far)
        if len(near) >= m:
            sel = rng.choice(near, m, replace=False)
        else:
            sel = np.concatenate([near, rng.choice(near, m - len(near), replace=True)])
        return np.sort(np.concatenate([sel, far]))
    if rng is None:
        return index_ops.subsample_points(n_in, n)
    if n_in >= n:
        return np.sort(rng.choice(n_in, n, replace=False))
    extra = rng.choice(n_in, n - n_in, replace=True)
    return np.concatenate([np.arange(n_in), extra])
