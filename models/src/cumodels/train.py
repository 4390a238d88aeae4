"""Training: ``python -m cumodels.train --data ROOT --config lite --loss corner-laplace --out RUN``.

Stages: ``--stage rpn`` trains the RPN (focal foreground + bin boxes); ``--stage rcnn`` trains the
RCNN on a *frozen* RPN (``--rpn RUN_DIR`` or ``RUN/rpn.pt``), so the four stage-2 losses can share
one RPN as in the paper's ablation. ``--stage both`` runs one after the other.

Run directory: ``config.json``, ``meta.json`` (data, loss, seeds, command), ``log.jsonl`` (one
JSON line per logged step / epoch), ``ckpt_<stage>.pt`` (latest), ``rpn.pt`` / ``rcnn.pt`` (final
weights), ``val/<id>.txt`` (KITTI results, 16 fields) and ``val/eval.json`` (``cu eval --json``'s
report, by ``cu_kitti``).

Checkpoints and ``--resume``: ``ckpt_<stage>.pt`` holds the weights, the optimiser, the schedule,
the epoch, the next batch and the step, the epoch's frame order, the running loss sums, and (when
written mid-epoch) every RNG state of the process (python, numpy, torch CPU and CUDA). It is written
atomically (a temporary file, fsync, rename) at each epoch end, every ``--ckpt-every`` steps, at
least every ``--ckpt-minutes`` minutes, at ``--stop-after`` and on SIGTERM / SIGINT (one process:
the step under way is finished first). The same command with ``--resume`` continues at the next
batch, exactly: each batch draws from its own ``default_rng([seed, epoch, rank, batch])`` and the
DataLoader from its own ``torch.Generator``, so a run stopped and resumed ends with the weights of
one that was not (``tests/test_resume.py``; with several processes only rank 0's RNG states are
kept, the other ranks' dropout is reseeded on resume). Without a checkpoint ``--resume`` starts.

Several processes: ``torchrun --nproc_per_node K -m cumodels.train ...`` (WORLD_SIZE set):
DistributedDataParallel (gloo on CPU, nccl on CUDA); frames are sharded by rank, rank 0 writes.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import shutil
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from . import fast_ops, fast_train, geometry, pipeline, realaug
from .config import RPN_KEYS, ConfigError, InitConfigError, NetConfig, check_init_config, load_config
from .data import Frame, KittiDataset, augment, write_kitti_results
from .losses import (
    decode_rpn,
    encode_rpn_targets,
    rpn_reg_loss,
    sigmoid_focal,
    stage2_reg_loss,
)
from .network import RCNN, RPN, load_rcnn_init
from .provenance import portable_meta
from .runstate import Logger, Stopped, _StopSignals, dist_info, rng_state, save_atomic, set_rng_state  # noqa: F401
from .train_args import loss_list, parse_args  # noqa: F401


# ----------------------------------------------------------------------------- models


def build_models(cfg: NetConfig):
    rpn = RPN(cfg)
    return rpn, RCNN(cfg, rpn.cout)


def mean_hwl(cfg: NetConfig) -> torch.Tensor:
    return torch.tensor(cfg.mean_size_hwl[0], dtype=torch.float32)


# ----------------------------------------------------------------------------- RPN


def rpn_sample(cfg: NetConfig, frame: Frame, rng: np.random.Generator | None) -> dict:
    """Point budget, labels, per-point gt box and index inputs of one frame."""
    n = cfg.points.num_points
    if len(frame.points) == 0:
        raise ValueError(f"frame {frame.id}: no point in the field of view")
    sel = pipeline.sample_points(len(frame.points), n, rng, frame.points[:, 2],
                                 cfg.points.keep_beyond)
    pts = frame.points[sel]
    label = np.zeros(n, np.float32)
    gt_of = np.zeros((n, 7), np.float64)
    extra = cfg.rpn.fg_extra_width
    # The inside tests of all boxes at once (the masks do not depend on the labels).
    ins = fast_ops.points_in_boxes(pts, frame.boxes)
    near_all = fast_ops.points_in_boxes(pts, frame.boxes, extra)
    for b, inside, near in zip(frame.boxes, ins, near_all):
        label[inside] = 1
        gt_of[inside] = b
        label[near & ~inside & (label == 0)] = -1
    for inside in fast_ops.points_in_boxes(pts, frame.ignore):
        label[inside & (label == 0)] = -1
    return {
        "points": pts,
        "intensity": frame.intensity[sel],
        "label": label,
        "gt": gt_of,
        "idx": pipeline.rpn_indices(cfg, pts),
    }


def rpn_forward(rpn, samples: list[dict], device="cpu"):
    pts = torch.as_tensor(np.stack([s["points"] for s in samples]), device=device)
    inten = torch.as_tensor(np.stack([s["intensity"] for s in samples]), device=device)[..., None]
    sa, fp = pipeline.collate_rpn([s["idx"] for s in samples], device)
    return pts, rpn(pts, inten, sa, fp)


def rpn_loss(cfg: NetConfig, pts, out, samples, device="cpu"):
    _, cls, reg = out
    label = torch.as_tensor(np.stack([s["label"] for s in samples]), device=device)
    gt = torch.as_tensor(np.stack([s["gt"] for s in samples]), device=device, dtype=torch.float32)
    pos = (label > 0).float()
    w = (label >= 0).float() / torch.clamp(pos.sum(), min=1.0)
    r = cfg.rpn
    l_cls = sigmoid_focal(cls, pos, w, r.focal_alpha, r.focal_gamma)
    fg = label.reshape(-1) > 0
    if fg.any():
        p, g = pts.reshape(-1, 3)[fg], gt.reshape(-1, 7)[fg]
        t = encode_rpn_targets(cfg, p, g, mean_hwl(cfg).to(device))
        l_reg = rpn_reg_loss(cfg, reg.reshape(-1, reg.shape[-1])[fg], t)
    else:
        l_reg = reg.sum() * 0
    return l_cls + l_reg, {"cls": float(l_cls), "reg": float(l_reg), "fg": int(fg.sum())}


def proposals(cfg: NetConfig, pts, cls, reg, train: bool):
    """Decoded + NMS'd proposals of one frame: (boxes [K, 7], scores [K]) numpy."""
    nms = cfg.rpn.nms_train if train else cfg.rpn.nms_test
    scores = torch.sigmoid(cls)
    k = min(nms.pre, len(scores))
    top = torch.topk(scores, k).indices
    boxes = decode_rpn(cfg, pts[top], reg[top], mean_hwl(cfg).to(pts.device))
    b, s = boxes.detach().cpu().double().numpy(), scores[top].detach().cpu().numpy()
    keep = geometry.nms_bev(b, s, nms.thresh, nms.post)
    return b[keep], s[keep]


