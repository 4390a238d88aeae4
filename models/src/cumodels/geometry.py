"""Boxes in KITTI's camera rect frame, exactly as crates/cu-core/src/box3.rs.

Camera rect frame: x right, y down, z forward (metres). A box is
``(x, y, z, h, w, l, ry)``: ``(x, y, z)`` is the centre of the *bottom* face, ``h`` the height
along -y, ``w`` the width, ``l`` the length (along the heading) and ``ry`` the rotation about the
camera y axis. With ``ry = 0`` the heading points along camera +x.

Corner order (the same table as box3.rs ``CORNER_SIGNS``), in the box's local frame (origin at
the bottom centre, local x along the heading, local y down)::

    index:      0      1      2      3      4      5      6      7
    local x:  +l/2   +l/2   -l/2   -l/2   +l/2   +l/2   -l/2   -l/2
    local y:    0      0      0      0     -h     -h     -h     -h
    local z:  +w/2   -w/2   -w/2   +w/2   +w/2   -w/2   -w/2   +w/2

A camera-frame corner is ``R(ry) @ local + location`` with
``R(ry) = [[cos, 0, sin], [0, 1, 0], [-sin, 0, cos]]``.

Every function here works on numpy arrays *or* torch tensors (``xp`` dispatch), so the losses
use the very same corner code as the data pipeline.
"""

from __future__ import annotations

import math

import numpy as np

#: (x / (l/2), top?, z / (w/2)) of each corner: box3.rs CORNER_SIGNS.
CORNER_SIGNS = (
    (1.0, 0.0, 1.0),
    (1.0, 0.0, -1.0),
    (-1.0, 0.0, -1.0),
    (-1.0, 0.0, 1.0),
    (1.0, 1.0, 1.0),
    (1.0, 1.0, -1.0),
    (-1.0, 1.0, -1.0),
    (-1.0, 1.0, 1.0),
)

#: Corner k of a box equals corner FLIP_PERM[k] of the same box turned by pi (ry + pi).
FLIP_PERM = (2, 3, 0, 1, 6, 7, 4, 5)


def _is_torch(a) -> bool:
    return type(a).__module__.startswith("torch")


def wrap_angle(a):
    """Wraps angles into [-pi, pi) (numpy or torch): ``(a + pi) mod 2 pi - pi`` with the
    floor modulo (result of the sign of 2 pi), in the input's precision.

    The one convention of the project, defined in crates/cu-core/src/angle.rs; the shared
    vectors ``models/testdata/angles.json`` (``python -m cumodels.testvectors --angles``) pin
    the two bit for bit in float64 and float32. Rounding can give exactly +pi when ``a + pi``
    is a hair below a multiple of 2 pi (both sides alike)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


def corners(boxes):
    """Corners ``[..., 8, 3]`` of boxes ``[..., 7]`` (numpy or torch), box3.rs order."""
    if _is_torch(boxes):
        import torch

        signs = torch.tensor(CORNER_SIGNS, dtype=boxes.dtype, device=boxes.device)
        stack, cos, sin = torch.stack, torch.cos, torch.sin
    else:
        boxes = np.asarray(boxes, dtype=np.float64)
        signs = np.array(CORNER_SIGNS, dtype=boxes.dtype)
        stack, cos, sin = np.stack, np.cos, np.sin
    x, y, z, h, w, l, ry = (boxes[..., i : i + 1] for i in range(7))
    lx = signs[:, 0] * l / 2  # [..., 8]
    ly = -signs[:, 1] * h
    lz = signs[:, 2] * w / 2
    c, s = cos(ry), sin(ry)
    cx = c * lx + s * lz + x
    cy = ly + y
    cz = -s * lx + c * lz + z
    return stack([cx, cy, cz], -1)


def flip_boxes(boxes):
    """The same boxes turned by pi (opposite heading)."""
    if _is_torch(boxes):
        import torch

        return torch.cat([boxes[..., :6], wrap_angle(boxes[..., 6:7] + math.pi)], -1)
    out = np.array(boxes, dtype=np.float64, copy=True)
    out[..., 6] = wrap_angle(out[..., 6] + math.pi)
    return out


def to_local(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Points ``[N, 3]`` in the box's local frame (box3.rs ``to_local``), float64."""
    d = np.asarray(points, dtype=np.float64) - np.asarray(box[:3], dtype=np.float64)
    c, s = math.cos(box[6]), math.sin(box[6])
    return np.stack([c * d[:, 0] - s * d[:, 2], d[:, 1], s * d[:, 0] + c * d[:, 2]], 1)


