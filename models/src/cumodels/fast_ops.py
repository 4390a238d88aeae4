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

Native kernels: when a C compiler is there, the same rules are also compiled once into a
small shared library (``_NATIVE_SRC`` below, built with ``-ffp-contract=off`` so that every
``dx*dx + dy*dy + dz*dz`` is the float64 sum the reference computes, loaded with ctypes, cached in
``$CUMODELS_NATIVE_DIR`` or ``~/.cache/cumodels``). ``fps``, ``ball_query``, ``three_nn`` (also
batched), :func:`roi_pool_many` and :func:`points_in_boxes` use it for float32 inputs with finite
coordinates; anything else, no compiler, or ``CUMODELS_NATIVE=0`` keeps the numpy code above.
:func:`native` switches it off and on (the training benchmark's baseline path). The kernels use
the voxel-block bound of the numpy code: ball query scans the 3x3x3 block of cells of edge
``r(1+1e-6)``; three-NN grows the block (half-width ``h`` cells) until the third best ``d2`` is
below ``(h * cell)^2 (1 - 1e-9)`` (``h >= 1``) or the block covers the grid, ties by lower index.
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

/* Squared distance in float64, left to right, as index_ops (compiled with -ffp-contract=off). */
static inline double d2f(const float *a, const float *b) {
    double dx = (double)a[0] - (double)b[0];
    double dy = (double)a[1] - (double)b[1];
    double dz = (double)a[2] - (double)b[2];
    return dx * dx + dy * dy + dz * dz;
}

/* FPS of B clouds [B, N, 3]: out [B, m]. The points are cut into blocks of up to FPS_BLOCK
   points (spatially sorted); a block whose bounding box is at least its largest current
   distance away from the new centre cannot change (every d2 there is >= that bound, computed
   with the same monotone float64 rounding), so it is skipped. Each block keeps its largest
   distance and the lowest original index reaching it, which gives the reference's argmax
   (first maximum). */
#define FPS_BLOCK 32
static int cmp_key(const void *a, const void *b) {
    const int64_t *x = (const int64_t *)a, *y = (const int64_t *)b;
    return x[0] < y[0] ? -1 : x[0] > y[0] ? 1 : (x[1] < y[1] ? -1 : x[1] > y[1]);
}

void cu_fps(const float *xyz, int64_t B, int64_t N, int64_t m, int64_t *out) {
    int64_t nb = (N + FPS_BLOCK - 1) / FPS_BLOCK;
    double *px = malloc(sizeof(double) * N * 4), *py = px + N, *pz = py + N, *dist = pz + N;
    int64_t *orig = malloc(sizeof(int64_t) * N * 2), *key = malloc(sizeof(int64_t) * N * 2);
    double *bb = malloc(sizeof(double) * nb * 7);  /* min xyz, max xyz, max dist */
    int64_t *barg = malloc(sizeof(int64_t) * nb);
    int64_t *pos = malloc(sizeof(int64_t) * N);
    for (int64_t b = 0; b < B; b++) {
        const float *p = xyz + b * N * 3;
        int64_t *o = out + b * m;
        if (m > 0) o[0] = 0;
        if (m <= 1) continue;
        /* spatial order: cells of a coarse grid with about FPS_BLOCK points each (x, z major) */
        double lo[3] = {INFINITY, INFINITY, INFINITY}, hi[3] = {-INFINITY, -INFINITY, -INFINITY};
        for (int64_t j = 0; j < N; j++)
            for (int a = 0; a < 3; a++) { double v = p[j * 3 + a]; if (v < lo[a]) lo[a] = v; if (v > hi[a]) hi[a] = v; }
        double ext[3], vol = 1;
        for (int a = 0; a < 3; a++) { ext[a] = hi[a] - lo[a] > 1e-6 ? hi[a] - lo[a] : 1e-6; vol *= ext[a]; }
        double cell = cbrt(vol * FPS_BLOCK / (double)N);
        int64_t dims[3];
        for (int a = 0; a < 3; a++) { double d = floor(ext[a] / cell) + 1; dims[a] = d < 1024 ? (int64_t)d : 1024; }
        for (int64_t j = 0; j < N; j++) {
            int64_t c[3];
            for (int a = 0; a < 3; a++) {
                double f = floor(((double)p[j * 3 + a] - lo[a]) / cell);
                c[a] = f < 0 ? 0 : f >= dims[a] ? dims[a] - 1 : (int64_t)f;
            }
            key[j * 2] = (c[0] * dims[2] + c[2]) * dims[1] + c[1];
            key[j * 2 + 1] = j;
        }
        qsort(key, (size_t)N, sizeof(int64_t) * 2, cmp_key);
        for (int64_t t = 0; t < N; t++) {
            int64_t j = key[t * 2 + 1];
            orig[t] = j; pos[j] = t;
            px[t] = p[j * 3]; py[t] = p[j * 3 + 1]; pz[t] = p[j * 3 + 2];
            dist[t] = INFINITY;
        }
        for (int64_t k = 0; k < nb; k++) {
            double *q = bb + k * 7;
            for (int a = 0; a < 3; a++) { q[a] = INFINITY; q[3 + a] = -INFINITY; }
            for (int64_t t = k * FPS_BLOCK; t < N && t < (k + 1) * FPS_BLOCK; t++) {
                double v[3] = {px[t], py[t], pz[t]};
                for (int a = 0; a < 3; a++) { if (v[a] < q[a]) q[a] = v[a]; if (v[a] > q[3 + a]) q[3 + a] = v[a]; }
            }
            q[6] = INFINITY;
            barg[k] = 0;
        }
        int64_t last = 0;
        for (int64_t i = 1; i < m; i++) {
            int64_t tl = pos[last];
            double qx = px[tl], qy = py[tl], qz = pz[tl];
            for (int64_t k = 0; k < nb; k++) {
                double *q = bb + k * 7;
                double gx = q[0] - qx > 0 ? q[0] - qx : (qx - q[3] > 0 ? qx - q[3] : 0);
                double gy = q[1] - qy > 0 ? q[1] - qy : (qy - q[4] > 0 ? qy - q[4] : 0);
                double gz = q[2] - qz > 0 ? q[2] - qz : (qz - q[5] > 0 ? qz - q[5] : 0);
                if (gx * gx + gy * gy + gz * gz >= q[6]) continue;
                double best = -INFINITY;
                int64_t arg = INT64_MAX;
                int64_t t1 = (k + 1) * FPS_BLOCK < N ? (k + 1) * FPS_BLOCK : N;
                for (int64_t t = k * FPS_BLOCK; t < t1; t++) {
                    double dx = px[t] - qx, dy = py[t] - qy, dz = pz[t] - qz;
                    double d = dx * dx + dy * dy + dz * dz;
                    if (d < dist[t]) dist[t] = d;
                    if (dist[t] > best || (dist[t] == best && orig[t] < arg)) { best = dist[t]; arg = orig[t]; }
                }
                q[6] = best;
                barg[k] = arg;
            }
            double best = -INFINITY;
            int64_t arg = INT64_MAX;
            for (int64_t k = 0; k < nb; k++) {
                double v = bb[k * 7 + 6];
                if (v > best || (v == best && barg[k] < arg)) { best = v; arg = barg[k]; }
            }
            o[i] = arg;
            last = arg;
        }
    }
    free(px); free(orig); free(key); free(bb); free(barg); free(pos);
}

/* Grid of cells of edge `cell` over points and queries: cell of each (x, y, z) as integer
   coordinates + 1 (a one-cell margin), dims, and the points sorted by cell (stable, so
   ascending index within a cell). Returns 0 when the grid would be too large. */
typedef struct { double lo[3], cell; int64_t dims[3]; int64_t *start; int64_t *order; } Grid;

static int64_t cell_of(const Grid *g, const float *p, int64_t c[3]) {
    for (int a = 0; a < 3; a++) c[a] = (int64_t)floor(((double)p[a] - g->lo[a]) / g->cell) + 1;
    return (c[0] * g->dims[1] + c[1]) * g->dims[2] + c[2];
}

static int grid_build(Grid *g, const float *pts, int64_t n, const float *q, int64_t nq, double cell) {
    for (int a = 0; a < 3; a++) {
        double lo = INFINITY, hi = -INFINITY;
        for (int64_t j = 0; j < n; j++) { double v = pts[j * 3 + a]; if (v < lo) lo = v; if (v > hi) hi = v; }
        for (int64_t j = 0; j < nq; j++) { double v = q[j * 3 + a]; if (v < lo) lo = v; if (v > hi) hi = v; }
        g->lo[a] = lo;
        double span = floor((hi - lo) / cell) + 3;
        if (!(span < 1e7)) return 0;
        g->dims[a] = (int64_t)span;
    }
    g->cell = cell;
    double ncell = (double)g->dims[0] * (double)g->dims[1] * (double)g->dims[2];
    if (ncell > 4.0 * 1024 * 1024 && ncell > 8.0 * (double)(n + nq)) return 0;
    int64_t nc = g->dims[0] * g->dims[1] * g->dims[2];
    g->start = (int64_t *)calloc((size_t)nc + 1, sizeof(int64_t));
    g->order = (int64_t *)malloc((size_t)(n > 0 ? n : 1) * sizeof(int64_t));
    int64_t *key = (int64_t *)malloc((size_t)(n > 0 ? n : 1) * sizeof(int64_t));
    if (!g->start || !g->order || !key) { free(g->start); free(g->order); free(key); return 0; }
    int64_t c[3];
    for (int64_t j = 0; j < n; j++) { key[j] = cell_of(g, pts + j * 3, c); g->start[key[j] + 1]++; }
    for (int64_t i = 0; i < nc; i++) g->start[i + 1] += g->start[i];
    int64_t *fill = (int64_t *)malloc((size_t)nc * sizeof(int64_t));
    if (!fill) { free(g->start); free(g->order); free(key); return 0; }
    for (int64_t i = 0; i < nc; i++) fill[i] = g->start[i];
    for (int64_t j = 0; j < n; j++) g->order[fill[key[j]]++] = j;
    free(fill);
    free(key);
    return 1;
}

static void grid_free(Grid *g) { free(g->start); free(g->order); }

/* Keeps the k smallest point indices seen, ascending. */
static inline void keep_smallest(int64_t *buf, int64_t *cnt, int64_t k, int64_t j) {
    int64_t n = *cnt;
    if (n == k) { if (j >= buf[k - 1]) return; n = k - 1; }
    int64_t t = n;
    while (t > 0 && buf[t - 1] > j) { buf[t] = buf[t - 1]; t--; }
    buf[t] = j;
    *cnt = n + 1;
}

static void pad_row(int64_t *o, int64_t cnt, int64_t k) {
    int64_t first = cnt > 0 ? o[0] : 0;
    for (int64_t t = cnt; t < k; t++) o[t] = first;
}

/* Ball query of B problems: xyz [B, N, 3], centres [B, M, 3] -> out [B, M, k]. */
void cu_ball_query(const float *xyz, const float *cen, int64_t B, int64_t N, int64_t M,
                   double r2, double cell, int64_t k, int64_t grid_min, int64_t *out) {
    for (int64_t b = 0; b < B; b++) {
        const float *p = xyz + b * N * 3, *c = cen + b * M * 3;
        int64_t *ob = out + b * M * k;
        Grid g;
        int grid = N * M > grid_min && cell > 0 && grid_build(&g, p, N, c, M, cell);
        for (int64_t i = 0; i < M; i++) {
            int64_t *o = ob + i * k, cnt = 0;
            const float *q = c + i * 3;
            if (!grid) {
                for (int64_t j = 0; j < N && cnt < k; j++)
                    if (d2f(q, p + j * 3) < r2) o[cnt++] = j;
            } else {
                int64_t cc[3];
                cell_of(&g, q, cc);
                for (int64_t a = -1; a <= 1; a++)
                    for (int64_t bb = -1; bb <= 1; bb++)
                        for (int64_t e = -1; e <= 1; e++) {
                            int64_t key = ((cc[0] + a) * g.dims[1] + cc[1] + bb) * g.dims[2] + cc[2] + e;
                            for (int64_t t = g.start[key]; t < g.start[key + 1]; t++) {
                                int64_t j = g.order[t];
                                if (d2f(q, p + j * 3) < r2) keep_smallest(o, &cnt, k, j);
                            }
                        }
            }
            pad_row(o, cnt, k);
        }
        if (grid) grid_free(&g);
    }
}

/* (d2, j) lexicographic insertion into the 3 best: a stable sort's first three. */
static inline void keep3(double d, int64_t j, double *bd, int64_t *bi) {
    if (d > bd[2] || (d == bd[2] && j > bi[2])) return;
    int t = 2;
    while (t > 0 && (d < bd[t - 1] || (d == bd[t - 1] && j < bi[t - 1]))) { bd[t] = bd[t - 1]; bi[t] = bi[t - 1]; t--; }
    bd[t] = d;
    bi[t] = j;
}

/* Three-NN of B problems: unknown [B, n, 3], known [B, m, 3] (m >= 3) -> idx [B, n, 3],
   d2 [B, n, 3] (the weights are computed by the caller from d2, as the reference). */
void cu_three_nn(const float *unk, const float *kn, int64_t B, int64_t n, int64_t m, double cell,
                 int64_t grid_min, int64_t *idx, double *d2) {
    for (int64_t b = 0; b < B; b++) {
        const float *u = unk + b * n * 3, *kb = kn + b * m * 3;
        int64_t *ib = idx + b * n * 3;
        double *db = d2 + b * n * 3;
        Grid g;
        int grid = n * m > grid_min && cell > 0 && grid_build(&g, kb, m, u, n, cell);
        int64_t hmax = 0;
        if (grid) for (int a = 0; a < 3; a++) if (g.dims[a] > hmax) hmax = g.dims[a];
        for (int64_t i = 0; i < n; i++) {
            const float *q = u + i * 3;
            double bd[3] = {INFINITY, INFINITY, INFINITY};
            int64_t bi[3] = {INT64_MAX, INT64_MAX, INT64_MAX};
            if (!grid) {
                for (int64_t j = 0; j < m; j++) keep3(d2f(q, kb + j * 3), j, bd, bi);
            } else {
                int64_t cc[3];
                cell_of(&g, q, cc);
                for (int64_t h = 0;; h++) {
                    /* the shell of cells at Chebyshev distance h from the query's cell */
                    for (int64_t a = cc[0] - h; a <= cc[0] + h; a++) {
                        if (a < 0 || a >= g.dims[0]) continue;
                        for (int64_t bb = cc[1] - h; bb <= cc[1] + h; bb++) {
                            if (bb < 0 || bb >= g.dims[1]) continue;
                            int64_t edge = (a == cc[0] - h || a == cc[0] + h || bb == cc[1] - h || bb == cc[1] + h);
                            int64_t step = (edge || h == 0) ? 1 : 2 * h;
                            for (int64_t e = cc[2] - h; e <= cc[2] + h; e += step) {
                                if (e < 0 || e >= g.dims[2]) continue;
                                int64_t key = (a * g.dims[1] + bb) * g.dims[2] + e;
                                for (int64_t t = g.start[key]; t < g.start[key + 1]; t++) {
                                    int64_t j = g.order[t];
                                    keep3(d2f(q, kb + j * 3), j, bd, bi);
                                }
                            }
                        }
                    }
                    /* every known point outside the block lies h + 1 cells away or more on
                       some axis, so it differs by >= h * cell there (the query lies inside its
                       own cell): strictly farther than bd[2] when bd[2] < (h * cell)^2 */
                    double reach = (double)h * g.cell;
                    if ((h > 0 && bd[2] < reach * reach * (1 - 1e-9)) || h > hmax) break;
                }
            }
            for (int t = 0; t < 3; t++) { ib[i * 3 + t] = bi[t]; db[i * 3 + t] = bd[t]; }
        }
        if (grid) grid_free(&g);
    }
}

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

/* index_ops.roi_pool_many: out [R, P], empty [R]; buf: N int64 of scratch. */
void cu_roi_pool(const float *xyz, int64_t N, const double *boxes, int64_t R, double extra, int64_t P,
                 int64_t *out, uint8_t *empty, int64_t *buf) {
    for (int64_t r = 0; r < R; r++) {
        Box o = box_of(boxes + r * 7, extra);
        int64_t cnt = 0;
        for (int64_t j = 0; j < N; j++) if (inside(&o, xyz + j * 3)) buf[cnt++] = j;
        int64_t *q = out + r * P;
        empty[r] = cnt == 0;
        for (int64_t k = 0; k < P; k++) q[k] = cnt == 0 ? 0 : cnt >= P ? buf[(k * cnt) / P] : buf[k % cnt];
    }
}
"""

_native_lib: "ctypes.CDLL | None | bool" = False  # False: not tried yet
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
    lib.cu_fps.argtypes = [ptr, i64, i64, i64, ptr]
    lib.cu_ball_query.argtypes = [ptr, ptr, i64, i64, i64, f64, f64, i64, i64, ptr]
    lib.cu_three_nn.argtypes = [ptr, ptr, i64, i64, i64, f64, i64, ptr, ptr]
    lib.cu_points_in_boxes.argtypes = [ptr, i64, ptr, i64, f64, ptr]
    lib.cu_roi_pool.argtypes = [ptr, i64, ptr, i64, f64, i64, ptr, ptr, ptr]
    lib.cu_bn_relu_fwd.argtypes = [ptr, i64, i64, ptr, ptr, ptr]
    lib.cu_bn_relu_bwd.argtypes = [ptr, ptr, ptr, i64, i64, ptr, ptr, ptr, ptr, ptr, ptr, ptr]
    lib.cu_group_ext.argtypes = [ptr, i64, i64, i64, ptr, ptr, ptr]
    for f in (lib.cu_fps, lib.cu_ball_query, lib.cu_three_nn, lib.cu_points_in_boxes, lib.cu_roi_pool,
              lib.cu_bn_relu_fwd, lib.cu_bn_relu_bwd, lib.cu_group_ext):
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


def _f32(*arrays: np.ndarray) -> "list[np.ndarray] | None":
    """C-contiguous float32 copies of finite float32 arrays, or None (then use numpy)."""
    if not _native_on or _load_native() is None:
        return None
    out = []
    for a in arrays:
        if a.dtype != np.float32 or a.shape[-1:] != (3,) or not np.isfinite(a).all():
            return None
        out.append(np.ascontiguousarray(a))
    return out


def _p(a: np.ndarray) -> int:
    return a.ctypes.data


def _native_fps(xyz: np.ndarray, m: int) -> "np.ndarray | None":
    got = _f32(xyz)
    if got is None or xyz.ndim < 2:
        return None
    (x,) = got
    n = x.shape[-2]
    b = int(np.prod(x.shape[:-2], dtype=np.int64))
    out = np.zeros((b, m), np.int64)
    if n == 0 or b == 0:
        return None if m > 1 else out.reshape(*x.shape[:-2], m)
    _load_native().cu_fps(_p(x), b, n, m, _p(out))  # type: ignore[union-attr]
    return out.reshape(*x.shape[:-2], m)


def _native_ball_query(xyz: np.ndarray, centres: np.ndarray, radius: float, k: int) -> "np.ndarray | None":
    got = _f32(xyz, centres)
    if got is None or xyz.ndim != centres.ndim or xyz.shape[:-2] != centres.shape[:-2] or k < 1:
        return None
    x, c = got
    n, m = x.shape[-2], c.shape[-2]
    b = int(np.prod(x.shape[:-2], dtype=np.int64))
    out = np.zeros((b, m, k), np.int64)
    r = float(radius)
    cell = r * (1 + 1e-6) if r > 0 and math.isfinite(r) else 0.0
    _load_native().cu_ball_query(_p(x), _p(c), b, n, m, r * r, cell, k, SMALL, _p(out))  # type: ignore[union-attr]
    return out.reshape(*c.shape[:-1], k)


def _native_three_nn(unknown: np.ndarray, known: np.ndarray):
    got = _f32(unknown, known)
    if got is None or unknown.ndim != known.ndim or unknown.shape[:-2] != known.shape[:-2] or known.shape[-2] < 3:
        return None
    u, kn = got
    n, m = u.shape[-2], kn.shape[-2]
    b = int(np.prod(u.shape[:-2], dtype=np.int64))
    idx = np.zeros((b, n, 3), np.int64)
    d2 = np.zeros((b, n, 3))
    cell = 0.0
    if n * m > SMALL:
        k64 = kn.reshape(-1, 3).astype(np.float64)
        ext = np.maximum(k64.max(0) - k64.min(0), 1e-3)
        cell = float(np.prod(ext) / m) ** (1 / 3)
    _load_native().cu_three_nn(_p(u), _p(kn), b, n, m, cell, SMALL, _p(idx), _p(d2))  # type: ignore[union-attr]
    dist = np.sqrt(d2)  # the weights exactly as index_ops.three_nn
    recip = 1.0 / (dist + index_ops.THREE_NN_EPS)
    w = recip / recip.sum(-1, keepdims=True)
    return idx.reshape(*u.shape[:-1], 3), w.astype(np.float32).reshape(*u.shape[:-1], 3)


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
    boxes = np.ascontiguousarray(np.asarray(boxes, dtype=np.float64).reshape(-1, 7))
    got = _f32(np.asarray(xyz)) if len(boxes) and np.isfinite(boxes).all() else None
    if got is None:
        return index_ops.roi_pool_many(xyz, boxes, extra, p)
    (x,) = got
    idx = np.zeros((len(boxes), p), np.int64)
    empty = np.zeros(len(boxes), np.uint8)
    buf = np.empty(max(len(x), 1), np.int64)
    _load_native().cu_roi_pool(_p(x), len(x), _p(boxes), len(boxes), float(extra), p, _p(idx), _p(empty), _p(buf))  # type: ignore[union-attr]
    return idx, empty.view(bool)


def fps(xyz: np.ndarray, m: int) -> np.ndarray:
    """Farthest point sampling, identical to :func:`index_ops.fps`."""
    xyz = np.asarray(xyz)
    got = _native_fps(xyz, m)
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
    got = _native_ball_query(xyz, centres, radius, k)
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
    got = _native_three_nn(unknown, known)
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