# ----------------------------------------------------------------------------- RCNN


def jitter_gt(cfg: NetConfig, gt: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    j = cfg.rcnn.gt_jitter
    out = []
    for _ in range(j.copies):
        b = gt.copy()
        b[:, :3] += rng.normal(0, j.xyz, (len(b), 3))
        b[:, 3:6] *= np.exp(rng.normal(0, j.hwl, (len(b), 3)))
        b[:, 6] += rng.normal(0, j.ry, len(b))
        out.append(b)
    return np.concatenate(out) if out else np.zeros((0, 7))


def sample_rois(cfg: NetConfig, props: np.ndarray, gt: np.ndarray, rng: np.random.Generator):
    """PointRCNN-style ROI sampling: (rois [R,7], gt of each [R,7], iou [R])."""
    r = cfg.rcnn
    cand = np.concatenate([props.reshape(-1, 7), jitter_gt(cfg, gt, rng)]) if len(gt) else props
    n = r.roi_per_image
    if len(cand) == 0:
        return np.zeros((0, 7)), np.zeros((0, 7)), np.zeros(0)
    if len(gt):
        iou = geometry.iou3d_matrix(cand, gt)
        best, arg = iou.max(1), iou.argmax(1)
        gt_of = gt[arg]
    else:
        best, gt_of = np.zeros(len(cand)), np.tile(np.array([[0, 0, 1, 1.5, 1.6, 3.9, 0]]), (len(cand), 1))
    fg = np.nonzero(best >= min(r.reg_fg_thresh, r.cls_fg_thresh))[0]
    bg = np.nonzero(best < r.cls_bg_thresh)[0]
    nfg = min(len(fg), int(round(n * r.fg_ratio)))
    pick_fg = rng.choice(fg, nfg, replace=False) if nfg else np.zeros(0, np.int64)
    nbg = min(len(bg), n - nfg)
    pick_bg = rng.choice(bg, nbg, replace=False) if nbg else np.zeros(0, np.int64)
    pick = np.concatenate([pick_fg, pick_bg]).astype(np.int64)
    return cand[pick], gt_of[pick], best[pick]


class RoiBatch:
    """Several frames' ROIs with their pooled-point and SA indices (``pipeline.rcnn_inputs``),
    concatenated for the RCNN: what :func:`rcnn_batch` and ``rcnn_cache.assemble`` return
    besides the points, features and scores. A ROI whose pooling found no point is dropped."""

    def __init__(self) -> None:
        self.rois: list = []
        self.gt: list = []
        self.iou: list = []
        self.pooled: list = []
        self.sa: list = []
        self.owner: list = []

    def add(self, cfg: NetConfig, b: int, points: np.ndarray, rois, gt_of, iou, offset: int) -> None:
        """Frame ``b``'s ROIs over its ``points``, which start at ``offset`` in the batch."""
        pi, empty, sa = pipeline.rcnn_inputs(cfg, points, rois)
        keep = ~empty
        self.rois.append(rois[keep])
        self.gt.append(gt_of[keep])
        self.iou.append(iou[keep])
        self.pooled.append(pi[keep] + offset)
        self.sa.append([(c[keep], g[keep]) for c, g in sa])
        self.owner.append(np.full(int(keep.sum()), b))

    def tensors(self, device) -> dict:
        """``rois``, ``gt``, ``iou``, ``pooled``, ``sa`` (per SA layer: centre and group
        indices) and ``owner`` (each ROI's frame)."""
        cat = lambda xs, dt=torch.float32: torch.as_tensor(np.concatenate(xs), dtype=dt, device=device)  # noqa: E731
        return {
            "rois": cat(self.rois),
            "gt": cat(self.gt),
            "iou": cat(self.iou),
            "pooled": cat(self.pooled, torch.int64),
            "sa": [(cat([s[l][0] for s in self.sa], torch.int64), cat([s[l][1] for s in self.sa], torch.int64))
                   for l in range(len(self.sa[0]))],
            "owner": np.concatenate(self.owner),
        }


def rcnn_batch(cfg: NetConfig, rpn, frames: list[Frame], rng, device="cpu", train=True, rois_given=None, samples=None):
    """Frozen-RPN features + sampled ROIs of several frames, concatenated for the RCNN
    (``samples``: their ``rpn_sample``s when already computed, e.g. in a DataLoader worker)."""
    if samples is None:
        samples = [rpn_sample(cfg, f, rng if train else None) for f in frames]
    with torch.no_grad():
        pts, (feat, cls, reg) = rpn_forward(rpn, samples, device)
    batch = RoiBatch()
    n = pts.shape[1]
    for b, f in enumerate(frames):
        if rois_given is not None:
            rois, gt_of, iou = rois_given[b], np.zeros((len(rois_given[b]), 7)), np.zeros(len(rois_given[b]))
        else:
            props, _ = proposals(cfg, pts[b], cls[b], reg[b], train=train)
            if train:
                rois, gt_of, iou = sample_rois(cfg, props, f.boxes, rng)
            else:
                rois, gt_of, iou = props, np.zeros((len(props), 7)), np.zeros(len(props))
        batch.add(cfg, b, samples[b]["points"], rois, gt_of, iou, b * n)
    return {
        "points": pts.reshape(-1, 3),
        "features": feat.reshape(-1, feat.shape[-1]),
        "scores": torch.sigmoid(cls).reshape(-1),
        **batch.tensors(device),
    }


def rcnn_loss(cfg: NetConfig, kind: str, out, batch):
    cls, res, log_scales, boxes = out
    r = cfg.rcnn
    iou = batch["iou"]
    lab = torch.full_like(iou, -1.0)
    lab[iou > r.cls_fg_thresh] = 1
    lab[iou < r.cls_bg_thresh] = 0
    valid = lab >= 0
    l_cls = F.binary_cross_entropy_with_logits(cls[valid], lab[valid]) if valid.any() else cls.sum() * 0
    fg = iou >= r.reg_fg_thresh
    if fg.any():
        l_reg = stage2_reg_loss(
            kind, batch["rois"][fg], res[fg], log_scales[fg], boxes[fg], batch["gt"][fg], r.log_scale_clamp
        ).mean()
    else:
        l_reg = res.sum() * 0 + log_scales.sum() * 0
    return l_cls + l_reg, {"cls": float(l_cls), "reg": float(l_reg), "fg": int(fg.sum())}


# ----------------------------------------------------------------------------- inference


@torch.no_grad()
def detect_many(cfg: NetConfig, rpn, rcnns: list, frame: Frame, device="cpu", sample: dict | None = None):
    """Two-stage inference of several RCNNs on one frame's shared RPN pass and proposals: one
    ``(boxes [D,7], scores [D], log_scales [D,24])`` per RCNN (``sample``: the frame's
    ``rpn_sample`` when already computed, e.g. in a DataLoader worker)."""
    rpn.eval()
    batch = rcnn_batch(cfg, rpn, [frame], None, device, train=False, samples=None if sample is None else [sample])
    outs = []
    for rcnn in rcnns:
        rcnn.eval()
        if len(batch["rois"]) == 0:
            outs.append((np.zeros((0, 7)), np.zeros(0), np.zeros((0, 24))))
            continue
        cls, res, ls, boxes = rcnn(
            batch["points"], batch["features"], batch["scores"], batch["rois"], batch["pooled"], batch["sa"]
        )
        score = torch.sigmoid(cls).cpu().numpy()
        boxes = boxes.double().cpu().numpy()
        r = cfg.rcnn
        m = score >= r.score_thresh
        boxes, score, ls = boxes[m], score[m], ls.cpu().numpy()[m]
        keep = geometry.nms_bev(boxes, score, r.nms_thresh, r.final_max_boxes)
        outs.append((boxes[keep], score[keep], ls[keep]))
    return outs


def detect(cfg: NetConfig, rpn, rcnn, frame: Frame, device="cpu"):
    """Full two-stage inference on one frame: (boxes [D,7], scores [D], log_scales [D,24])."""
    return detect_many(cfg, rpn, [rcnn], frame, device)[0]


# ----------------------------------------------------------------------------- driver


class EpochBatches(torch.utils.data.Dataset):
    """Batch ``j`` of one epoch: augmented frames + their RPN samples (point budget, labels,
    index inputs), computed in DataLoader workers so the index ops overlap the network.

    Each batch has its own generator ``default_rng([seed, epoch, rank, j])`` (returned with the
    batch; the RCNN stage goes on drawing ROIs from it), so a run resumed at any batch repeats
    the same stream whatever the number of workers."""

    def __init__(self, ds, cfg, order, bs, seed, epoch, rank, real: "realaug.RealAug | None" = None,
                 aug_sets: "frozenset[int] | None" = None):
        self.ds, self.cfg, self.order, self.bs = ds, cfg, order, bs
        self.key = (seed, epoch, rank)
        self.real = real if real is not None and real.active() else None
        # the sets whose frames get ``real`` (None: every frame)
        self.aug_sets = aug_sets

    def _real_aug(self, i: int) -> bool:
        return self.aug_sets is None or realaug.set_of(self.ds, i) in self.aug_sets

    def __len__(self):
        return math.ceil(len(self.order) / self.bs)

    def __getitem__(self, j):
        rng = np.random.default_rng([*self.key, j])
        ids = self.order[j * self.bs : (j + 1) * self.bs]
        raw = [self.ds.load(int(i)) for i in ids]
        if self.real is not None:
            raw = [self.real(f, rng) if self._real_aug(int(i)) else f for i, f in zip(ids, raw)]
        frames = [augment(f, self.cfg.train.aug, rng) for f in raw]
        samples = [rpn_sample(self.cfg, f, rng) for f in frames]
        return frames, samples, rng


def _identity(x):
    return x


def _worker_init(_):
    torch.set_num_threads(1)
    # Ctrl-C reaches the whole process group: the main process stops cleanly (_StopSignals)
    # and shuts the workers down itself
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def load_rpn_weights(rpn, src: Path):
    p = src / "rpn.pt" if src.is_dir() else src
    if not p.exists():
        raise FileNotFoundError(f"no RPN weights at {p}: train --stage rpn first or pass --rpn")
    rpn.load_state_dict(torch.load(p, map_location="cpu", weights_only=True))


def bn_stats_mode(model: torch.nn.Module) -> None:
    """``--bn-stats``: every BatchNorm of ``model`` forgets its running statistics and averages
    them over all the batches that follow (``momentum=None``: a cumulative mean, not an
    exponential one), the population statistics of the new data under the same weights."""
    for m in model.modules():
        if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
            m.reset_running_stats()
            m.momentum = None


class Head:
    """One trained network of a stage with its optimiser, schedule, run directory and log. The
    RCNN stage trains several heads (one per stage-2 loss) on the same batches and ROIs."""

    def __init__(self, model, loss: str, out: Path, log: "Logger", world: int, lr: float, wd: float, total: int):
        self.model, self.loss, self.out, self.log = model, loss, out, log
        # the l1 / corner-l1 losses leave the scale head out of the graph
        unused = loss in ("l1", "corner-l1")
        self.net = torch.nn.parallel.DistributedDataParallel(model, find_unused_parameters=unused) if world > 1 else model
        self.opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=wd)
        self.sched = torch.optim.lr_scheduler.OneCycleLR(self.opt, max_lr=lr, total_steps=max(2, total), pct_start=0.3)
        self.sums: dict = {}


