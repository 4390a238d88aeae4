"""Stage-2 training from cached stage-1 outputs (``train.py --rcnn-cache DIR``).

With a frozen RPN, what the RCNN consumes from stage 1 for one augmented *view* of a frame is
fixed: the sampled points, their RPN features and scores, the NMS'd training proposals and the
view's (augmented) GT boxes. A view is drawn exactly as a training batch draws a frame (real-scan
augmentation, ``data.augment``, the point budget of ``rpn_sample``) from the generator
``default_rng([seed, 0x5243, frame index, view])``; epoch ``e`` uses view ``e % views`` of each
frame. The view is computed once (RPN forward + ``train.proposals``, the very functions of
``train.rcnn_batch``) and written to ``DIR/<rpn hash>-<config hash>/<set>-<frame id>-v<view>.npz``;
later epochs (and later runs on the same RPN, e.g. the other stage-2 losses) read it.

What stays at train time, per batch, with its own generator ``default_rng([seed, epoch, rank, j,
0x5243])``: ROI sampling with GT jitter (``train.sample_rois``), ROI pooling and the RCNN's index
ops (``pipeline.rcnn_inputs``), batched exactly as ``train.rcnn_batch`` does. So a step on a view
is the baseline's step on that augmented frame; what differs from the baseline is the stream of
frame augmentations (``views`` fixed draws per frame instead of a fresh one every epoch, as
PointRCNN's offline RCNN training keeps one RPN pass per frame) and the ROI generator's seed.

Compact storage: only the points that ROI pooling can reach are kept, those inside a proposal
enlarged by ``pool_extra_width`` or a GT box enlarged by ``pool_extra_width + GT_MARGIN`` (the
jittered GT copies lie there unless the jitter is many sigmas). Pooling keeps the points'
order, so the pooled points are the same; a ROI that is neither a stored proposal nor inside
its margin makes that view be recomputed in full (exact, just slower).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from . import fast_ops, geometry, realaug
from .config import NetConfig
from .data import augment
from .schema import to_json

#: metres added around each GT box (beyond ``pool_extra_width``) when choosing the stored points
GT_MARGIN = 2.5
_VIEW_TAG = 0x5243  # "RC"


def rpn_digest(rpn: torch.nn.Module) -> str:
    """sha256 of the RPN's weights and buffers (names, dtypes, shapes, bytes)."""
    h = hashlib.sha256()
    for k, v in sorted(rpn.state_dict().items()):
        t = v.detach().cpu().contiguous()
        h.update(f"{k}:{t.dtype}:{tuple(t.shape)}".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def cfg_digest(cfg: NetConfig, extra: "dict | None" = None) -> str:
    """sha256 of what a view depends on besides the RPN: points, rpn, the augmentation and the
    pool width (``extra``: e.g. the real-scan augmentation's settings)."""
    key = {"points": to_json(cfg.points), "rpn": to_json(cfg.rpn), "aug": to_json(cfg.train.aug),
           "pool": cfg.rcnn.pool_extra_width, "margin": GT_MARGIN, "extra": extra or {}}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()


@dataclass
class View:
    """The frozen stage 1's outputs on one augmented view of a frame."""

    points: np.ndarray  # [n, 3] float32 (the kept points, in their sampled order)
    features: np.ndarray  # [n, C] float32
    scores: np.ndarray  # [n] float32, sigmoid of the RPN's logit
    proposals: np.ndarray  # [K, 7] float64, train-mode NMS
    boxes: np.ndarray  # [G, 7] float64, the view's GT boxes
    full: bool  # every sampled point kept (recomputed views)


def draw_view(cfg: NetConfig, ds, i: int, view: int, seed: int, real: "realaug.RealAug | None" = None,
              aug_sets: "frozenset[int] | None" = None):
    """Frame ``i``'s augmented view ``view`` and its ``rpn_sample`` (the draws of ``EpochBatches``)."""
    rng = np.random.default_rng([seed, _VIEW_TAG, i, view])
    f = ds.load(int(i))
    if real is not None and real.active() and (aug_sets is None or realaug.set_of(ds, int(i)) in aug_sets):
        f = real(f, rng)
    f = augment(f, cfg.train.aug, rng)
    from .train import rpn_sample  # train imports this module

    return f, rpn_sample(cfg, f, rng)


@torch.no_grad()
def compute_view(cfg: NetConfig, rpn, frame, sample: dict, device="cpu", full: bool = False) -> View:
    """RPN forward + training proposals of one view (``train.rcnn_batch``'s stage-1 part)."""
    from .train import proposals, rpn_forward

    pts, (feat, cls, reg) = rpn_forward(rpn, [sample], device)
    props, _ = proposals(cfg, pts[0], cls[0], reg[0], train=True)
    p = sample["points"]
    f = feat[0].cpu().numpy()
    s = torch.sigmoid(cls[0]).cpu().numpy()
    if full:
        keep = np.arange(len(p))
    else:
        extra = cfg.rcnn.pool_extra_width
        m = np.zeros(len(p), bool)
        if len(props):
            m |= fast_ops.points_in_boxes(p, props, extra).any(0)
        if len(frame.boxes):
            m |= fast_ops.points_in_boxes(p, frame.boxes, extra + GT_MARGIN).any(0)
        keep = np.nonzero(m)[0]
    return View(p[keep], f[keep], s[keep], props, np.asarray(frame.boxes, np.float64).reshape(-1, 7), full)


def save_view(path: Path, v: View) -> None:
    """Atomic write (several workers or runs may fill one cache)."""
    buf = io.BytesIO()
    np.savez(buf, points=v.points, features=v.features, scores=v.scores, proposals=v.proposals,
             boxes=v.boxes, full=np.array(v.full))
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(buf.getvalue())
    tmp.replace(path)


def load_view(path: Path) -> View:
    with np.load(path) as z:
        return View(z["points"], z["features"], z["scores"], z["proposals"], z["boxes"], bool(z["full"]))


def _contained(roi: np.ndarray, gt: np.ndarray, width: float) -> bool:
    """Whether ``roi`` enlarged by ``width`` lies inside ``gt`` enlarged by ``width + GT_MARGIN``
    (1 mm inward): then every point that pooling finds in the ROI was stored."""
    big = geometry.enlarge(gt, width + GT_MARGIN - 1e-3)
    r = geometry.enlarge(roi, width)
    if not (r[1] <= big[1] and r[1] - r[3] >= big[1] - big[3]):
        return False
    c = geometry.corners(r[None])[0, :4]
    lo = geometry.to_local(c, big)
    return bool(np.all(np.abs(lo[:, 0]) <= big[5] / 2) and np.all(np.abs(lo[:, 2]) <= big[4] / 2))


def rois_reachable(cfg: NetConfig, v: View, rois: np.ndarray) -> bool:
    """Whether pooling every ROI on the stored points is pooling it on all the sampled points."""
    if v.full:
        return True
    width = cfg.rcnn.pool_extra_width
    for r in rois:
        if len(v.proposals) and np.any(np.all(v.proposals == r, axis=1)):
            continue
        if not any(_contained(r, g, width) for g in v.boxes):
            return False
    return True


def assemble(cfg: NetConfig, views: list[View], rng: np.random.Generator, device="cpu") -> dict:
    """``train.rcnn_batch(train=True)`` on cached views: ROI sampling + jitter, pooling, indices,
    concatenated (indices into the concatenated stored points). The ``View`` list may be edited
    in place (a view whose ROIs left its stored points is replaced by ``recompute``)."""
    from .train import RoiBatch, sample_rois

    batch = RoiBatch()
    off = 0
    for b, v in enumerate(views):
        rois, gt_of, iou = sample_rois(cfg, v.proposals, v.boxes, rng)
        if not rois_reachable(cfg, v, rois):
            raise _Unreachable(b, rois, gt_of, iou)
        batch.add(cfg, b, v.points, rois, gt_of, iou, off)
        off += len(v.points)
    return {
        "points": torch.as_tensor(np.concatenate([v.points for v in views]), device=device),
        "features": torch.as_tensor(np.concatenate([v.features for v in views]), device=device),
        "scores": torch.as_tensor(np.concatenate([v.scores for v in views]), device=device),
        **batch.tensors(device),
    }


def to_device(batch: dict, device) -> dict:
    """A batch of :func:`assemble` (built on the CPU in a worker) on ``device``."""
    out = {k: v.to(device) if torch.is_tensor(v) else v for k, v in batch.items()}
    out["sa"] = [(c.to(device), g.to(device)) for c, g in batch["sa"]]
    return out


class _Unreachable(Exception):
    def __init__(self, b: int, *drawn):
        super().__init__(b)
        self.b = b


class ViewCache:
    """Views of one dataset on one frozen RPN, in ``root/<rpn hash>-<config hash>/``."""

    def __init__(self, root: Path, cfg: NetConfig, rpn, ds, seed: int, views: int,
                 real: "realaug.RealAug | None" = None, aug_sets: "frozenset[int] | None" = None,
                 real_key: "dict | None" = None):
        self.cfg, self.rpn, self.ds, self.seed, self.views = cfg, rpn, ds, seed, max(1, int(views))
        self.real, self.aug_sets = real, aug_sets
        self.dir = Path(root) / f"{rpn_digest(rpn)[:16]}-{cfg_digest(cfg, real_key)[:12]}"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.hits = self.misses = 0

    def path(self, i: int, view: int) -> Path:
        fid = str(self.ds.ids[int(i)]) if hasattr(self.ds, "ids") else str(i)
        safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in fid)
        return self.dir / f"{int(i):06d}-{safe}-v{view}.npz"

    def get(self, i: int, view: int, full: bool = False) -> View:
        p = self.path(i, view)
        if not full and p.exists():
            try:
                self.hits += 1
                return load_view(p)
            except (OSError, ValueError, KeyError):
                pass  # a torn or foreign file: recompute it
        self.misses += 1
        f, s = draw_view(self.cfg, self.ds, i, view, self.seed, self.real, self.aug_sets)
        v = compute_view(self.cfg, self.rpn, f, s, full=full)
        if not full:
            save_view(p, v)
        return v

    def batch(self, ids, epoch: int, rng: np.random.Generator, device="cpu") -> dict:
        """The RCNN batch of frames ``ids`` in ``epoch`` (view ``epoch % views``)."""
        view = epoch % self.views
        views = [self.get(int(i), view) for i in ids]
        state = rng.bit_generator.state
        for _ in range(len(views) + 1):
            try:
                return assemble(self.cfg, views, rng, device)
            except _Unreachable as e:  # redo the batch's draws with that view in full
                views[e.b] = self.get(int(ids[e.b]), view, full=True)
                rng.bit_generator.state = state
        raise RuntimeError("unreachable")


