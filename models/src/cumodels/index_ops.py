"""Reference implementation of the index operations (PointNet++ semantics).

These depend only on coordinates, so they run outside the ONNX graphs: the Rust side
(cu-infer) computes the same indices and feeds them to the graphs. ``models/testdata/
index_ops.json`` (``python -m cumodels.testvectors``) pins the exact rules for both sides.

Arithmetic: inputs are float32 coordinates; every squared distance is computed in float64 as
``dx*dx + dy*dy + dz*dz`` (left to right, ``d = p - q`` componentwise). Indices are int64.

* ``fps(xyz, m)``: farthest point sampling. The first index is 0. Each next index maximises the
  squared distance to the nearest already-chosen point; ties go to the lowest index. When
  ``m > N`` (or all remaining distances are 0) the rule still applies, so the lowest index among
  points at distance 0, i.e. 0 again, follows: indices may repeat.
* ``ball_query(xyz, centres, r, k)``: for each centre, the first ``k`` point indices in
  increasing index order with squared distance ``< r*r`` (strict). If fewer than ``k`` are found
  the rest are filled with the first one found. If none is found (impossible when the centres
  are points of ``xyz`` and ``r > 0``) the row is all 0 (PointNet++'s zero-initialised buffer).
* ``three_nn(unknown, known)``: for each unknown point the 3 known points with the smallest
  squared distance, ascending; ties by the lower index (a stable sort). ``N_known >= 3`` is
  required. Weights: ``w_i = 1 / (sqrt(d2_i) + 1e-8)``, normalised to sum 1 (float64, then
  returned as float32), as PointNet++'s ``three_interpolate`` with ``dist_recip``.
* ``roi_pool(xyz, box, extra, p)``: the box is enlarged by ``extra`` on every side (``h, w, l``
  grow by ``2 * extra``, the bottom moves down by ``extra``: ``y += extra``). A point is inside
  when, in the enlarged box's local frame (box3.rs ``to_local``, float64),
  ``|lx| <= l/2``, ``|lz| <= w/2`` and ``-h <= ly <= 0``. With ``cnt`` inside points (indices
  ascending) ``inside``: if ``cnt >= p`` the pooled indices are ``inside[(k * cnt) // p]`` for
  ``k = 0..p-1`` (evenly spread, integer arithmetic); if ``0 < cnt < p`` they are
  ``inside[k % cnt]`` (cyclic repetition); if ``cnt == 0`` they are all 0 and the ROI is marked
  empty (its outputs are discarded).
"""

from __future__ import annotations

import numpy as np

from . import geometry

THREE_NN_EPS = 1e-8


def _d2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared distances ``[..., A, B]`` between ``a [..., A, 3]`` and ``b [..., B, 3]``."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    d = a[..., :, None, 0] - b[..., None, :, 0]
    out = d * d
    for j in (1, 2):
        np.subtract(a[..., :, None, j], b[..., None, :, j], out=d)
        d *= d
        out += d
    return out


