"""KITTI-layout data (the layout is :mod:`cumodels.layout`): scans, calibs and labels of a split;
an optional image (its size bounds the FOV crop, else ``points.image_size`` of the config).

Points go velodyne -> camera rect (``R0_rect @ Tr_velo_to_cam``), are cropped to the image
(depth > 0, projection with P2 inside ``[0, W) x [0, H)``) and to ``points.area_{x,y,z}``.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import geometry
from .config import Aug, NetConfig
from .layout import KittiRoot


@dataclass
class Calib:
    P2: np.ndarray  # [3, 4]
    R0: np.ndarray  # [3, 3]
    V2C: np.ndarray  # [3, 4]

    @staticmethod
    def read(path: Path) -> "Calib":
        vals: dict[str, np.ndarray] = {}
        for n, line in enumerate(Path(path).read_text().splitlines(), 1):
            if ":" not in line:
                continue
            key, rest = line.split(":", 1)
            try:
                vals[key.strip()] = np.array([float(v) for v in rest.split()], dtype=np.float64)
            except ValueError as e:
                raise ValueError(f"{path}:{n}: bad number in {key}") from e
        for need in ("P2", "R0_rect", "Tr_velo_to_cam"):
            if need not in vals:
                raise ValueError(f"{path}: calib has no {need}")
        return Calib(
            vals["P2"].reshape(3, 4), vals["R0_rect"].reshape(3, 3), vals["Tr_velo_to_cam"].reshape(3, 4)
        )

    def velo_to_rect(self, pts: np.ndarray) -> np.ndarray:
        return (np.asarray(pts, np.float64) @ self.V2C[:, :3].T + self.V2C[:, 3]) @ self.R0.T

    def project(self, rect: np.ndarray):
        """Image (u, v) and depth of rect points ``[N, 3]``."""
        h = np.concatenate([rect, np.ones((len(rect), 1))], 1) @ self.P2.T
        depth = h[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = h[:, :2] / depth[:, None]
        return uv, depth


@dataclass
class Object:
    cls: str
    trunc: float
    occ: int
    alpha: float
    bbox: np.ndarray
    box: np.ndarray  # (x, y, z, h, w, l, ry)


def read_labels(path: Path) -> list[Object]:
    out = []
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        f = line.split()
        if not f:
            continue
        if len(f) not in (15, 16):
            raise ValueError(f"{path}:{n}: a label line needs 15 fields (16 with score), got {len(f)}")
        v = [float(x) for x in f[1:15]]
        h, w, l, x, y, z, ry = v[7:14]
        out.append(Object(f[0], v[0], int(v[1]), v[2], np.array(v[3:7]), np.array([x, y, z, h, w, l, ry])))
    return out


def read_velodyne(path: Path) -> np.ndarray:
    raw = Path(path).read_bytes()
    if len(raw) % 16:
        raise ValueError(f"{path}: size {len(raw)} is not a multiple of 16 (float32 x y z r)")
    pts = np.frombuffer(raw, dtype=np.float32).reshape(-1, 4)
    if not np.isfinite(pts).all():
        raise ValueError(f"{path}: non-finite coordinates")
    return pts


def png_size(path: Path):
    with open(path, "rb") as f:
        head = f.read(24)
    if head[:8] != b"\x89PNG\r\n\x1a\n":
        raise ValueError(f"{path}: not a PNG")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def fov_mask(cfg: NetConfig, calib: Calib, rect: np.ndarray, image_size) -> np.ndarray:
    p = cfg.points
    uv, depth = calib.project(rect)
    w, h = image_size
    m = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    for ax, (lo, hi) in enumerate((p.area_x, p.area_y, p.area_z)):
        m &= (rect[:, ax] >= lo) & (rect[:, ax] <= hi)
    return m


@dataclass
class Frame:
    id: str
    points: np.ndarray  # [N, 3] float32, camera rect, FOV-cropped
    intensity: np.ndarray  # [N] float32
    boxes: np.ndarray  # [G, 7] float64 of the configured classes
    calib: Calib
    image_size: tuple
    ignore: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))  # e.g. Van, DontCare


class KittiDataset:
    """Frames of one split; ``load(i)`` gives a :class:`Frame` (no augmentation)."""

    def __init__(self, root, split: str, cfg: NetConfig, require_labels: bool = True):
        self.root = Path(root)
        self.layout = KittiRoot(root)
        self.cfg = cfg
        self.require_labels = require_labels
        self.ids = self.layout.read_split(split)
        self.classes = cfg.classes

    def __len__(self):
        return len(self.ids)

    def load(self, i: int) -> Frame:
        fid = self.ids[i]
        k = self.layout
        calib = Calib.read(k.calib(fid))
        raw = read_velodyne(k.velodyne(fid))
        rect = calib.velo_to_rect(raw[:, :3])
        img = k.image(fid)
        size = png_size(img) if img.exists() else tuple(self.cfg.points.image_size)
        m = fov_mask(self.cfg, calib, rect, size)
        boxes, ignore = np.zeros((0, 7)), np.zeros((0, 7))
        lab = k.label(fid)
        if lab.exists() or self.require_labels:
            objs = read_labels(lab)
            boxes = np.array([o.box for o in objs if o.cls in self.classes]).reshape(-1, 7)
            ignore = np.array([o.box for o in objs if o.cls in ("Van", "DontCare") and o.box[3] > 0]).reshape(-1, 7)
        return Frame(fid, rect[m].astype(np.float32), raw[m, 3].copy(), boxes, calib, size, ignore)


def augment(frame: Frame, aug: Aug, rng: np.random.Generator) -> Frame:
    """Seeded flip (x -> -x), rotation about the camera y axis and global scaling."""
    pts = frame.points.astype(np.float64)
    boxes = frame.boxes.copy()
    ign = frame.ignore.copy()

    if aug.flip and rng.random() < 0.5:
        pts[:, 0] = -pts[:, 0]
        for b in (boxes, ign):
            b[:, 0] = -b[:, 0]
            b[:, 6] = geometry.wrap_angle(math.pi - b[:, 6])
    rot = math.radians(aug.rot_range_deg)
    if rot > 0:
        a = rng.uniform(-rot, rot)
        c, s = math.cos(a), math.sin(a)
        R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        pts = pts @ R.T
        for b in (boxes, ign):
            b[:, :3] = b[:, :3] @ R.T
            b[:, 6] = geometry.wrap_angle(b[:, 6] + a)
    lo, hi = aug.scale
    if hi > lo:
        k = rng.uniform(lo, hi)
        pts = pts * k
        for b in (boxes, ign):
            b[:, :6] *= k
    return Frame(frame.id, pts.astype(np.float32), frame.intensity, boxes, frame.calib, frame.image_size, ign)


def write_kitti_results(path: Path, boxes: np.ndarray, scores: np.ndarray, calib: Calib, image_size, cls="Car"):
    """One KITTI result file (16 fields: ``type trunc occ alpha x1 y1 x2 y2 h w l x y z ry score``);
    the 2D box projects the corners with P2, clipped to the image. Written atomically."""
    lines = []
    w_img, h_img = image_size
    for b, s in zip(np.asarray(boxes).reshape(-1, 7), np.asarray(scores).reshape(-1)):
        c = geometry.corners(b[None])[0]
        uv, depth = calib.project(c)
        if (depth <= 0).any():
            continue
        x1, y1 = np.clip(uv.min(0), 0, [w_img - 1, h_img - 1])
        x2, y2 = np.clip(uv.max(0), 0, [w_img - 1, h_img - 1])
        alpha = geometry.wrap_angle(b[6] - math.atan2(b[0], b[2]))
        x, y, z, h, w, l, ry = b
        lines.append(
            f"{cls} -1 -1 {alpha:.4f} {x1:.2f} {y1:.2f} {x2:.2f} {y2:.2f} "
            f"{h:.4f} {w:.4f} {l:.4f} {x:.4f} {y:.4f} {z:.4f} {geometry.wrap_angle(ry):.4f} {s:.4f}"
        )
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(l + "\n" for l in lines))
    tmp.replace(path)
