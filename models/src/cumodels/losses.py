"""Losses: the RPN's (focal foreground + bin-based boxes, as PointRCNN) and stage 2's four.

Stage 2 (``STAGE2_LOSSES``), on foreground ROIs, averaged over them:

* ``l1``: L1 on the 7 residuals ``(dx, dy, dz, dh, dw, dl, dry)`` (network.encode_residual)
  against the target; the target heading is the ground truth's or, when that differs from the
  ROI's by more than pi/2, the ground truth turned by pi (so ``dry`` lies in [-pi/2, pi/2]).
* ``laplace``: the Laplace NLL ``s + ln 2 + |x - mu| exp(-s)`` on those 7 residuals, with the
  first 7 of the 24 predicted log scales (the other 17 are unused and unconstrained).
* ``corner-l1``: L1 summed over the 24 camera-frame corner components of the decoded box.
* ``corner-laplace`` (the paper's): the NLL summed over the 24 corner components with the 24
  predicted log scales ``s`` (corner k, component x/y/z at ``3k + j``).

Both corner losses compare with the ground truth's corners and with those of the ground truth
turned by pi (the same corners in the order ``geometry.FLIP_PERM``) and keep, per ROI, the
smaller of the two summed losses. Log scales are clamped to ``[-c, c]`` (``rcnn.log_scale_clamp``,
50) inside the NLL so the loss stays finite for any input.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from . import geometry
from .config import NetConfig

STAGE2_LOSSES = ("l1", "corner-l1", "laplace", "corner-laplace")
LN2 = math.log(2.0)


def laplace_nll(x, mu, s, clamp: float = 50.0):
    """Elementwise ``s + ln 2 + |x - mu| exp(-s)`` with ``s`` clamped to ``[-clamp, clamp]``."""
    s = torch.clamp(s, -clamp, clamp)
    return s + LN2 + torch.abs(x - mu) * torch.exp(-s)


def sigmoid_focal(logits, labels, weights, alpha: float = 0.25, gamma: float = 2.0):
    """Sigmoid focal loss summed with ``weights`` (PointRCNN's normalisation is the caller's)."""
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    pt = p * labels + (1 - p) * (1 - labels)
    a = alpha * labels + (1 - alpha) * (1 - labels)
    return (a * (1 - pt) ** gamma * ce * weights).sum()


# ------------------------------------------------------------------------- RPN bins


def bin_layout(cfg: NetConfig) -> dict:
    r = cfg.rpn
    nb = int(round(r.loc_scope / r.loc_bin_size)) * 2
    nh = r.num_head_bin
    o = {"x_bin": 0, "z_bin": nb, "x_res": 2 * nb, "z_res": 3 * nb, "y_res": 4 * nb}
    o["ry_bin"] = 4 * nb + 1
    o["ry_res"] = o["ry_bin"] + nh
    o["size_res"] = o["ry_res"] + nh
    o["nb"], o["nh"] = nb, nh
    return o


def encode_rpn_targets(cfg: NetConfig, pts, gt, mean_hwl):
    """Bin targets of points ``pts [F, 3]`` inside boxes ``gt [F, 7]`` (torch)."""
    r, lay = cfg.rpn, bin_layout(cfg)
    scope, bs = r.loc_scope, r.loc_bin_size
    centre_y = gt[:, 1] - gt[:, 3] / 2
    t = {}
    for k, ax in (("x", 0), ("z", 2)):
        off = torch.clamp(gt[:, ax] - pts[:, ax] + scope, 0, 2 * scope - 1e-3)
        b = torch.floor(off / bs).long()
        t[k + "_bin"] = b
        t[k + "_res"] = (off - (b.float() * bs + bs / 2)) / bs
    t["y_res"] = centre_y - pts[:, 1]
    apc = 2 * math.pi / lay["nh"]
    head = torch.remainder(gt[:, 6], 2 * math.pi)
    shift = torch.remainder(head + apc / 2, 2 * math.pi)
    hb = torch.clamp(torch.floor(shift / apc).long(), max=lay["nh"] - 1)
    t["ry_bin"] = hb
    t["ry_res"] = (shift - (hb.float() * apc + apc / 2)) / (apc / 2)
    t["size_res"] = (gt[:, 3:6] - mean_hwl) / mean_hwl
    return t


def rpn_reg_loss(cfg: NetConfig, reg, t):
    """PointRCNN's bin loss for foreground points: CE on bins, smooth L1 on the residuals."""
    lay = bin_layout(cfg)
    nb, nh = lay["nb"], lay["nh"]
    loss = 0.0
    for k in ("x", "z"):
        logits = reg[:, lay[k + "_bin"] : lay[k + "_bin"] + nb]
        loss = loss + F.cross_entropy(logits, t[k + "_bin"])
        res = reg[:, lay[k + "_res"] : lay[k + "_res"] + nb].gather(1, t[k + "_bin"][:, None])[:, 0]
        loss = loss + F.smooth_l1_loss(res, t[k + "_res"])
    loss = loss + F.smooth_l1_loss(reg[:, lay["y_res"]], t["y_res"])
    loss = loss + F.cross_entropy(reg[:, lay["ry_bin"] : lay["ry_bin"] + nh], t["ry_bin"])
    rr = reg[:, lay["ry_res"] : lay["ry_res"] + nh].gather(1, t["ry_bin"][:, None])[:, 0]
    loss = loss + F.smooth_l1_loss(rr, t["ry_res"])
    loss = loss + 3 * F.smooth_l1_loss(reg[:, lay["size_res"] : lay["size_res"] + 3], t["size_res"])
    return loss