def training_set(args, cfg):
    """The training frames: ``--data``/``--train-split`` (``--data-repeat`` times) plus every
    ``--mix ROOT:SPLIT:REPEAT`` set."""
    if not args.mix and args.data_repeat == 1:
        return KittiDataset(args.data, args.train_split, cfg)
    sets = [(args.data, args.train_split, args.data_repeat)] + [realaug.parse_set(m) for m in args.mix]
    return realaug.MixedDataset(sets, cfg)


def real_aug(args, cfg) -> "realaug.RealAug":
    """The real-scan augmentations of ``--gt-db``, ``--gt-target``, ``--object-dropout``,
    ``--beam-dropout`` and ``--point-dropout``."""
    db = None
    if args.gt_db:
        root, split, _ = realaug.parse_set(args.gt_db)
        db = realaug.GtDatabase.build(root, split, cfg)
    prob, share = args.beam_dropout
    return realaug.RealAug(db, args.gt_target, args.object_dropout, prob, share, args.point_dropout)


def check_init(args, cfg: NetConfig) -> None:
    """``--init``'s weights must come from a run of the same network, and ``--rpn``'s from one of
    the same RPN (``config.check_init_config``, their config read from their run dir or bundle);
    ``--allow-init-config-diff`` skips it. Checked before the run directory is written."""
    if args.allow_init_config_diff:
        return
    if args.init:
        check_init_config(cfg, Path(args.init))
    if args.rpn is not None and args.stage in ("rcnn", "val"):
        check_init_config(cfg, Path(args.rpn), flag="--rpn", only=RPN_KEYS)


