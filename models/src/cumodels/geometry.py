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
    """Wraps angles into [-pi, pi) (numpy or torch)."""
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


def iou3d_matrix(a: np.ndarray, b: np.ndarray, bev_only: bool = False) -> np.ndarray:
    """3D (or BEV) IoU of every pair of boxes ``a [N, 7]``, ``b [M, 7]``."""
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


def nms_bev(boxes: np.ndarray, scores: np.ndarray, thresh: float, max_keep: int) -> np.ndarray:
    """Greedy rotated-BEV NMS: indices kept, best score first (ties: lower index first)."""
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 7)
    order = np.argsort(-np.asarray(scores), kind="stable")
    keep: list[int] = []
    for i in order:
        if len(keep) >= max_keep:
            break
        if keep:
            iou = iou3d_matrix(boxes[i : i + 1], boxes[keep], bev_only=True)[0]
            if np.any(iou > thresh):
                continue
        keep.append(int(i))
    return np.array(keep, dtype=np.int64)