def decode_rpn(cfg: NetConfig, pts, reg, mean_hwl):
    """Boxes ``[N, 7]`` (KITTI convention) from the RPN's bin outputs at points ``[N, 3]``."""
    r, lay = cfg.rpn, bin_layout(cfg)
    nb, nh = lay["nb"], lay["nh"]
    scope, bs = r.loc_scope, r.loc_bin_size
    out = []
    for k, ax in (("x", 0), ("z", 2)):
        b = reg[:, lay[k + "_bin"] : lay[k + "_bin"] + nb].argmax(1)
        res = reg[:, lay[k + "_res"] : lay[k + "_res"] + nb].gather(1, b[:, None])[:, 0]
        out.append(pts[:, ax] + b.to(pts.dtype) * bs + bs / 2 - scope + res * bs)
    cy = pts[:, 1] + reg[:, lay["y_res"]]
    hb = reg[:, lay["ry_bin"] : lay["ry_bin"] + nh].argmax(1)
    hr = reg[:, lay["ry_res"] : lay["ry_res"] + nh].gather(1, hb[:, None])[:, 0]
    apc = 2 * math.pi / nh
    ry = geometry.wrap_angle(hb.to(pts.dtype) * apc + hr * (apc / 2))
    hwl = mean_hwl * (1 + reg[:, lay["size_res"] : lay["size_res"] + 3])
    hwl = torch.clamp(hwl, min=0.1)
    return torch.stack([out[0], cy + hwl[:, 0] / 2, out[1], hwl[:, 0], hwl[:, 1], hwl[:, 2], ry], 1)


# ------------------------------------------------------------------------- stage 2


def heading_matched_target(rois, gt):
    """The ground truth, turned by pi where its heading is more than pi/2 from the ROI's."""
    d = geometry.wrap_angle(gt[:, 6] - rois[:, 6])
    flip = torch.abs(d) > math.pi / 2
    return torch.where(flip[:, None], geometry.flip_boxes(gt), gt)


def stage2_reg_loss(kind: str, rois, res, log_scales, boxes, gt, clamp: float = 50.0):
    """Per-ROI regression loss ``[R]`` of the selected kind (see the module docs)."""
    from .network import encode_residual

    if kind in ("l1", "laplace"):
        tgt = encode_residual(rois, heading_matched_target(rois, gt))
        tgt = torch.cat([tgt[:, :6], geometry.wrap_angle(tgt[:, 6:7])], 1)
        if kind == "l1":
            return torch.abs(res - tgt).sum(1)
        return laplace_nll(tgt, res, log_scales[:, :7], clamp).sum(1)
    if kind not in ("corner-l1", "corner-laplace"):
        raise ValueError(f"unknown stage-2 loss {kind!r}: one of {STAGE2_LOSSES}")
    pc = geometry.corners(boxes).reshape(-1, 24)
    gc = geometry.corners(gt)
    g0 = gc.reshape(-1, 24)
    g1 = gc[:, list(geometry.FLIP_PERM)].reshape(-1, 24)
    if kind == "corner-l1":
        l0, l1 = torch.abs(pc - g0).sum(1), torch.abs(pc - g1).sum(1)
    else:
        l0 = laplace_nll(g0, pc, log_scales, clamp).sum(1)
        l1 = laplace_nll(g1, pc, log_scales, clamp).sum(1)
    return torch.minimum(l0, l1)