def _load_init(load, model, state_or_path, src: Path, cfg: NetConfig, part: str) -> None:
    """``load(model, state_or_path)``, a shape mismatch reported with both configs' names."""
    try:
        load(model, state_or_path)
    except RuntimeError as e:
        if "size mismatch" not in str(e) and "Missing key" not in str(e) and "Unexpected key" not in str(e):
            raise
        first = str(e).strip().splitlines()
        raise InitConfigError(
            f"--init {src}: its {part} weights do not fit this run's config {cfg.name!r} "
            f"(no config of theirs found beside them to name): {' '.join(first[:3])}") from e


def train_stage(args, cfg, stage: str, outs: dict, device, rank: int, world: int, logs: dict):
    """Train ``stage``; ``outs`` / ``logs``: run directory and logger per stage-2 loss (one
    entry for the RPN stage). Returns the RPN and the RCNN of each loss. Raises :class:`Stopped`
    when ``--stop-after`` or a signal stopped it (its checkpoint written)."""
    torch.manual_seed(args.seed)  # the RPN's initial weights (stage rpn without --init)
    rpn = RPN(cfg)
    rpn.to(device)
    tcfg = cfg.train.rpn if stage == "rpn" else cfg.train.rcnn
    epochs = args.epochs if args.epochs is not None else tcfg.epochs
    bs = args.batch_size or tcfg.batch_size
    ds = training_set(args, cfg)
    real = real_aug(args, cfg)
    ids = list(range(len(ds)))
    if args.max_frames:
        ids = ids[: args.max_frames]
    # every rank gets the same number of frames (DDP steps in lockstep): the remainder is dropped
    per_rank = len(ids) // world if world > 1 else len(ids)
    if per_rank == 0:
        raise ValueError(f"{len(ids)} training frames for {world} processes")
    steps_per_epoch = max(1, math.ceil(per_rank / bs))
    lr = tcfg.lr if args.lr is None else args.lr  # --lr 0 is a learning rate, not "unset"
    wd, total = tcfg.weight_decay, epochs * steps_per_epoch
    heads: list[Head] = []
    if stage == "rcnn":
        src_rpn = Path(args.rpn)
        load_rpn_weights(rpn, src_rpn)
        src_pt = src_rpn / "rpn.pt" if src_rpn.is_dir() else src_rpn
        rpn.eval()
        for p in rpn.parameters():
            p.requires_grad_(False)
        for loss, out in outs.items():
            if rank == 0 and src_pt.resolve() != (out / "rpn.pt").resolve():
                shutil.copyfile(src_pt, out / "rpn.pt")  # the run dir is then a complete bundle source
            torch.manual_seed(args.seed)  # the same initial weights for every loss
            rcnn = RCNN(cfg, rpn.cout)
            if args.init:
                _load_init(load_rcnn_init, rcnn,
                           torch.load(Path(args.init) / "rcnn.pt", map_location="cpu", weights_only=True),
                           Path(args.init), cfg, "rcnn")
            heads.append(Head(rcnn.to(device), loss, out, logs[loss], world, lr, wd, total))
    else:
        (loss, out), = outs.items()
        if args.init:
            _load_init(load_rpn_weights, rpn, Path(args.init), Path(args.init), cfg, "rpn")
        heads.append(Head(rpn, loss, out, logs[loss], world, lr, wd, total))
    if args.bn_stats:
        for h in heads:
            bn_stats_mode(h.model)
    start_epoch, start_batch, step = 0, 0, 0
    count0, elapsed0 = 0, 0.0
    ckpt_name = f"ckpt_{stage}.pt"
    # what a checkpoint's epoch order and batches depend on: a resume must have the same
    run_key = {"seed": args.seed, "batch_size": bs, "world": world, "frames": len(ids)}
    resume_rng: dict | None = None  # the RNG states of a checkpoint written mid-epoch
    resume_order: list | None = None
    if args.resume and all((h.out / ckpt_name).exists() for h in heads):
        states = [torch.load(h.out / ckpt_name, map_location="cpu", weights_only=False) for h in heads]
        where = {(st["epoch"], st.get("batch", 0), st["step"]) for st in states}
        if len(where) != 1:
            raise RuntimeError(f"checkpoints of {[str(h.out) for h in heads]} are at different steps {sorted(where)}")
        st = states[0]
        if st.get("run", run_key) != run_key:
            raise RuntimeError(f"--resume: {heads[0].out / ckpt_name} was written by a run with {st['run']}, "
                               f"this one has {run_key}: the same seed, batch size, processes and frames resume")
        start_epoch, step, start_batch = st["epoch"], st["step"], st.get("batch", 0)
        if start_batch:
            resume_rng, resume_order = st.get("rng"), st.get("order")
        for h, st_h in zip(heads, states):
            h.model.load_state_dict(st_h["model"])
            h.opt.load_state_dict(st_h["opt"])
            h.sched.load_state_dict(st_h["sched"])
            h.sums = dict(st_h.get("sums", {}))
            if h.sched.total_steps != max(2, total):
                # --epochs changed on resume: the same OneCycle shape over the new length,
                # continued at the current step (the lr jumps to the new curve's value there)
                if step >= total:
                    raise RuntimeError(f"--epochs {epochs}: {total} steps, but {h.out / ckpt_name} is at step {step}")
                old_total = h.sched.total_steps
                h.sched = torch.optim.lr_scheduler.OneCycleLR(h.opt, max_lr=lr, total_steps=max(2, total), pct_start=0.3)
                h.sched.last_epoch = step - 1
                with warnings.catch_warnings():  # "scheduler.step() before optimizer.step()": intended here
                    warnings.simplefilter("ignore", UserWarning)
                    h.sched.step()
                h.log(event="reschedule", stage=stage, step=step, total_steps_was=old_total, total_steps=total,
                      lr=h.sched.get_last_lr()[0])
        count0, elapsed0 = st.get("count", 0), st.get("elapsed", 0.0)
        for h in heads:
            h.log(event="resume", stage=stage, epoch=start_epoch, batch=start_batch, step=step)
    elif args.resume and any((h.out / ckpt_name).exists() for h in heads):
        raise RuntimeError(f"--resume: only some of {[str(h.out) for h in heads]} have {ckpt_name}")

    def checkpoint(epoch_next, batch_next, count, elapsed, order):
        # mid-epoch: the RNG states too (the next epoch reseeds, so an epoch end needs none)
        rng = rng_state() if batch_next else None
        for h in heads:
            save_atomic(
                {"model": h.model.state_dict(), "opt": h.opt.state_dict(), "sched": h.sched.state_dict(),
                 "epoch": epoch_next, "batch": batch_next, "step": step,
                 "sums": h.sums, "count": count, "elapsed": elapsed,
                 "order": [int(i) for i in order], "rng": rng, "run": run_key},
                h.out / ckpt_name,
            )

    def log_all(**rec):
        for h in heads:
            h.log(stage=stage, **rec)

    count = count0
    t_ckpt = time.time()  # the last checkpoint (--ckpt-minutes)
    stop_at = args.stop_after if args.stop_after and args.stop_after < total else None
    with _StopSignals(world == 1) as signals:
        for epoch in range(start_epoch, epochs):
            rng = np.random.default_rng([args.seed, epoch, rank])
            order = rng.permutation(ids)[: per_rank * world][rank::world]
            first = start_batch if epoch == start_epoch else 0
            if first and resume_order is not None and [int(i) for i in order] != resume_order:
                raise RuntimeError(f"--resume: epoch {epoch}'s frame order is not the checkpoint's: the training set changed")
            epoch_seed = args.seed * 1000 + epoch * 10 + rank
            if first and resume_rng is None:  # a checkpoint of before the RNG states were kept
                torch.manual_seed(epoch_seed + 7919 * first)
            else:
                torch.manual_seed(epoch_seed)
            if first and resume_rng is not None and rank == 0:
                set_rng_state(resume_rng)  # exactly where the stopped run was (dropout masks)
            for h in heads:
                h.model.train()
            if stage == "rcnn":
                rpn.eval()
            if stage == "rcnn" and args.rcnn_cache:  # stage-1 outputs from the cache (rcnn_cache.py)
                from . import rcnn_cache

                src = rcnn_cache.for_training(args, cfg, rpn, ds, real, epoch, order, bs, rank)
            else:
                src = EpochBatches(ds, cfg, order, bs, args.seed, epoch, rank, real, args.aug_set_ids)
            fast = args.fast and world == 1  # fast_train.py's steps (DDP keeps the modules' forward)
            loader = torch.utils.data.DataLoader(
                src, batch_size=None, sampler=range(first, len(src)), collate_fn=_identity,
                num_workers=args.workers, worker_init_fn=_worker_init if args.workers else None,
                prefetch_factor=2 if args.workers else None,
                # the workers' seeds from a generator of the epoch's own, not from the global one
                generator=torch.Generator().manual_seed(epoch_seed),
            )
            if epoch == start_epoch:
                t0 = time.time() - elapsed0
            else:
                count, t0 = 0, time.time()
                for h in heads:
                    h.sums = {}
            t_log = time.time()
            stop = False
            for j, (frames, samples, brng) in enumerate(loader, start=first):
                # --bn-stats: the forward pass alone (it updates the statistics), no graph kept
                with torch.no_grad() if args.bn_stats else contextlib.nullcontext():
                    if stage == "rpn":
                        h = heads[0]
                        if fast:
                            losses = [fast_train.rpn_step_loss(cfg, h.model, samples, device)]
                        else:
                            pts, o = rpn_forward(h.net, samples, device)
                            losses = [rpn_loss(cfg, pts, o, samples, device)]
                    else:
                        batch = (rcnn_cache.to_device(samples, device) if args.rcnn_cache
                                 else rcnn_batch(cfg, rpn, frames, brng, device, train=True, samples=samples))
                        if len(batch["rois"]) == 0:
                            continue
                        losses = []
                        for h in heads:
                            fwd = functools.partial(fast_train.rcnn_forward, h.model) if fast else h.net
                            o = fwd(batch["points"], batch["features"], batch["scores"], batch["rois"], batch["pooled"], batch["sa"])
                            losses.append(rcnn_loss(cfg, h.loss, o, batch))
                for h, (loss, _) in zip(heads, losses):
                    if args.bn_stats:  # the forward pass updated the statistics; no weight moves
                        continue
                    h.opt.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(h.model.parameters(), 10.0)
                    h.opt.step()
                    h.sched.step()
                step += 1
                count += 1
                for h, (loss, parts) in zip(heads, losses):
                    for k, v in {"loss": float(loss), **parts}.items():
                        h.sums[k] = h.sums.get(k, 0.0) + v
                if rank == 0 and step % args.log_every == 0:
                    now = time.time()
                    for h, (loss, parts) in zip(heads, losses):
                        h.log(stage=stage, epoch=epoch, batch=j + 1, of=len(src), step=step, lr=h.sched.get_last_lr()[0],
                              s_per_batch=round((now - t_log) / args.log_every, 3), **{"loss": float(loss), **parts})
                    t_log = now
                stop = (stop_at is not None and step >= stop_at) or signals.signum is not None
                due = (args.ckpt_every and step % args.ckpt_every == 0) or (
                    args.ckpt_minutes > 0 and time.time() - t_ckpt >= args.ckpt_minutes * 60)
                if rank == 0 and (due or stop) and j + 1 < len(src):
                    checkpoint(epoch, j + 1, count, time.time() - t0, order)
                    t_ckpt = time.time()
                    log_all(event="checkpoint", epoch=epoch, batch=j + 1, step=step)
                if stop:
                    break
            if stop and j + 1 < len(src):  # stopped mid-epoch, its checkpoint written above
                log_all(event="stopped", epoch=epoch, batch=j + 1, step=step, signal=signals.signum)
                raise Stopped(stage, step, signals.signum)
            if rank == 0:
                for h in heads:
                    h.log(event="epoch", stage=stage, epoch=epoch, step=step, seconds=round(time.time() - t0, 2),
                          **{k: v / max(count, 1) for k, v in h.sums.items()})
                for h in heads:
                    h.sums = {}
                checkpoint(epoch + 1, 0, 0, 0.0, order)
                t_ckpt = time.time()
                if args.save_epochs:  # the weights after each epoch, for the per-epoch val curve
                    for h in heads:
                        (h.out / "epochs").mkdir(exist_ok=True)
                        save_atomic(h.model.state_dict(), h.out / "epochs" / f"{stage}-e{epoch + 1}.pt")
            if stop and epoch + 1 < epochs:
                log_all(event="stopped", epoch=epoch + 1, batch=0, step=step, signal=signals.signum)
                raise Stopped(stage, step, signals.signum)
    if rank == 0:
        for h in heads:
            save_atomic(h.model.state_dict(), h.out / f"{stage}.pt")
    if world > 1:
        import torch.distributed as dist

        dist.barrier()  # the next stage of every rank reads what rank 0 just wrote
    return rpn, {h.loss: h.model for h in heads} if stage == "rcnn" else {}


