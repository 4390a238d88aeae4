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

Compiled code: FPS, ball query, three-NN and :func:`roi_pool_many` run cu-infer's Rust index
ops, the implementation ``cu detect`` runs, through ``cu_kitti.index_ops`` (the project's wheel,
``make wheel``), for float32 inputs with finite coordinates. :func:`points_in_boxes` (the labels'
inside tests) and ``fast_train``'s BatchNorm + ReLU and group-max kernels are a small C library
(``_NATIVE_SRC``, built once with ``-ffp-contract=off``, loaded with ctypes, cached in
``$CUMODELS_NATIVE_DIR`` or ``~/.cache/cumodels``). Without ``cu_kitti`` or a C compiler, or
with ``CUMODELS_NATIVE=0``, the numpy code above runs; :func:`native` switches both off and on
(the training benchmark's baseline path).
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import math
import os
import subprocess
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from . import geometry, index_ops

SMALL = 65536
_OFFS = np.array([(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)], np.int64)
_BIG = np.iinfo(np.int64).max


# ----------------------------------------------------------------------------- native kernels

_NATIVE_SRC = r"""
#include <math.h>
#include <stdint.h>
#include <stdlib.h>

/* Inside test of index_ops.roi_pool / geometry.points_in_box for the box enlarged by extra. */
typedef struct { double x, y, z, h, hw, hl, c, s; } Box;

static Box box_of(const double *b, double extra) {
    Box o;
    o.x = b[0]; o.y = b[1] + extra; o.z = b[2];
    o.h = b[3] + 2 * extra;
    o.hw = (b[4] + 2 * extra) / 2;
    o.hl = (b[5] + 2 * extra) / 2;
    o.c = cos(b[6]); o.s = sin(b[6]);
    return o;
}

static inline int inside(const Box *o, const float *p) {
    double dx = (double)p[0] - o->x, dy = (double)p[1] - o->y, dz = (double)p[2] - o->z;
    double lx = o->c * dx - o->s * dz;
    double lz = o->s * dx + o->c * dz;
    return fabs(lx) <= o->hl && fabs(lz) <= o->hw && dy <= 0.0 && dy >= -o->h;
}

void cu_points_in_boxes(const float *xyz, int64_t N, const double *boxes, int64_t G, double extra, uint8_t *mask) {
    for (int64_t g = 0; g < G; g++) {
        Box o = box_of(boxes + g * 7, extra);
        for (int64_t j = 0; j < N; j++) mask[g * N + j] = (uint8_t)inside(&o, xyz + j * 3);
    }
}

/* Training-mode BatchNorm + ReLU over rows x [n, C] (fast_train): out = relu(x * a + b) with
   a = gamma * invstd, b = beta - mean * a (ATen's form); the backward of both in two passes. */
void cu_bn_relu_fwd(const float *restrict x, int64_t n, int64_t C, const float *restrict a,
                    const float *restrict b, float *restrict out) {
    for (int64_t i = 0; i < n; i++) {
        const float *restrict xi = x + i * C;
        float *restrict oi = out + i * C;
        for (int64_t c = 0; c < C; c++) { float v = xi[c] * a[c] + b[c]; oi[c] = v < 0.0f ? 0.0f : v; }
    }
}

void cu_bn_relu_bwd(const float *restrict g, const float *restrict out, const float *restrict x, int64_t n,
                    int64_t C, const float *restrict mean, const float *restrict invstd,
                    const float *restrict gamma, float *restrict dx, float *restrict dgamma,
                    float *restrict dbeta, double *restrict acc) {
    double *restrict s1 = acc, *restrict s2 = acc + C;
    for (int64_t c = 0; c < C; c++) { s1[c] = 0; s2[c] = 0; }
    /* row blocks of float partial sums (vectorised), added into the double totals */
    float *restrict p1 = (float *)malloc(sizeof(float) * C * 5), *restrict p2 = p1 + C;
    float *restrict k0 = p2 + C, *restrict k1 = k0 + C, *restrict k2 = k1 + C;
    for (int64_t i0 = 0; i0 < n; i0 += 256) {
        int64_t i1 = i0 + 256 < n ? i0 + 256 : n;
        for (int64_t c = 0; c < C; c++) { p1[c] = 0; p2[c] = 0; }
        for (int64_t i = i0; i < i1; i++) {
            const float *restrict gi = g + i * C, *restrict oi = out + i * C, *restrict xi = x + i * C;
            for (int64_t c = 0; c < C; c++) {
                float gv = gi[c], xv = xi[c] - mean[c];
                float gm = oi[c] > 0.0f ? gv : 0.0f;
                p1[c] += gm;
                p2[c] += gm * xv;
            }
        }
        for (int64_t c = 0; c < C; c++) { s1[c] += p1[c]; s2[c] += p2[c]; }
    }
    for (int64_t c = 0; c < C; c++) {
        double is = invstd[c], ga = gamma[c];
        dbeta[c] = (float)s1[c];
        dgamma[c] = (float)(s2[c] * is);
        double m1 = ga * s1[c] / (double)n, m2 = ga * s2[c] * is / (double)n;
        /* dx = invstd (gamma gm - m1 - (x - mean) invstd m2) = k0 gm + k1 (x - mean) + k2 */
        k0[c] = (float)(is * ga);
        k1[c] = (float)(-is * is * m2);
        k2[c] = (float)(-is * m1);
    }
    for (int64_t i = 0; i < n; i++) {
        const float *restrict gi = g + i * C, *restrict oi = out + i * C, *restrict xi = x + i * C;
        float *restrict di = dx + i * C;
        for (int64_t c = 0; c < C; c++) {
            float gv = gi[c], xv = xi[c] - mean[c];
            float gm = oi[c] > 0.0f ? gv : 0.0f;
            di[c] = k0[c] * gm + k1[c] * xv + k2[c];
        }
    }
    free(p1);
}

/* Per group g and channel c of y [G, K, C]: the largest value over k (the smallest where
   neg[c]) and the first k reaching it (fast_train's BatchNorm + ReLU + max). */
void cu_group_ext(const float *restrict y, int64_t G, int64_t K, int64_t C, const uint8_t *restrict neg,
                  float *restrict ext, int64_t *restrict idx) {
    for (int64_t g = 0; g < G; g++) {
        const float *restrict yg = y + g * K * C;
        float *restrict e = ext + g * C;
        int64_t *restrict ix = idx + g * C;
        for (int64_t c = 0; c < C; c++) { e[c] = neg[c] ? -yg[c] : yg[c]; ix[c] = 0; }
        for (int64_t k = 1; k < K; k++) {
            const float *restrict yk = yg + k * C;
            for (int64_t c = 0; c < C; c++) {
                float v = neg[c] ? -yk[c] : yk[c];
                int better = v > e[c];
                e[c] = better ? v : e[c];
                ix[c] = better ? k : ix[c];
            }
        }
        for (int64_t c = 0; c < C; c++) if (neg[c]) e[c] = -e[c];
    }
}
"""

_native_lib: "ctypes.CDLL | None | bool" = False  # False: not tried yet
_rust_mod = False  # cu_kitti.index_ops, None without it; False: not tried yet
_native_on = os.environ.get("CUMODELS_NATIVE", "1") != "0"


def _native_dir() -> Path:
    env = os.environ.get("CUMODELS_NATIVE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "cumodels"


def _load_native() -> "ctypes.CDLL | None":
    """The compiled kernels (built on first use), or None without a working C compiler."""
    global _native_lib
    if _native_lib is not False:
        return _native_lib  # type: ignore[return-value]
    _native_lib = None
    base = ["-O3", "-fPIC", "-shared", "-ffp-contract=off", "-fno-fast-math", "-std=c99"]
    d = _native_dir()
    lib = None
    for flags in (base + ["-march=native"], base):  # the local CPU's vector width, else baseline
        tag = hashlib.sha256((_NATIVE_SRC + " ".join(flags)).encode()).hexdigest()[:16]
        so = d / f"cu_fast_ops-{tag}.so"
        try:
            if not so.exists():
                d.mkdir(parents=True, exist_ok=True)
                with tempfile.TemporaryDirectory(dir=d) as tmp:
                    src = Path(tmp) / "k.c"
                    src.write_text(_NATIVE_SRC)
                    out = Path(tmp) / "k.so"
                    cc = os.environ.get("CC", "cc")
                    subprocess.run([cc, *flags, "-o", str(out), str(src), "-lm"], check=True, capture_output=True,
                                   timeout=120)
                    os.replace(out, so)
            lib = ctypes.CDLL(str(so))
            break
        except (OSError, subprocess.SubprocessError):
            continue
    if lib is None:
        return None
    i64, f64, ptr = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p
    lib.cu_points_in_boxes.argtypes = [ptr, i64, ptr, i64, f64, ptr]
    lib.cu_bn_relu_fwd.argtypes = [ptr, i64, i64, ptr, ptr, ptr]
    lib.cu_bn_relu_bwd.argtypes = [ptr, ptr, ptr, i64, i64, ptr, ptr, ptr, ptr, ptr, ptr, ptr]
    lib.cu_group_ext.argtypes = [ptr, i64, i64, i64, ptr, ptr, ptr]
    for f in (lib.cu_points_in_boxes, lib.cu_bn_relu_fwd, lib.cu_bn_relu_bwd, lib.cu_group_ext):
        f.restype = None
    _native_lib = lib
    return lib


def native_lib() -> "ctypes.CDLL | None":
    """The loaded kernels when switched on (:func:`native`), else None."""
    return _load_native() if _native_on else None


def native_available() -> bool:
    """Whether the native kernels are compiled and loaded (switched on or not)."""
    return _load_native() is not None


@contextlib.contextmanager
def native(enabled: bool) -> Iterator[None]:
    """Within the block the native kernels are used (``True``) or not (``False``: the numpy code,
    i.e. the baseline path of ``bench_train``)."""
    global _native_on
    old = _native_on
    _native_on = enabled
    try:
        yield
    finally:
        _native_on = old


def _contiguous_points(arrays, load) -> "list[np.ndarray] | None":
    """C-contiguous copies of finite float32 ``[..., N, 3]`` arrays for compiled code, or None
    (then numpy): switched off (:func:`native`), ``load()`` (the code's loader) gives None,
    another dtype or shape, or non-finite values."""
    if not _native_on or load() is None:
        return None
    out = []
    for a in arrays:
        if a.dtype != np.float32 or a.ndim < 1 or a.shape[-1:] != (3,) or not np.isfinite(a).all():
            return None
        out.append(np.ascontiguousarray(a))
    return out


def _f32(*arrays: np.ndarray) -> "list[np.ndarray] | None":
    """:func:`_contiguous_points` for the C kernels."""
    return _contiguous_points(arrays, _load_native)


def _p(a: np.ndarray) -> int:
    return a.ctypes.data


def _load_rust():
    """cu-infer's index ops (``cu_kitti.index_ops``, the Rust code ``cu detect`` runs), or None
    when the ``cu_kitti`` wheel is not installed (``make wheel``)."""
    global _rust_mod
    if _rust_mod is False:
        try:
            from cu_kitti import index_ops as mod
        except ImportError:
            mod = None
        _rust_mod = mod
    return _rust_mod


def rust_available() -> bool:
    """Whether cu-infer's index ops are importable (switched on or not)."""
    return _load_rust() is not None


def _rust_inputs(*arrays: np.ndarray) -> "list[np.ndarray] | None":
    """:func:`_contiguous_points` for the Rust ops (clouds ``[..., N, 3]``, at least 2-D)."""
    if any(a.ndim < 2 for a in arrays):
        return None
    return _contiguous_points(arrays, _load_rust)


def _rust_fps(xyz: np.ndarray, m: int) -> "np.ndarray | None":
    got = _rust_inputs(xyz)
    if got is None or xyz.shape[-2] == 0:
        return None
    return _load_rust().fps(got[0], int(m))  # type: ignore[union-attr]


def _rust_ball_query(xyz: np.ndarray, centres: np.ndarray, radius: float, k: int) -> "np.ndarray | None":
    r = float(radius)
    got = _rust_inputs(xyz, centres)
    if got is None or xyz.shape[:-2] != centres.shape[:-2] or k < 1 or not (math.isfinite(r) and r >= 0):
        return None
    return _load_rust().ball_query(got[0], got[1], r, int(k))  # type: ignore[union-attr]


def _rust_three_nn(unknown: np.ndarray, known: np.ndarray):
    got = _rust_inputs(unknown, known)
    if got is None or unknown.shape[:-2] != known.shape[:-2] or known.shape[-2] < 3:
        return None
    return _load_rust().three_nn(got[0], got[1])  # type: ignore[union-attr]


def points_in_boxes(points: np.ndarray, boxes: np.ndarray, extra: float = 0.0) -> np.ndarray:
    """``[G, N]`` masks: ``geometry.points_in_box(points, geometry.enlarge(b, extra))`` of each box
    (``extra == 0``: of the box itself)."""
    boxes = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 7))
    got = _f32(np.asarray(points)) if len(boxes) and np.isfinite(boxes).all() else None
    if got is None:
        big = [b if extra == 0 else geometry.enlarge(b, extra) for b in boxes]
        return np.array([geometry.points_in_box(points, b) for b in big], dtype=bool).reshape(len(boxes), len(points))
    (p,) = got
    mask = np.zeros((len(boxes), len(p)), np.uint8)
    _load_native().cu_points_in_boxes(_p(p), len(p), _p(boxes), len(boxes), float(extra), _p(mask))  # type: ignore[union-attr]
    return mask.view(bool)


def roi_pool_many(xyz: np.ndarray, boxes: np.ndarray, extra: float, p: int):
    """:func:`index_ops.roi_pool_many`, identical: ``(indices [R, p], empty [R])``."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    xyz = np.asarray(xyz)
    got = _rust_inputs(xyz) if xyz.ndim == 2 and len(boxes) and np.isfinite(boxes).all() else None
    if got is None or not (math.isfinite(extra) and extra >= 0):
        return index_ops.roi_pool_many(xyz, boxes, extra, p)
    return _load_rust().roi_pool_many(got[0], boxes.tolist(), float(extra), int(p))  # type: ignore[union-attr]


def fps(xyz: np.ndarray, m: int) -> np.ndarray:
    """Farthest point sampling, identical to :func:`index_ops.fps`."""
    xyz = np.asarray(xyz)
    got = _rust_fps(xyz, m)
    if got is not None:
        return got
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
    got = _rust_ball_query(xyz, centres, radius, k)
    if got is not None:
        return got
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
    got = _rust_three_nn(unknown, known)
    if got is not None:
        return got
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
