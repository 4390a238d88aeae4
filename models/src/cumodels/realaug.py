"""Training data for real scans: several KITTI roots mixed in one epoch, and the augmentations
that close the gap between simulated and real frames.

* :class:`MixedDataset` — frames of several ``(root, split, repeat)`` sets, e.g. a simulated
  root and the 100 real train frames repeated 8 times per epoch.
* :class:`GtDatabase` + :func:`gt_sample` — PointRCNN / SECOND-style GT-box sampling: Car boxes
  with their points cut from real frames are pasted, at their own position (so their density
  matches their range), into other frames where they collide with no box of the frame (BEV
  overlap with any labelled or ignored box, or another pasted box); the frame's points inside a
  pasted box are removed first.
* :func:`object_dropout` — drops a random share of each GT box's points (sparse, dark or glassy
  cars; simulated cars are denser than real ones at range).
* :func:`beam_dropout` — removes whole laser rings (by elevation angle from the sensor), as a
  sparser or partly blind LiDAR would.
* :func:`point_dropout` — drops a random share of all points.

The augmentations go to every frame of the epoch, or (``--aug-sets``, :func:`parse_aug_sets`)
to the frames of some sets only: pasting real cars and dropping points on simulated frames
costs synthetic val AP, so the real sets alone are the usual choice.

Everything draws from the caller's ``numpy.random.Generator``, so a batch is reproducible from
its seed like the rest of :mod:`cumodels.train`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import geometry
from .config import NetConfig
from .data import Frame, KittiDataset


def parse_set(text: str) -> tuple[str, str, int]:
    """``ROOT[:SPLIT[:REPEAT]]`` -> (root, split, repeat); split defaults to ``train``."""
    parts = text.split(":")
    if len(parts) > 3:
        raise ValueError(f"{text!r}: expected ROOT[:SPLIT[:REPEAT]]")
    root = parts[0]
    split = parts[1] if len(parts) > 1 and parts[1] else "train"
    repeat = int(parts[2]) if len(parts) > 2 else 1
    if repeat < 1:
        raise ValueError(f"{text!r}: repeat must be >= 1")
    return root, split, repeat


class MixedDataset:
    """Frames of several KITTI sets; set ``k`` appears ``repeat_k`` times per epoch."""

    def __init__(self, sets: list[tuple[str, str, int]], cfg: NetConfig):
        self.sets = [KittiDataset(root, split, cfg) for root, split, _ in sets]
        self.index: list[tuple[int, int]] = []
        for k, (_, _, rep) in enumerate(sets):
            for _ in range(rep):
                self.index.extend((k, i) for i in range(len(self.sets[k])))
        self.cfg = cfg
        self.classes = cfg.classes
        self.ids = [self.sets[k].ids[i] for k, i in self.index]

    def __len__(self):
        return len(self.index)

    def load(self, i: int) -> Frame:
        k, j = self.index[i]
        return self.sets[k].load(j)

    def set_of(self, i: int) -> int:
        """The set (0 = the first of ``sets``) that frame ``i`` of the epoch comes from."""
        return self.index[i][0]


def set_of(ds, i: int) -> int:
    """The set frame ``i`` of ``ds`` comes from: :meth:`MixedDataset.set_of`, 0 for one dataset."""
    return ds.set_of(i) if isinstance(ds, MixedDataset) else 0


def parse_aug_sets(text: str, n_sets: int) -> frozenset[int] | None:
    """``--aug-sets``: ``all`` -> None (every frame), ``mix`` -> the ``--mix`` sets (1..n-1),
    or comma-separated set numbers (0 = ``--data``, 1.. = the ``--mix`` sets in order)."""
    t = text.strip()
    if t == "all":
        return None
    if t == "mix":
        if n_sets < 2:
            raise ValueError("--aug-sets mix: no --mix set is given")
        return frozenset(range(1, n_sets))
    try:
        out = frozenset(int(v) for v in t.split(","))
    except ValueError as e:
        raise ValueError(f"--aug-sets {text!r}: expected all, mix or set numbers such as 0,2") from e
    bad = sorted(k for k in out if not 0 <= k < n_sets)
    if bad:
        raise ValueError(f"--aug-sets {text!r}: set {bad[0]} does not exist (0..{n_sets - 1}: --data, then each --mix)")
    return out


@dataclass
class GtEntry:
    points: np.ndarray  # [n, 3] float32, camera rect
    intensity: np.ndarray  # [n] float32
    box: np.ndarray  # [7]
    frame: str


class GtDatabase:
    """Car boxes of real frames with the points inside them (enlarged by ``margin``)."""

    def __init__(self, entries: list[GtEntry]):
        self.entries = entries

    def __len__(self):
        return len(self.entries)

    @staticmethod
    def build(root: str | Path, split: str, cfg: NetConfig, min_points: int = 5, margin: float = 0.1) -> "GtDatabase":
        ds = KittiDataset(root, split, cfg)
        out = []
        for i in range(len(ds)):
            f = ds.load(i)
            for b in f.boxes:
                m = geometry.points_in_box(f.points, geometry.enlarge(b, margin))
                if m.sum() >= min_points:
                    out.append(GtEntry(f.points[m].copy(), f.intensity[m].copy(), b.copy(), f.id))
        return GtDatabase(out)


def _bev_overlaps(new: np.ndarray, others: np.ndarray) -> np.ndarray:
    """True per row of ``new`` [K, 7] that overlaps (BEV IoU > 0) any box of ``others``."""
    if len(others) == 0 or len(new) == 0:
        return np.zeros(len(new), bool)
    return (geometry.iou3d_matrix(new, others, bev_only=True) > 0).any(1)


def gt_sample(frame: Frame, db: GtDatabase, rng: np.random.Generator, target: int, margin: float = 0.1) -> Frame:
    """Pastes database boxes until the frame has ``target`` boxes of its classes (at most
    ``2 * target`` candidates are tried). A candidate is rejected when it overlaps (BEV) a box
    of the frame, an ignored box, or an accepted candidate, or when it comes from this frame."""
    need = target - len(frame.boxes)
    if need <= 0 or len(db) == 0:
        return frame
    cand = rng.choice(len(db), min(len(db), 2 * need), replace=False)
    taken = np.concatenate([frame.boxes.reshape(-1, 7), frame.ignore.reshape(-1, 7)])
    accepted: list[GtEntry] = []
    for c in cand:
        e = db.entries[int(c)]
        if e.frame == frame.id:
            continue
        grown = geometry.enlarge(e.box, margin)[None]
        if _bev_overlaps(grown, taken)[0]:
            continue
        accepted.append(e)
        taken = np.concatenate([taken, grown])
        if len(accepted) == need:
            break
    if not accepted:
        return frame
    keep = np.ones(len(frame.points), bool)
    for e in accepted:
        keep &= ~geometry.points_in_box(frame.points, geometry.enlarge(e.box, margin))
    pts = np.concatenate([frame.points[keep]] + [e.points for e in accepted]).astype(np.float32)
    inten = np.concatenate([frame.intensity[keep]] + [e.intensity for e in accepted]).astype(np.float32)
    boxes = np.concatenate([frame.boxes.reshape(-1, 7), np.stack([e.box for e in accepted])])
    return Frame(frame.id, pts, inten, boxes, frame.calib, frame.image_size, frame.ignore)


def _subset(frame: Frame, keep: np.ndarray) -> Frame:
    if keep.all() or keep.sum() == 0:
        return frame
    return Frame(frame.id, frame.points[keep], frame.intensity[keep], frame.boxes, frame.calib, frame.image_size,
                 frame.ignore)


def object_dropout(frame: Frame, rng: np.random.Generator, max_share: float) -> Frame:
    """Drops a share ``U(0, max_share)`` of the points of each GT box (at least 5 points stay)."""
    if max_share <= 0 or len(frame.boxes) == 0:
        return frame
    keep = np.ones(len(frame.points), bool)
    for b in frame.boxes:
        idx = np.nonzero(geometry.points_in_box(frame.points, b))[0]
        if len(idx) <= 5:
            continue
        k = min(len(idx) - 5, int(round(rng.uniform(0, max_share) * len(idx))))
        if k > 0:
            keep[rng.choice(idx, k, replace=False)] = False
    return _subset(frame, keep)


def sensor_origin(frame: Frame) -> np.ndarray:
    """The LiDAR's origin in the camera rect frame."""
    return frame.calib.velo_to_rect(np.zeros((1, 3)))[0]