class ValFrames(torch.utils.data.Dataset):
    """Validation frame ``i`` with its deterministic ``rpn_sample`` (computed in a worker)."""

    def __init__(self, ds, cfg, n):
        self.ds, self.cfg, self.n = ds, cfg, n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        f = self.ds.load(i)
        return f, rpn_sample(self.cfg, f, None)


def validate(args, cfg, outs: dict, device, logs: dict):
    """Detect on the val split with every loss's RCNN (one shared RPN pass per frame), write
    KITTI results to ``RUN/val`` and evaluate them with ``cu_kitti`` into ``RUN/val/eval.json``."""
    rpn = RPN(cfg)
    load_rpn_weights(rpn, Path(args.rpn))
    rpn.to(device)
    rcnns = []
    for out in outs.values():
        rcnn = RCNN(cfg, rpn.cout)
        rcnn.load_state_dict(torch.load(out / "rcnn.pt", map_location="cpu", weights_only=True))
        rcnns.append(rcnn.to(device))
    ds = KittiDataset(args.data, args.val_split, cfg)
    vdirs = [out / "val" for out in outs.values()]
    for v in vdirs:
        v.mkdir(parents=True, exist_ok=True)
    n = len(ds) if not args.max_val else min(len(ds), args.max_val)
    loader = torch.utils.data.DataLoader(
        ValFrames(ds, cfg, n), batch_size=None, collate_fn=_identity, num_workers=args.workers,
        worker_init_fn=_worker_init if args.workers else None, prefetch_factor=4 if args.workers else None,
    )
    t0, t_log = time.time(), time.time()
    first_log = next(iter(logs.values()))
    for i, (f, sample) in enumerate(loader):
        for vdir, (boxes, scores, _) in zip(vdirs, detect_many(cfg, rpn, rcnns, f, device, sample)):
            write_kitti_results(vdir / f"{f.id}.txt", boxes, scores, f.calib, f.image_size, cfg.classes[0])
        if (i + 1) % max(1, args.log_every * 50) == 0 or time.time() - t_log > 60:
            first_log(event="val-progress", frames=i + 1, of=n, seconds=round(time.time() - t0, 1))
            t_log = time.time()
    for loss, vdir in zip(outs, vdirs):
        logs[loss](event="val", frames=n, seconds=round(time.time() - t0, 2), dir=str(vdir))
    if args.no_eval:
        return
    try:
        import cu_kitti  # the exact KITTI evaluator of cu-eval (crates/cu-py; `make wheel`)
    except ImportError:
        first_log(event="eval-skipped", why="cu_kitti is not installed: run `make wheel`")
        return
    ids = ds.ids[:n]
    for loss, vdir in zip(outs, vdirs):
        report = cu_kitti.evaluate(args.data, vdir, split=ids, classes=list(cfg.classes))
        (vdir / "eval.json").write_text(json.dumps(report, indent=2))
        logs[loss](event="eval", json=str(vdir / "eval.json"),
                   ap_3d_r40={c: v["3d"]["R40"] for c, v in report["ap"].items()})