def enlarge(box: np.ndarray, extra: float) -> np.ndarray:
    """The box grown by ``extra`` metres on every side (bottom moves down by ``extra``)."""
    b = np.array(box, dtype=np.float64, copy=True)
    b[1] += extra
    b[3:6] += 2 * extra
    return b


def points_in_box(points: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Mask of points inside the box, boundaries included (see index_ops.roi_pool)."""
    lo = to_local(points, box)
    h, w, l = box[3], box[4], box[5]
    return (
        (np.abs(lo[:, 0]) <= l / 2)
        & (np.abs(lo[:, 2]) <= w / 2)
        & (lo[:, 1] <= 0.0)
        & (lo[:, 1] >= -h)
    )


# ---------------------------------------------------------------------------- BEV IoU and NMS


def bev_polygon(box: np.ndarray) -> np.ndarray:
    """(x, z) of bottom corners 0..3 (box3.rs ``bev_corners``)."""
    return corners(np.asarray(box, dtype=np.float64)[None])[0, :4][:, [0, 2]]


def _clip(subject: list, a: np.ndarray, b: np.ndarray) -> list:
    """Sutherland-Hodgman: keeps the part of ``subject`` left of the directed edge a->b
    (for a consistently oriented convex clip polygon; orientation is fixed by the caller)."""
    out = []
    n = len(subject)
    if n == 0:
        return out

    def side(p):
        return (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])

    for i in range(n):
        p, q = subject[i], subject[(i + 1) % n]
        sp, sq = side(p), side(q)
        if sp >= 0:
            out.append(p)
        if (sp >= 0) != (sq >= 0):
            t = sp / (sp - sq)
            out.append(p + t * (q - p))
    return out


def _area(poly) -> float:
    if len(poly) < 3:
        return 0.0
    p = np.asarray(poly)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def _ccw(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    signed = np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))
    return poly if signed > 0 else poly[::-1]


def bev_intersection(a: np.ndarray, b: np.ndarray) -> float:
    """Area of the intersection of two boxes' footprints in the x-z plane."""
    pa, pb = _ccw(bev_polygon(a)), _ccw(bev_polygon(b))
    poly = list(pa)
    for i in range(4):
        poly = _clip(poly, pb[i], pb[(i + 1) % 4])
        if not poly:
            return 0.0
    return _area(poly)


def iou3d_matrix_reference(a: np.ndarray, b: np.ndarray, bev_only: bool = False) -> np.ndarray:
    """3D (or BEV) IoU of every pair of boxes ``a [N, 7]``, ``b [M, 7]``: the slow, obviously
    correct pair-by-pair reference of :func:`iou3d_matrix` (kept for the tests)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    out = np.zeros((len(a), len(b)))
    if len(a) == 0 or len(b) == 0:
        return out
    ra = 0.5 * np.hypot(a[:, 4], a[:, 5])
    rb = 0.5 * np.hypot(b[:, 4], b[:, 5])
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 2] - b[None, :, 2])
    cand = np.argwhere(d < ra[:, None] + rb[None, :])
    for i, j in cand:
        inter = bev_intersection(a[i], b[j])
        if inter <= 0:
            continue
        if bev_only:
            union = a[i, 4] * a[i, 5] + b[j, 4] * b[j, 5] - inter
        else:
            # y down: the box spans [y - h, y].
            top = max(a[i, 1] - a[i, 3], b[j, 1] - b[j, 3])
            bot = min(a[i, 1], b[j, 1])
            inter = inter * max(0.0, bot - top)
            union = np.prod(a[i, 3:6]) + np.prod(b[j, 3:6]) - inter
        out[i, j] = inter / max(union, 1e-12)
    return out


def nms_bev_reference(boxes: np.ndarray, scores: np.ndarray, thresh: float, max_keep: int) -> np.ndarray:
    """Greedy rotated-BEV NMS on :func:`iou3d_matrix_reference`: the reference of :func:`nms_bev`."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    order = np.argsort(-np.asarray(scores), kind="stable")
    keep: list[int] = []
    for i in order:
        if len(keep) >= max_keep:
            break
        if keep:
            iou = iou3d_matrix_reference(boxes[i : i + 1], boxes[keep], bev_only=True)[0]
            if np.any(iou > thresh):
                continue
        keep.append(int(i))
    return np.array(keep, dtype=np.int64)


# ------------------------------------------------------- vectorised BEV / 3D IoU and NMS
#
# The same arithmetic as the reference above, for all candidate pairs at once: the same
# bounding-circle pre-filter (pairs it rejects are exactly 0 there too), the same corners, the
# same Sutherland-Hodgman clip of box a's footprint by the four edges of box b's (same side
# test, same intersection formula, same vertex order; the vertex capacity grows to whatever a
# stage needs, so no pair is ever truncated), the same union and height terms. Only the
# shoelace sum differs in its order of additions from the reference's ``np.dot`` (BLAS), so
# values agree to a few ulp (tests: <= 1e-9, in practice ~1e-16), and ``nms_bev`` re-decides
# pairs within 1e-9 of its threshold with the reference, so its keep list is the reference's.

#: Pairs per chunk in ``iou3d_matrix`` (bounds the temporaries: ~1.5 KB per pair).
PAIR_CHUNK = 32768
#: |IoU - thresh| at or below which ``nms_bev`` asks the reference for the decision.
NMS_BORDER = 1e-9


def bev_polygons(boxes: np.ndarray) -> np.ndarray:
    """Counter-clockwise (x, z) footprints ``[N, 4, 2]`` of boxes ``[N, 7]`` (``_ccw`` of
    ``bev_polygon`` of each box)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    poly = corners(boxes)[:, :4][:, :, [0, 2]]
    x, y = poly[..., 0], poly[..., 1]
    signed = (x * np.roll(y, -1, 1)).sum(1) - (y * np.roll(x, -1, 1)).sum(1)
    return np.where((signed > 0)[:, None, None], poly, poly[:, ::-1])


def _next_index(n: np.ndarray, cap: int) -> np.ndarray:
    k = np.arange(cap)[None, :]
    return np.where(k + 1 < n[:, None], k + 1, 0)


def _clip_all(subj: np.ndarray, n: np.ndarray, a: np.ndarray, b: np.ndarray):
    """One Sutherland-Hodgman stage for every pair: ``subj [P, C, 2]`` (first ``n [P]`` vertices
    valid) clipped to the left of ``a [P, 2] -> b [P, 2]``; returns (vertices, counts)."""
    P, C = subj.shape[:2]
    sx, sy = subj[..., 0], subj[..., 1]
    side = (b[:, 0] - a[:, 0])[:, None] * (sy - a[:, 1, None]) - (b[:, 1] - a[:, 1])[:, None] * (sx - a[:, 0, None])
    valid = np.arange(C)[None, :] < n[:, None]
    nxt = _next_index(n, C)
    sq = np.take_along_axis(side, nxt, 1)
    q = np.take_along_axis(subj, nxt[:, :, None], 1)
    pin = side >= 0
    ins = pin & valid
    cross = (pin != (sq >= 0)) & valid
    cnt = ins.astype(np.int64) + cross
    off = np.cumsum(cnt, 1) - cnt
    n_new = cnt.sum(1)
    out = np.zeros((P, max(int(n_new.max(initial=0)), 1), 2))
    rows = np.broadcast_to(np.arange(P)[:, None], (P, C))
    out[rows[ins], off[ins]] = subj[ins]
    if cross.any():
        sp, sqc, p, qc = side[cross], sq[cross], subj[cross], q[cross]
        t = sp / (sp - sqc)
        out[rows[cross], (off + ins)[cross]] = p + t[:, None] * (qc - p)
    return out, n_new


def _poly_area(poly: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Shoelace areas of ``poly [P, C, 2]`` with ``n`` valid vertices (0 below 3)."""
    P, C = poly.shape[:2]
    nxt = _next_index(n, C)
    x, y = poly[..., 0], poly[..., 1]
    valid = np.arange(C)[None, :] < n[:, None]
    s1 = np.where(valid, x * np.take_along_axis(y, nxt, 1), 0.0).sum(1)
    s2 = np.where(valid, y * np.take_along_axis(x, nxt, 1), 0.0).sum(1)
    return np.where(n >= 3, 0.5 * np.abs(s1 - s2), 0.0)


def bev_intersection_pairs(pa: np.ndarray, pb: np.ndarray) -> np.ndarray:
    """Intersection areas ``[P]`` of the ccw footprints ``pa [P, 4, 2]`` and ``pb [P, 4, 2]``
    (``bev_intersection`` of each pair)."""
    area = np.zeros(len(pa))
    idx = np.arange(len(pa))
    subj = np.array(pa, dtype=np.float64, copy=True)
    n = np.full(len(pa), 4, dtype=np.int64)
    for e in range(4):
        live = n > 0  # an emptied pair stays empty (the reference returns 0 at once)
        if not live.all():
            idx, subj, n = idx[live], subj[live], n[live]
            if len(idx) == 0:
                return area
        sub_b = pb[idx]
        subj, n = _clip_all(subj, n, sub_b[:, e], sub_b[:, (e + 1) % 4])
    area[idx] = _poly_area(subj, n)
    return area


def iou_pairs(a: np.ndarray, b: np.ndarray, pa: np.ndarray, pb: np.ndarray, bev_only: bool) -> np.ndarray:
    """IoU ``[P]`` of the box pairs ``a[k], b[k]`` (``[P, 7]``, footprints ``pa``, ``pb`` from
    :func:`bev_polygons`); no pre-filter here."""
    inter = bev_intersection_pairs(pa, pb)
    if bev_only:
        union = a[:, 4] * a[:, 5] + b[:, 4] * b[:, 5] - inter
    else:
        ta, tb = a[:, 1] - a[:, 3], b[:, 1] - b[:, 3]
        top = np.where(tb > ta, tb, ta)  # Python max / min, NaN-for-NaN as the reference
        bot = np.where(b[:, 1] < a[:, 1], b[:, 1], a[:, 1])
        dh = bot - top
        inter3 = inter * np.where(dh > 0.0, dh, 0.0)
        union = a[:, 3] * a[:, 4] * a[:, 5] + b[:, 3] * b[:, 4] * b[:, 5] - inter3
        inter = np.where(inter <= 0, inter, inter3)
    with np.errstate(divide="ignore", invalid="ignore"):
        val = inter / np.where(1e-12 > union, 1e-12, union)
    return np.where(inter <= 0, 0.0, val)


def _circle_candidates(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (i, j), row-major, whose bounding circles overlap (the reference's test)."""
    ra = 0.5 * np.hypot(a[:, 4], a[:, 5])
    rb = 0.5 * np.hypot(b[:, 4], b[:, 5])
    d = np.hypot(a[:, None, 0] - b[None, :, 0], a[:, None, 2] - b[None, :, 2])
    return np.nonzero(d < ra[:, None] + rb[None, :])


def iou3d_matrix(a: np.ndarray, b: np.ndarray, bev_only: bool = False) -> np.ndarray:
    """3D (or BEV) IoU of every pair of boxes ``a [N, 7]``, ``b [M, 7]`` (vectorised; equals
    :func:`iou3d_matrix_reference` to a few ulp)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 7)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 7)
    out = np.zeros((len(a), len(b)))
    if len(a) == 0 or len(b) == 0:
        return out
    ii, jj = _circle_candidates(a, b)
    if len(ii) == 0:
        return out
    pa, pb = bev_polygons(a), bev_polygons(b)
    for s in range(0, len(ii), PAIR_CHUNK):
        i, j = ii[s : s + PAIR_CHUNK], jj[s : s + PAIR_CHUNK]
        out[i, j] = iou_pairs(a[i], b[j], pa[i], pb[j], bev_only)
    return out


def bev_iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """BEV IoU of every pair (``iou3d_matrix(a, b, bev_only=True)``)."""
    return iou3d_matrix(a, b, bev_only=True)


def nms_bev(boxes: np.ndarray, scores: np.ndarray, thresh: float, max_keep: int) -> np.ndarray:
    """Greedy rotated-BEV NMS: indices kept, best score first (ties: lower index first).

    Same decisions as :func:`nms_bev_reference` (box ``j`` is dropped iff its BEV IoU with an
    earlier kept box, computed as ``iou(j, kept)``, exceeds ``thresh``), but each kept box
    suppresses all later candidates in one vectorised call."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    order = np.argsort(-np.asarray(scores), kind="stable")
    keep: list[int] = []
    if max_keep <= 0 or len(boxes) == 0:
        return np.array(keep, dtype=np.int64)
    poly = bev_polygons(boxes)
    ob = boxes[order]
    opoly = poly[order]
    r = 0.5 * np.hypot(ob[:, 4], ob[:, 5])
    alive = np.ones(len(order), dtype=bool)
    for p in range(len(order)):
        if not alive[p]:
            continue
        i = int(order[p])
        keep.append(i)
        if len(keep) >= max_keep:
            break
        rest = p + 1 + np.nonzero(alive[p + 1 :])[0]
        if len(rest) == 0:
            break
        d = np.hypot(ob[rest, 0] - ob[p, 0], ob[rest, 2] - ob[p, 2])
        rest = rest[d < r[rest] + r[p]]
        if len(rest) == 0:
            continue
        m = len(rest)
        iou = iou_pairs(ob[rest], np.broadcast_to(ob[p], (m, 7)), opoly[rest],
                        np.broadcast_to(opoly[p], (m, 4, 2)), bev_only=True)
        border = np.nonzero(np.abs(iou - thresh) <= NMS_BORDER)[0]
        for k in border:  # let the reference decide ties with the threshold
            iou[k] = iou3d_matrix_reference(ob[rest[k]][None], ob[p][None], bev_only=True)[0, 0]
        alive[rest[iou > thresh]] = False
    return np.array(keep, dtype=np.int64)