class CachedEpochBatches(torch.utils.data.Dataset):
    """Batch ``j`` of one stage-2 epoch from a :class:`ViewCache`: ``(ids, batch, rng)``, the
    batch a ready ``train.rcnn_batch``-style dict (computed in DataLoader workers)."""

    def __init__(self, cache: ViewCache, order, bs: int, seed: int, epoch: int, rank: int):
        self.cache, self.order, self.bs = cache, order, bs
        self.key = (seed, epoch, rank)

    def __len__(self) -> int:
        return math.ceil(len(self.order) / self.bs)

    def __getitem__(self, j: int):
        rng = np.random.default_rng([*self.key, j, _VIEW_TAG])
        ids = list(self.order[j * self.bs : (j + 1) * self.bs])
        return ids, self.cache.batch(ids, self.key[1], rng), rng


def for_training(args, cfg: NetConfig, rpn, ds, real, epoch: int, order, bs: int, rank: int) -> CachedEpochBatches:
    """The stage-2 epoch source of ``train.py --rcnn-cache DIR`` (one cache per RPN and config)."""
    key = {"gt_db": args.gt_db, "gt_target": args.gt_target, "object_dropout": args.object_dropout,
           "beam_dropout": list(args.beam_dropout), "point_dropout": args.point_dropout,
           "aug_sets": args.aug_sets, "data": str(Path(args.data).resolve()), "split": args.train_split,
           "mix": args.mix, "repeat": args.data_repeat}
    cache = ViewCache(Path(args.rcnn_cache), cfg, rpn, ds, args.seed, args.rcnn_cache_views,
                      real, args.aug_set_ids, key)
    return CachedEpochBatches(cache, order, bs, args.seed, epoch, rank)