def beam_dropout(frame: Frame, rng: np.random.Generator, prob: float, max_share: float,
                 beams: int = 64, fov_deg=(-24.8, 2.0)) -> Frame:
    """With probability ``prob``, removes a share ``U(0, max_share)`` of the laser rings; a
    point's ring is its elevation from the sensor, binned into ``beams`` equal bins over
    ``fov_deg`` (an HDL-64E's vertical field of view)."""
    if prob <= 0 or max_share <= 0 or rng.random() >= prob:
        return frame
    d = frame.points.astype(np.float64) - sensor_origin(frame)
    elev = np.degrees(np.arctan2(-d[:, 1], np.hypot(d[:, 0], d[:, 2])))
    lo, hi = fov_deg
    ring = np.clip(((elev - lo) / (hi - lo) * beams).astype(np.int64), 0, beams - 1)
    n_drop = int(round(rng.uniform(0, max_share) * beams))
    if n_drop == 0:
        return frame
    dropped = rng.choice(beams, n_drop, replace=False)
    return _subset(frame, ~np.isin(ring, dropped))


def point_dropout(frame: Frame, rng: np.random.Generator, max_share: float) -> Frame:
    """Drops a share ``U(0, max_share)`` of all points at random."""
    if max_share <= 0:
        return frame
    share = rng.uniform(0, max_share)
    return _subset(frame, rng.random(len(frame.points)) >= share)