def main(argv=None):
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = load_config(args.config)
    check_init(args, cfg)
    rank, world = dist_info()
    device = torch.device(args.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", "0")))
    out: Path = args.out
    losses: list[str] = args.loss
    # one loss: OUT is its run dir; several: OUT/<loss>/ each, and the RPN stage (if any) in OUT
    outs = {losses[0]: out} if len(losses) == 1 else {l: out / l for l in losses}
    if rank == 0:
        for loss, d in [*outs.items(), *([] if len(losses) == 1 else [(None, out)])]:
            d.mkdir(parents=True, exist_ok=True)
            (d / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
            meta = portable_meta({"data": str(Path(args.data).resolve()), "seed": args.seed, "config": cfg.name,
                                  "train_split": args.train_split, "command": " ".join(sys.argv),
                                  "mix": args.mix, "data_repeat": args.data_repeat, "init": args.init,
                                  "real_aug": {"gt_db": args.gt_db, "gt_target": args.gt_target,
                                               "object_dropout": args.object_dropout,
                                               "beam_dropout": list(args.beam_dropout),
                                               "point_dropout": args.point_dropout,
                                               "aug_sets": args.aug_sets}})
            if loss is not None and args.stage != "rpn":
                meta["loss"] = loss
            mp = d / "meta.json"
            old = json.loads(mp.read_text()) if mp.exists() else {}
            old.update(meta)
            mp.write_text(json.dumps(old, indent=2))
    logs = {l: Logger(d / "log.jsonl" if rank == 0 else None, head=l if len(losses) > 1 else None)
            for l, d in outs.items()}
    if args.rpn is None:
        args.rpn = str(out)
    stages = {"rpn": ["rpn"], "rcnn": ["rcnn"], "both": ["rpn", "rcnn"], "val": []}[args.stage]
    try:
        for st in stages:
            if st == "rpn":
                rpn_log = logs[losses[0]] if len(losses) == 1 else Logger(out / "log.jsonl" if rank == 0 else None)
                train_stage(args, cfg, st, {"rpn": out}, device, rank, world, {"rpn": rpn_log})
            else:
                train_stage(args, cfg, st, outs, device, rank, world, logs)
    except Stopped as e:
        print(f"cumodels.train: {e}; the same command with --resume continues", file=sys.stderr, flush=True)
        if e.signum is not None:
            raise SystemExit(128 + e.signum) from None
        return
    if rank == 0 and not args.no_val and args.stage in ("rcnn", "both", "val"):
        validate(args, cfg, outs, device, logs)

def cli(argv=None) -> int:
    """``main`` with a config or ``--init`` mismatch reported as one line (exit 2)."""
    try:
        main(argv)
    except (ConfigError, InitConfigError) as e:
        print(f"cumodels.train: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())
