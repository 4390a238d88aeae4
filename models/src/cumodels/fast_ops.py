"""Fast index operations with results identical to :mod:`cumodels.index_ops` (the reference).

Same rules, same arithmetic (module doc of ``index_ops``): squared distances are computed in
float64 as ``dx*dx + dy*dy + dz*dz`` from float32 inputs, so every comparison sees the very same
numbers as the reference; only the *candidates* differ:

* ``fps``: the reference's O(N m) loop on contiguous per-axis float64 arrays with preallocated
  buffers (the reference works on strided ``[B, N, 3]`` arrays and allocates per step).
* ``ball_query``: a voxel grid with cell ``r * (1 + 1e-6)``; any point with ``d2 < r*r`` differs
  by less than ``r`` on every axis, so it lies in the centre's 3x3x3 block of cells. Candidates
  of the block get the exact ``d2``, the strict ``< r*r`` test, then are sorted by point index
  per centre (first ``k`` in index order, padding with the first found as the reference).
* ``three_nn``: a voxel grid with cell ``s * (1 + 1e-6)``; a row is accepted when its third
  smallest exact ``d2`` (ties by lower index, as the stable sort) is below ``s*s*(1 - 1e-9)``:
  then every known point outside the 3x3x3 block (some axis difference > s) is strictly
  farther, so neither a closer point nor a tie was missed. Rejected rows retry with ``2 s``
  and after five tries use the reference on those rows only.

Small problems (``N * M`` below ``SMALL``), batched inputs and non-finite coordinates go to the
reference. ``tests/test_fast_ops.py`` checks equality on realistic clouds and the shared vectors.
"""

from __future__ import annotations

import numpy as np

from . import index_ops

SMALL = 65536
_OFFS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], np.int64)
_BIG = np.iinfo(np.int64).max


def fps(xyz: np.ndarray, m: int) -> np.ndarray:
    """Farthest point sampling, identical to :func:`index_ops.fps`."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2:
        flat = xyz.reshape(-1, xyz.shape[-2], 3)
        if flat.shape[0] * flat.shape[1] * m <= SMALL * 64:
            return index_ops.fps(xyz, m)
        return np.stack([fps(f, m) for f in flat]).reshape(*xyz.shape[:-2], m)
    n = xyz.shape[0]
    p = np.asarray(xyz, dtype=np.float64)
    x, y, z = (np.ascontiguousarray(p[:, j]) for j in range(3))
    out = np.zeros(m, dtype=np.int64)
    dist = np.full(n, np.inf)
    d = np.empty(n)
    d2 = np.empty(n)
    sub, mul, add, mn = np.subtract, np.multiply, np.add, np.minimum
    last = 0
    for i in range(1, m):
        sub(x, x[last], out=d)
        mul(d, d, out=d2)
        sub(y, y[last], out=d)
        mul(d, d, out=d)
        add(d2, d, out=d2)
        sub(z, z[last], out=d)
        mul(d, d, out=d)
        add(d2, d, out=d2)
        mn(dist, d2, out=dist)
        last = int(dist.argmax())  # first maximum = lowest index
        out[i] = last
    return out


def _grid(points: np.ndarray, queries: np.ndarray, cell: float):
    """Cell keys of points (sorted, with the sort order) and the 27 neighbour keys of queries."""
    lo = np.minimum(points.min(0), queries.min(0))
    pc = np.floor((points - lo) / cell).astype(np.int64) + 1
    qc = np.floor((queries - lo) / cell).astype(np.int64) + 1
    dims = np.maximum(pc.max(0), qc.max(0)) + 2
    if float(dims[0]) * float(dims[1]) * float(dims[2]) > 2.0**62:
        return None
    key = (pc[:, 0] * dims[1] + pc[:, 1]) * dims[2] + pc[:, 2]
    order = np.argsort(key, kind="stable")
    qkey = (qc[:, 0] * dims[1] + qc[:, 1]) * dims[2] + qc[:, 2]
    nkey = (qkey[:, None] + ((_OFFS[:, 0] * dims[1] + _OFFS[:, 1]) * dims[2] + _OFFS[:, 2])[None, :]).reshape(-1)
    ncell = int(dims[0] * dims[1] * dims[2])
    if ncell <= 8 * 1024 * 1024:  # dense table of cell starts
        first = np.zeros(ncell + 1, np.int64)
        np.cumsum(np.bincount(key, minlength=ncell), out=first[1:])
        return order, first[nkey], first[nkey + 1]
    skey = key[order]
    return order, np.searchsorted(skey, nkey, "left"), np.searchsorted(skey, nkey, "right")


def _candidates(order, start, end, nq: int):
    """Flattened (query row, point index) pairs of every query's 27 cells, grouped by row."""
    cnt = end - start
    total = int(cnt.sum())
    per_row = cnt.reshape(nq, 27).sum(1)
    row = np.repeat(np.arange(nq, dtype=np.int64), per_row)
    seg0 = np.cumsum(cnt) - cnt
    pos = np.arange(total, dtype=np.int64) - np.repeat(seg0 - start, cnt)
    return row, order[pos], per_row


