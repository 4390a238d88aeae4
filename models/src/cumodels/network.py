"""The two stages (PointRCNN-style) as torch modules whose index inputs come from outside.

Every gather index is an *input* (computed by ``cumodels.index_ops`` here, by cu-infer in Rust),
so the exported graphs hold only standard operators (Gather, MatMul, Add, Relu, ReduceMax,
Concat, Mul, Sin/Cos, Exp ...).

RPN inputs (batch ``B``; the exported graph has no batch axis):
    points ``[B, N, 3]`` (camera rect), for SA level ``l``: ``sa{l}_centers [B, M_l]`` (indices into
    level ``l-1``'s points, level 0 = the input) and ``sa{l}_group{s} [B, M_l, K_ls]`` per scale,
    for FP step ``k`` (level ``k+1`` -> level ``k``): ``fp{k}_idx [B, N_k, 3]``, ``fp{k}_weight``.
RPN outputs: ``point_features [B, N, C]``, ``rpn_cls [B, N]`` (logit), ``rpn_reg [B, N, 76]``.

RCNN inputs (ROIs of all frames concatenated; indices into the concatenated points):
    points ``[N, 3]``, point_features ``[N, C]``, point_scores ``[N]`` (sigmoid of rpn_cls),
    rois ``[R, 7]``, pooled_idx ``[R, P]``, ``rsa{l}_centers [R, M_l]`` and ``rsa{l}_group
    [R, M_l, K_l]`` (indices into the ROI's own pooled points of the previous level).
RCNN outputs: ``rcnn_cls [R]`` (logit), ``box_residual [R, 7]``, ``log_scales [R, 24]``,
``boxes [R, 7]`` (decoded, KITTI convention).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .config import NetConfig, reg_channels


def batched_gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """``x [B, N, C]``, ``idx [B, ...]`` -> ``[B, ..., C]`` (one flat Gather)."""
    b, n, c = x.shape
    offs = (torch.arange(b, device=x.device) * n).view(b, *([1] * (idx.dim() - 1)))
    flat = (idx + offs).reshape(-1)
    return x.reshape(b * n, c)[flat].reshape(*idx.shape, c)


class MLP(nn.Module):
    """Shared per-point MLP on the last axis: Linear + BatchNorm + ReLU per layer."""

    def __init__(self, cin: int, widths: list[int], last_act: bool = True):
        super().__init__()
        layers = []
        for i, w in enumerate(widths):
            act = last_act or i + 1 < len(widths)
            layers.append(nn.Linear(cin, w, bias=not act))
            if act:
                layers.append(_BN(w))
                layers.append(nn.ReLU())
            cin = w
        self.net = nn.Sequential(*layers)
        self.cout = cin

    def forward(self, x):
        return self.net(x)

    def pool(self, x, dim: int):
        """The MLP on ``x``, then the max over axis ``dim`` (a set abstraction's pooling)."""
        return self(x).amax(dim)

    def grouped_pool(self, xyz, feat, new_xyz, group):
        """One set abstraction scale: the groups ``group [B, M, K]`` of ``xyz [B, N, 3]`` (relative
        to their centres ``new_xyz [B, M, 3]``) and of ``feat [B, N, C]`` (or None) through the
        MLP, max over each group: ``[B, M, C_out]``. ``cumodels.fuse`` computes the same faster."""
        gx = batched_gather(xyz, group) - new_xyz.unsqueeze(2)
        x = gx if feat is None else torch.cat([gx, batched_gather(feat, group)], -1)
        return self.pool(x, 2)


class _BN(nn.BatchNorm1d):
    """BatchNorm over every axis but the last."""

    def forward(self, x):
        shape = x.shape
        return super().forward(x.reshape(-1, shape[-1])).reshape(shape)


class SetAbstraction(nn.Module):
    def __init__(self, cin: int, mlps: list[list[int]]):
        super().__init__()
        self.mlps = nn.ModuleList(MLP(cin + 3, m) for m in mlps)
        self.cout = sum(m[-1] for m in mlps)

    def forward(self, xyz, feat, centers, groups):
        """xyz [B,N,3], feat [B,N,C] or None, centers [B,M], groups list of [B,M,K]."""
        new_xyz = batched_gather(xyz, centers)
        outs = [mlp.grouped_pool(xyz, feat, new_xyz, g) for mlp, g in zip(self.mlps, groups)]
        return new_xyz, outs[0] if len(outs) == 1 else torch.cat(outs, -1)


class FeaturePropagation(nn.Module):
    def __init__(self, cin: int, widths: list[int]):
        super().__init__()
        self.mlp = MLP(cin, widths)
        self.cout = self.mlp.cout

    def forward(self, skip, src_feat, idx, weight):
        """skip [B,N,Cs] or None, src_feat [B,M,C], idx/weight [B,N,3]."""
        g = batched_gather(src_feat, idx)  # [B,N,3,C]
        x = (g * weight.unsqueeze(-1)).sum(2)
        if skip is not None:
            x = torch.cat([skip, x], -1)
        return self.mlp(x)


def head(cin: int, widths: list[int], cout: int, dropout: float = 0.0) -> nn.Sequential:
    layers: list[nn.Module] = [MLP(cin, widths)] if widths else []
    if dropout > 0:
        layers.append(nn.Dropout(dropout))
    layers.append(nn.Linear(widths[-1] if widths else cin, cout))
    return nn.Sequential(*layers)


class RPN(nn.Module):
    def __init__(self, cfg: NetConfig):
        super().__init__()
        r = cfg.rpn
        self.use_intensity = cfg.points.use_intensity
        cin = 1 if self.use_intensity else 0
        skip = [cin]
        self.sa = nn.ModuleList()
        for sa in r.sa:
            m = SetAbstraction(cin, sa.mlps)
            self.sa.append(m)
            cin = m.cout
            skip.append(cin)
        self.fp = nn.ModuleList([None] * len(r.fp))  # type: ignore[list-item]
        up = skip[-1]
        for k in reversed(range(len(r.fp))):
            m = FeaturePropagation(skip[k] + up, r.fp[k])
            self.fp[k] = m
            up = m.cout
        self.cout = up
        self.cls_head = head(up, r.cls_fc, 1)
        self.reg_head = head(up, r.reg_fc, reg_channels(cfg), r.dropout)
        nn.init.constant_(self.cls_head[-1].bias, -math.log((1 - 0.01) / 0.01))

    def forward(self, points, intensity, sa_idx, fp_idx):
        """sa_idx: list of (centers, [groups]); fp_idx: list of (idx, weight), k = 0..L-1."""
        xyz, feat = points, (intensity if self.use_intensity else None)
        levels = [(xyz, feat)]
        for m, (c, g) in zip(self.sa, sa_idx):
            xyz, feat = m(xyz, feat, c, g)
            levels.append((xyz, feat))
        up = levels[-1][1]
        for k in reversed(range(len(self.fp))):
            idx, w = fp_idx[k]
            up = self.fp[k](levels[k][1], up, idx, w)
        return up, self.cls_head(up).squeeze(-1), self.reg_head(up)


def rot_points(d: torch.Tensor, ry: torch.Tensor, inverse: bool) -> torch.Tensor:
    """``R(ry)^T d`` (camera -> local, inverse=True) or ``R(ry) d`` for d [..., 3], ry [...]."""
    c, s = torch.cos(ry).unsqueeze(-1), torch.sin(ry).unsqueeze(-1)
    dx, dy, dz = d[..., 0:1], d[..., 1:2], d[..., 2:3]
    if inverse:
        return torch.cat([c * dx - s * dz, dy, s * dx + c * dz], -1)
    return torch.cat([c * dx + s * dz, dy, -s * dx + c * dz], -1)


def load_rcnn_init(rcnn: "RCNN", state: dict) -> None:
    """Loads ``state`` into ``rcnn``; a state of an RCNN without ``rcnn.reg_roi_size`` loads
    into one with it, the regression head's first layer getting zero weights for the 3 ROI-size
    inputs, so that the network computes exactly what the state's network computed."""
    key = "reg_head.0.net.0.weight"
    if rcnn.reg_roi_size and key in state:
        w = state[key]
        want = rcnn.state_dict()[key].shape
        if w.shape[0] == want[0] and w.shape[1] + 3 == want[1]:
            state = dict(state)
            state[key] = torch.cat([w, w.new_zeros(w.shape[0], 3)], 1)
    rcnn.load_state_dict(state)


def decode_residual(rois: torch.Tensor, res: torch.Tensor) -> torch.Tensor:
    """Boxes from ROIs ``[R, 7]`` and residuals ``[R, 7]``.

    Residual (canonical frame of the ROI, origin at its geometric centre, axes of its heading):
    centre offset ``(r0 * d, r1 * h, r2 * d)`` with ``d = hypot(l, w)`` of the ROI, sizes
    ``h * exp(r3)``, ``w * exp(r4)``, ``l * exp(r5)``, heading ``ry + r6``.
    """
    h, w, l, ry = rois[:, 3], rois[:, 4], rois[:, 5], rois[:, 6]
    diag = torch.sqrt(l * l + w * w)
    off = torch.stack([res[:, 0] * diag, res[:, 1] * h, res[:, 2] * diag], -1)
    centre = rois[:, 0:3] - torch.stack([torch.zeros_like(h), h / 2, torch.zeros_like(h)], -1)
    c = centre + rot_points(off, ry, inverse=False)
    hh, ww, ll = h * torch.exp(res[:, 3]), w * torch.exp(res[:, 4]), l * torch.exp(res[:, 5])
    bottom_y = c[:, 1] + hh / 2
    return torch.stack([c[:, 0], bottom_y, c[:, 2], hh, ww, ll, ry + res[:, 6]], -1)


def encode_residual(rois: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Inverse of ``decode_residual`` (gt heading as given; flip handled by the caller)."""
    h, w, l, ry = rois[:, 3], rois[:, 4], rois[:, 5], rois[:, 6]
    diag = torch.sqrt(l * l + w * w)
    cr = rois[:, 0:3] - torch.stack([torch.zeros_like(h), h / 2, torch.zeros_like(h)], -1)
    cg = gt[:, 0:3] - torch.stack([torch.zeros_like(h), gt[:, 3] / 2, torch.zeros_like(h)], -1)
    off = rot_points(cg - cr, ry, inverse=True)
    return torch.stack(
        [
            off[:, 0] / diag,
            off[:, 1] / h,
            off[:, 2] / diag,
            torch.log(gt[:, 3] / h),
            torch.log(gt[:, 4] / w),
            torch.log(gt[:, 5] / l),
            gt[:, 6] - ry,
        ],
        -1,
    )


class RCNN(nn.Module):
    def __init__(self, cfg: NetConfig, point_channels: int):
        super().__init__()
        r = cfg.rcnn
        self.range_norm = float(r.range_norm)
        self.xyz_up = MLP(5, r.xyz_up)
        cu = self.xyz_up.cout
        self.merge = MLP(cu + point_channels, [cu])
        cin = cu
        self.sa = nn.ModuleList()
        for sa in r.sa:
            m = MLP(cin + 3, sa.mlp)
            self.sa.append(m)
            cin = m.cout
        self.cls_head = head(cin, r.cls_fc, 1, r.dropout)
        # rcnn.reg_roi_size: the box regression also sees the ROI's log size relative to the
        # class mean. Its targets are sizes relative to the ROI's (``encode_residual``), which
        # the canonical-frame features carry only through where the points fall. Tested against
        # a control run (experiment sim8k-roisize-rcnn-plus2 against sim8k-rcnn-4ep-plus2): it did
        # not widen the predicted size spread.
        self.reg_roi_size = r.reg_roi_size
        self.log_mean_hwl = [math.log(v) for v in cfg.mean_size_hwl[0]]
        self.reg_head = head(cin + (3 if self.reg_roi_size else 0), r.reg_fc, 7, r.dropout)
        # The scale head also sees the ROI's heading and range: the scales are of camera-frame
        # corner components, which the canonical-frame features alone cannot orient.
        self.scale_head = head(cin + 3, r.scale_fc, 24, r.dropout)
        nn.init.normal_(self.reg_head[-1].weight, std=1e-3)
        nn.init.zeros_(self.reg_head[-1].bias)
        nn.init.normal_(self.scale_head[-1].weight, std=1e-3)
        nn.init.zeros_(self.scale_head[-1].bias)

    def forward(self, points, point_features, point_scores, rois, pooled_idx, sa_idx):
        """sa_idx: list of (centers [R,M], group [R,M,K]) for every non-global SA layer."""
        pts = points[pooled_idx]  # [R,P,3]
        h = rois[:, 3]
        centre = rois[:, 0:3] - torch.stack([torch.zeros_like(h), h / 2, torch.zeros_like(h)], -1)
        local = rot_points(pts - centre.unsqueeze(1), rois[:, 6].unsqueeze(1), inverse=True)
        depth = torch.sqrt((pts * pts).sum(-1, keepdim=True)) / self.range_norm - 0.5
        score = point_scores[pooled_idx].unsqueeze(-1)
        x = self.xyz_up(torch.cat([local, score, depth], -1))
        x = self.merge(torch.cat([x, point_features[pooled_idx]], -1))
        xyz = local
        for i, m in enumerate(self.sa):
            if i < len(sa_idx):
                c, g = sa_idx[i]
                new_xyz = batched_gather(xyz, c)
                x = m.grouped_pool(xyz, x, new_xyz, g)
                xyz = new_xyz
            else:  # global: group all around the origin of the canonical frame
                x = m.pool(torch.cat([xyz, x], -1), 1)
        ry = rois[:, 6]
        rng = torch.sqrt(rois[:, 0] * rois[:, 0] + rois[:, 2] * rois[:, 2]) / self.range_norm
        info = torch.stack([torch.cos(ry), torch.sin(ry), rng], -1)
        cls = self.cls_head(x).squeeze(-1)
        if self.reg_roi_size:
            # ROI sizes are >= 0.1 m (the RPN's decoding clamps them; no Clip op in the graph)
            size = torch.log(rois[:, 3:6]) - rois.new_tensor(self.log_mean_hwl)
            res = self.reg_head(torch.cat([x, size], -1))
        else:
            res = self.reg_head(x)
        log_scales = self.scale_head(torch.cat([x, info], -1))
        return cls, res, log_scales, decode_residual(rois, res)