@dataclass
class RealAug:
    """The real-scan augmentations of one training run (all off by default)."""

    db: GtDatabase | None = None
    gt_target: int = 0
    object_dropout: float = 0.0
    beam_prob: float = 0.0
    beam_share: float = 0.0
    point_dropout: float = 0.0

    def active(self) -> bool:
        return bool((self.db is not None and self.gt_target > 0) or self.object_dropout > 0
                    or (self.beam_prob > 0 and self.beam_share > 0) or self.point_dropout > 0)

    def __call__(self, frame: Frame, rng: np.random.Generator) -> Frame:
        """Applied to a frame before the global flip / rotation / scaling: GT sampling first
        (pasted boxes then drop points like the frame's own), then the dropouts."""
        if self.db is not None and self.gt_target > 0:
            frame = gt_sample(frame, self.db, rng, self.gt_target)
        frame = object_dropout(frame, rng, self.object_dropout)
        frame = beam_dropout(frame, rng, self.beam_prob, self.beam_share)
        return point_dropout(frame, rng, self.point_dropout)


def describe(aug: RealAug) -> dict:
    """What the run's meta.json records."""
    return {
        "gt_sampling": None if aug.db is None else {"boxes": len(aug.db), "target_per_frame": aug.gt_target},
        "object_dropout_max": aug.object_dropout,
        "beam_dropout": {"prob": aug.beam_prob, "max_share": aug.beam_share},
        "point_dropout_max": aug.point_dropout,
    }


__all__ = [
    "GtDatabase", "GtEntry", "MixedDataset", "RealAug", "beam_dropout", "describe", "gt_sample",
    "object_dropout", "parse_aug_sets", "parse_set", "point_dropout", "sensor_origin", "set_of",
]