def _exact_d2(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a - b`` componentwise in float64, then ``dx*dx + dy*dy + dz*dz`` left to right."""
    d = a[:, 0] - b[:, 0]
    out = d * d
    d = a[:, 1] - b[:, 1]
    out += d * d
    d = a[:, 2] - b[:, 2]
    out += d * d
    return out


def ball_query(xyz: np.ndarray, centres: np.ndarray, radius: float, k: int) -> np.ndarray:
    """Ball query, identical to :func:`index_ops.ball_query`."""
    xyz, centres = np.asarray(xyz), np.asarray(centres)
    n, mq = xyz.shape[-2], centres.shape[-2]
    if xyz.ndim != 2 or centres.ndim != 2 or n * mq <= SMALL or not radius > 0:
        return index_ops.ball_query(xyz, centres, radius, k)
    p = np.asarray(xyz, dtype=np.float64)
    c = np.asarray(centres, dtype=np.float64)
    if not (np.isfinite(p).all() and np.isfinite(c).all()):
        return index_ops.ball_query(xyz, centres, radius, k)
    g = _grid(p, c, float(radius) * (1 + 1e-6))
    if g is None:
        return index_ops.ball_query(xyz, centres, radius, k)
    row, pid, _ = _candidates(*g, mq)
    d2 = _exact_d2(c[row], p[pid])
    hit = d2 < float(radius) * float(radius)
    key = np.sort(row[hit] * n + pid[hit])
    row, pid = key // n, key % n
    rs = np.searchsorted(row, np.arange(mq))
    rank = np.arange(len(row)) - rs[row]
    take = rank < k
    idx = np.zeros((mq, k), dtype=np.int64)
    idx[row[take], rank[take]] = pid[take]
    total = np.minimum(np.bincount(row, minlength=mq), k)
    pos = np.arange(k)[None, :]
    return np.where(pos < total[:, None], idx, idx[:, :1])


def _three_nn_pass(u: np.ndarray, kn: np.ndarray, s: float):
    """(idx [n,3], d2 [n,3], ok [n]) with the grid of cell s; rows not ok must be redone."""
    nq = len(u)
    g = _grid(kn, u, s * (1 + 1e-6))
    if g is None:
        return None
    row, kid, per_row = _candidates(*g, nq)
    d2 = _exact_d2(u[row], kn[kid])
    rs = np.cumsum(per_row) - per_row
    d2 = np.append(d2, np.inf)
    kid = np.append(kid, _BIG)
    rowx = np.append(row, nq - 1)
    idx = np.zeros((nq, 3), np.int64)
    val = np.zeros((nq, 3))
    for t in range(3):
        v = np.minimum.reduceat(d2, rs)
        j = np.minimum.reduceat(np.where(d2 == v[rowx], kid, _BIG), rs)
        idx[:, t], val[:, t] = j, v
        d2[kid == j[rowx]] = np.inf
    ok = (per_row >= 3) & (val[:, 2] < s * s * (1 - 1e-9))
    return idx, val, ok


def three_nn(unknown: np.ndarray, known: np.ndarray):
    """Three nearest neighbours + weights, identical to :func:`index_ops.three_nn`."""
    unknown, known = np.asarray(unknown), np.asarray(known)
    if unknown.ndim != 2 or known.ndim != 2 or len(unknown) * len(known) <= SMALL:
        return index_ops.three_nn(unknown, known)
    u = np.asarray(unknown, dtype=np.float64)
    kn = np.asarray(known, dtype=np.float64)
    if not (np.isfinite(u).all() and np.isfinite(kn).all()):
        return index_ops.three_nn(unknown, known)
    ext = np.maximum(kn.max(0) - kn.min(0), 1e-3)
    # First cell edge: a fraction of the mean spacing of a 3-D cloud of that extent (lidar clouds
    # are flat and dense near the sensor; rejected rows retry with a doubled edge).
    s = 0.3 * float(np.prod(ext) / len(kn)) ** (1 / 3)
    n = len(u)
    idx = np.zeros((n, 3), np.int64)
    d2 = np.zeros((n, 3))
    todo = np.arange(n)
    for _ in range(5):
        r = _three_nn_pass(u[todo], kn, s)
        if r is None:
            break
        i, v, ok = r
        idx[todo[ok]], d2[todo[ok]] = i[ok], v[ok]
        todo = todo[~ok]
        if len(todo) == 0:
            break
        s *= 2
    if len(todo):
        ri, _ = index_ops.three_nn(unknown[todo], known)
        idx[todo] = ri
        rk = kn[ri.reshape(-1)]
        d2[todo] = _exact_d2(np.repeat(u[todo], 3, axis=0), rk).reshape(-1, 3)
    dist = np.sqrt(d2)
    recip = 1.0 / (dist + index_ops.THREE_NN_EPS)
    w = recip / recip.sum(-1, keepdims=True)
    return idx, w.astype(np.float32)