def fps(xyz: np.ndarray, m: int) -> np.ndarray:
    """Farthest point sampling of ``xyz [..., N, 3]``: indices ``[..., m]`` (batched)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    batch = xyz.shape[:-2]
    n = xyz.shape[-2]
    flat = xyz.reshape(-1, n, 3)
    b = flat.shape[0]
    out = np.zeros((b, m), dtype=np.int64)
    dist = np.full((b, n), np.inf)
    rows = np.arange(b)
    last = np.zeros(b, dtype=np.int64)
    for i in range(1, m):
        d = flat - flat[rows, last][:, None, :]
        d2 = d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]
        np.minimum(dist, d2, out=dist)
        last = np.argmax(dist, axis=1)  # first maximum = lowest index
        out[:, i] = last
    return out.reshape(*batch, m)


def ball_query(xyz: np.ndarray, centres: np.ndarray, radius: float, k: int) -> np.ndarray:
    """Ball query: ``[..., M, k]`` indices into ``xyz [..., N, 3]`` (batched)."""
    d2 = _d2(centres, xyz)  # [..., M, N]
    mask = d2 < float(radius) * float(radius)
    shape = mask.shape
    mask2 = mask.reshape(-1, shape[-1])
    cnt = np.cumsum(mask2, axis=1)
    take = mask2 & (cnt <= k)
    rows, cols = np.nonzero(take)  # row-major: ascending index within each row
    idx = np.zeros((mask2.shape[0], k), dtype=np.int64)
    idx[rows, cnt[rows, cols] - 1] = cols
    total = np.minimum(cnt[:, -1], k)
    first = idx[:, :1]
    pos = np.arange(k)[None, :]
    idx = np.where(pos < total[:, None], idx, first)  # pad with the first found (0 if none)
    idx = idx.reshape(*shape[:-1], k)
    return idx.astype(np.int64)


def three_nn(unknown: np.ndarray, known: np.ndarray):
    """Three nearest neighbours: ``(idx [..., n, 3] int64, weight [..., n, 3] float32)``."""
    d2 = _d2(unknown, known)
    if d2.shape[-1] < 3:
        raise ValueError("three_nn needs at least 3 known points")
    # Three rounds of argmin (first minimum = lowest index), masking each winner: the same as
    # a stable sort's first three, without sorting whole rows.
    d2 = d2.copy()
    picks = []
    for _ in range(3):
        j = np.argmin(d2, axis=-1)[..., None]
        picks.append(j)
        vals = np.take_along_axis(d2, j, axis=-1)
        np.put_along_axis(d2, j, np.inf, axis=-1)
        picks[-1] = (j, vals)
    idx = np.concatenate([p[0] for p in picks], -1)
    d2sel = np.concatenate([p[1] for p in picks], -1)
    dist = np.sqrt(d2sel)
    recip = 1.0 / (dist + THREE_NN_EPS)
    w = recip / recip.sum(-1, keepdims=True)
    return idx.astype(np.int64), w.astype(np.float32)


def roi_pool(xyz: np.ndarray, box: np.ndarray, extra: float, p: int):
    """ROI point pooling: ``(indices [p] int64, empty: bool)`` (see the module docs)."""
    big = geometry.enlarge(np.asarray(box, dtype=np.float64), extra)
    inside = np.nonzero(geometry.points_in_box(xyz, big))[0]
    cnt = len(inside)
    if cnt == 0:
        return np.zeros(p, dtype=np.int64), True
    k = np.arange(p, dtype=np.int64)
    if cnt >= p:
        return inside[(k * cnt) // p].astype(np.int64), False
    return inside[k % cnt].astype(np.int64), False


def roi_pool_many(xyz: np.ndarray, boxes: np.ndarray, extra: float, p: int):
    """``roi_pool`` for each box: ``(indices [R, p], empty [R])``."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    idx = np.zeros((len(boxes), p), dtype=np.int64)
    empty = np.zeros(len(boxes), dtype=bool)
    for r, b in enumerate(boxes):
        idx[r], empty[r] = roi_pool(xyz, b, extra, p)
    return idx, empty


def subsample_points(n_in: int, n: int) -> np.ndarray:
    """Deterministic point budget (inference): ``floor(i * n_in / n)`` for ``i < n`` when
    ``n_in >= n``, else ``i % n_in`` (cyclic repetition). ``n_in`` must be > 0."""
    i = np.arange(n, dtype=np.int64)
    if n_in >= n:
        return (i * n_in) // n
    return i % n_in


def subsample_points_range(depth: np.ndarray, n: int, keep_beyond: float) -> np.ndarray:
    """Range-aware deterministic point budget (config ``points.keep_beyond``): every point of
    ``depth >= keep_beyond`` (camera rect z, metres) is kept and the nearer ones are thinned by
    :func:`subsample_points` to fill the rest of the ``n``; indices ascending. When the far points
    alone fill ``n``, or there is no near point, :func:`subsample_points` runs over the far ones.
    ``depth`` must not be empty."""
    depth = np.asarray(depth, dtype=np.float64)  # compared in float64, as cu-infer does
    far = np.flatnonzero(depth >= keep_beyond)
    near = np.flatnonzero(~(depth >= keep_beyond))
    if len(far) >= n or len(near) == 0:
        return np.sort(far[subsample_points(len(far), n)])
    sel = near[subsample_points(len(near), n - len(far))]
    return np.sort(np.concatenate([sel, far]))
