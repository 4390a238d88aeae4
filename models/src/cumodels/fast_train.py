"""Faster training steps of the two networks: the same computation as ``RPN.forward`` /
``RCNN.forward`` + the losses of :mod:`cumodels.train`, with the same parameters, buffers and
random draws, arranged for the CPU.

``network.py`` stays the exported, reference definition; these functions re-run its layers:

* gathers are ``index_select`` on flat ``[B*N, C]`` views (backward ``index_add`` instead of the
  accumulating ``index_put`` of advanced indexing);
* the first linear layer of a set-abstraction MLP is applied per point *before* grouping: for
  ``W = [W_xyz | W_f]``, ``W [x_g - c; f_g] = (W_xyz x + W_f f)_g - W_xyz c`` (RCNN, whose
  canonical coordinates are small) or ``(W_f f)_g + W_xyz (x_g - c)`` (RPN, camera coordinates
  of up to 70 m, where the first form would lose float32 digits), so it runs on ``N`` points
  instead of ``M * K`` group members;
* the max over a group keeps one member per channel (the first reaching it) instead of
  ``amax``'s even split of the gradient among ties: the same values. Ties come from identical
  group members (ball query's padding, cyclic ROI pooling, duplicate points), whose
  contributions to every parameter gradient are equal, so the parameter gradients are the same
  up to rounding;
* feature propagation's three-point interpolation is one sparse (CSR) matrix product, after
  the first linear layer (which it commutes with) on the coarser level's points;
* BatchNorm + ReLU + max of a group MLP's last layer is one autograd function
  (:class:`_BNReLUMax`), which never builds the normalised ``[G, K, C]`` tensors; other
  BatchNorm + ReLU pairs run in two-pass C kernels (:class:`_BNReLU`, float32 training) or with
  the ReLU in place;
* the RPN's box-regression output layer runs on the foreground points only (the only rows the
  loss reads), after the dropout of all rows (the same random draws).

Results equal the reference path up to float32 rounding (summation order), not bit for bit:
``tests/test_bench_fastpath.py`` checks outputs, losses and parameter gradients on a batch.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from . import fast_ops, pipeline
from .config import NetConfig
from .losses import encode_rpn_targets, rpn_reg_loss, sigmoid_focal
from .network import _BN, MLP, RCNN, RPN, decode_residual, rot_points


def _offsets(b: int, n: int, dims: int, device) -> torch.Tensor:
    return (torch.arange(b, device=device) * n).view(b, *([1] * (dims - 1)))


def _flat(idx: torch.Tensor, n: int) -> torch.Tensor:
    """Per-item indices ``[B, ...]`` into ``n`` rows each -> flat indices into ``B * n`` rows."""
    return (idx + _offsets(idx.shape[0], n, idx.dim(), idx.device)).reshape(-1)


class _BNReLU(torch.autograd.Function):
    """Training-mode ``relu(batchnorm(x))`` of float32 rows ``x [n, C]`` with the batch mean and
    variance given, forward and backward in fast_ops' C kernels (two passes each)."""

    @staticmethod
    def forward(ctx, x, gamma, beta, mean, var, eps: float):  # type: ignore[override]
        invstd = torch.rsqrt(var + eps)
        a = (gamma * invstd).contiguous()
        b = (beta - mean * a).contiguous()
        out = torch.empty_like(x)
        lib = fast_ops.native_lib()
        lib.cu_bn_relu_fwd(x.data_ptr(), x.shape[0], x.shape[1], a.data_ptr(), b.data_ptr(), out.data_ptr())
        ctx.save_for_backward(x, out, mean, invstd, gamma)
        return out

    @staticmethod
    def backward(ctx, g):  # type: ignore[override]
        x, out, mean, invstd, gamma = ctx.saved_tensors
        g = g.contiguous()
        dx = torch.empty_like(x)
        c = x.shape[1]
        dgamma, dbeta = torch.empty(c), torch.empty(c)
        acc = torch.empty(2 * c, dtype=torch.float64)
        fast_ops.native_lib().cu_bn_relu_bwd(
            g.data_ptr(), out.data_ptr(), x.data_ptr(), x.shape[0], c, mean.contiguous().data_ptr(),
            invstd.contiguous().data_ptr(), gamma.detach().contiguous().data_ptr(), dx.data_ptr(),
            dgamma.data_ptr(), dbeta.data_ptr(), acc.data_ptr())
        return dx, dgamma, dbeta, None, None, None


def _batch_stats(bn: nn.BatchNorm1d, x2: torch.Tensor):
    """Batch mean and (biased) variance of rows ``x2``, updating ``bn``'s running statistics
    exactly as ``BatchNorm1d`` in training mode does (the same ATen routine)."""
    with torch.no_grad():
        bn.num_batches_tracked.add_(1)
        f = 1.0 / float(bn.num_batches_tracked) if bn.momentum is None else bn.momentum
        return torch.batch_norm_update_stats(x2, bn.running_mean, bn.running_var, f)


def _bn_relu(bn: nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
    """``relu(bn(x))`` over every axis but the last (``network._BN``): in training, on float32
    CPU rows, :class:`_BNReLU`; else the BatchNorm with the ReLU in place on its own output
    (its backward needs its input, not its output)."""
    shape = x.shape
    x2 = x.reshape(-1, shape[-1])
    if (bn.training and bn.track_running_stats and bn.affine and x2.dtype == torch.float32 and x2.device.type == "cpu"
            and x2.shape[0] > 1 and fast_ops.native_lib() is not None):
        x2 = x2.contiguous()
        mean, var = _batch_stats(bn, x2)
        return _BNReLU.apply(x2, bn.weight, bn.bias, mean, var, bn.eps).view(shape)
    return torch.relu_(nn.BatchNorm1d.forward(bn, x2)).view(shape)


def run(mod: nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``mod(x)`` for the MLPs / heads of ``network.py`` (BatchNorm + ReLU as :func:`_bn_relu`)."""
    if isinstance(mod, MLP):
        return run(mod.net, x)
    if isinstance(mod, nn.Sequential):
        return run_layers(list(mod), x)
    return mod(x)


def run_layers(layers: list, x: torch.Tensor) -> torch.Tensor:
    """The layers of an ``nn.Sequential`` one after the other, as :func:`run`."""
    i = 0
    while i < len(layers):
        if isinstance(layers[i], _BN) and i + 1 < len(layers) and isinstance(layers[i + 1], nn.ReLU):
            x = _bn_relu(layers[i], x)
            i += 2
        else:
            x = run(layers[i], x)
            i += 1
    return x


class _BNReLUMax(torch.autograd.Function):
    """``relu(batchnorm(y)).max(1)`` for ``y [G, K, C]`` in training mode, without the normalised
    and rectified ``[G, K, C]`` tensors: per channel the BatchNorm is the affine map
    ``a y + b`` (``a = gamma / sqrt(var + eps)``), monotone, so the maximum over a group is at
    the group's largest ``y`` (``a >= 0``) or smallest (``a < 0``), and the ReLU commutes with
    it. The backward is BatchNorm's (through the batch mean and variance of all rows) with the
    output gradient at those rows only: ``dy = a' (y - mean) + c'`` plus the scattered terms."""

    @staticmethod
    def forward(ctx, y, gamma, beta, mean, var, eps: float):  # type: ignore[override]
        invstd = torch.rsqrt(var + eps)
        a = gamma * invstd
        neg = a < 0
        lib = fast_ops.native_lib()
        if lib is not None and y.dtype == torch.float32 and y.device.type == "cpu" and y.is_contiguous():
            g, k, c = y.shape
            ext = torch.empty(g, c)
            idx = torch.empty(g, c, dtype=torch.int64)
            negu = neg.to(torch.uint8).contiguous()
            lib.cu_group_ext(y.data_ptr(), g, k, c, negu.data_ptr(), ext.data_ptr(), idx.data_ptr())
        else:
            ext, idx = y.max(1)
            if bool(neg.any()):
                vmin, imin = y.min(1)
                ext, idx = torch.where(neg, vmin, ext), torch.where(neg, imin, idx)
        out = torch.relu((ext - mean) * a + beta)
        ctx.save_for_backward(y, gamma, mean, invstd, ext, idx, out)
        return out

    @staticmethod
    def backward(ctx, gout):  # type: ignore[override]
        y, gamma, mean, invstd, ext, idx, out = ctx.saved_tensors
        n = y.shape[0] * y.shape[1]
        gz = gout * (out > 0)
        yhat = (ext - mean) * invstd
        dbeta = gz.sum(0)
        dgamma = (gz * yhat).sum(0)
        dyh = gz * gamma
        m1 = dyh.sum(0) / n
        m2 = (dyh * yhat).sum(0) / n
        # invstd (dyh_i - m1 - yhat_i m2) at every row, as one affine map of y
        slope = -(invstd * invstd * m2)
        dy = torch.addcmul(invstd * (mean * invstd * m2 - m1), y, slope)
        dy.scatter_add_(1, idx.unsqueeze(1), (invstd * dyh).unsqueeze(1))
        return dy, dgamma, dbeta, None, None, None


def bn_relu_max(bn: nn.BatchNorm1d, y: torch.Tensor) -> torch.Tensor:
    """``relu(bn(y)).max(1).values`` for ``y [G, K, C]``, updating ``bn``'s running statistics as
    ``BatchNorm1d`` does in training mode (the same ATen routine); otherwise the plain layers."""
    if not (bn.training and bn.track_running_stats and bn.affine and y.dim() == 3 and y.shape[0] * y.shape[1] > 1):
        return _bn_relu(bn, y).max(1).values
    mean, var = _batch_stats(bn, y.reshape(-1, y.shape[-1]))
    return _BNReLUMax.apply(y, bn.weight, bn.bias, mean, var, bn.eps)


def _layers_after_first_max(mlp: MLP, y: torch.Tensor) -> torch.Tensor:
    """``mlp`` on the output ``y [G, K, C]`` of its first linear layer, then the max over K."""
    layers = list(mlp.net)[1:]
    if len(layers) >= 2 and isinstance(layers[-2], _BN) and isinstance(layers[-1], nn.ReLU):
        return bn_relu_max(layers[-2], run_layers(layers[:-2], y))
    return run_layers(layers, y).max(1).values


def _first_linear(mlp: MLP) -> nn.Linear:
    first = mlp.net[0]
    assert isinstance(first, nn.Linear)
    return first


def group_mlp_max(mlp: MLP, xyz: torch.Tensor, feat: "torch.Tensor | None", centre: torch.Tensor,
                  gflat: torch.Tensor, k: int, fold_xyz: bool) -> torch.Tensor:
    """``mlp(cat([xyz_g - centre, feat_g])).max over the group`` for groups of ``k`` members:
    ``xyz [P, 3]``, ``feat [P, C]`` or None, ``centre [G, 3]``, ``gflat [G * k]`` (flat indices
    into ``P``) -> ``[G, C_out]``."""
    lin = _first_linear(mlp)
    w = lin.weight
    g = centre.shape[0]
    if feat is None:
        gx = torch.index_select(xyz, 0, gflat).view(g, k, 3) - centre.unsqueeze(1)
        y = F.linear(gx, w, lin.bias)
    elif fold_xyz:
        u = F.linear(torch.cat([xyz, feat], -1), w)
        y = torch.index_select(u, 0, gflat).view(g, k, -1) + F.linear(centre, -w[:, :3]).unsqueeze(1)
        if lin.bias is not None:
            y = y + lin.bias
    else:
        u = F.linear(feat, w[:, 3:])
        gx = torch.index_select(xyz, 0, gflat).view(g, k, 3) - centre.unsqueeze(1)
        y = torch.index_select(u, 0, gflat).view(g, k, -1) + F.linear(gx, w[:, :3], lin.bias)
    return _layers_after_first_max(mlp, y)


def interpolation_matrix(idx: torch.Tensor, weight: torch.Tensor, n_src: int) -> torch.Tensor:
    """CSR ``[B*N, B*n_src]`` of three-NN indices ``idx [B, N, 3]`` and weights."""
    b, n, _ = idx.shape
    col = _flat(idx, n_src)
    crow = torch.arange(0, 3 * b * n + 1, 3, device=idx.device)
    with warnings.catch_warnings():  # "sparse CSR support is in beta": CSR @ dense is all we use
        warnings.simplefilter("ignore", UserWarning)
        return torch.sparse_csr_tensor(crow, col, weight.reshape(-1), size=(b * n, b * n_src), check_invariants=False)


def rpn_forward(rpn: RPN, points: torch.Tensor, intensity: "torch.Tensor | None", sa_idx, fp_idx,
                reg_rows: "torch.Tensor | None" = None):
    """``rpn(points, intensity, sa_idx, fp_idx)``: ``(features [B,N,C], cls [B,N], reg)``; with
    ``reg_rows`` (flat indices into ``B*N``) ``reg`` is ``[len(reg_rows), 76]``, those rows only."""
    b, n, _ = points.shape
    xyz = points.reshape(b * n, 3)
    feat = intensity.reshape(b * n, -1) if (rpn.use_intensity and intensity is not None) else None
    levels = [(feat, n)]
    cur_n = n
    for m, (c, gs) in zip(rpn.sa, sa_idx):
        mc = c.shape[1]
        new_xyz = torch.index_select(xyz, 0, _flat(c, cur_n))
        outs = [group_mlp_max(mlp, xyz, feat, new_xyz, _flat(g, cur_n), g.shape[-1], fold_xyz=False)
                for mlp, g in zip(m.mlps, gs)]
        xyz, feat, cur_n = new_xyz, torch.cat(outs, -1), mc
        levels.append((feat, mc))
    up = levels[-1][0]
    for k in reversed(range(len(rpn.fp))):
        idx, w = fp_idx[k]
        interp = interpolation_matrix(idx, w.to(up.dtype), levels[k + 1][1])
        skip = levels[k][0]
        mlp = rpn.fp[k].mlp
        lin = _first_linear(mlp)
        # the first linear layer on the (fewer) source points, then the interpolation: both are
        # linear, W [skip; S up] = W_skip skip + S (W_up up)
        cs = 0 if skip is None else skip.shape[-1]
        y = torch.sparse.mm(interp, F.linear(up, lin.weight[:, cs:]))
        if skip is not None:
            y = y + F.linear(skip, lin.weight[:, :cs])
        if lin.bias is not None:
            y = y + lin.bias
        up = run_layers(list(mlp.net)[1:], y)
    cls = run(rpn.cls_head, up).squeeze(-1)
    body = list(rpn.reg_head)
    h = up
    for layer in body[:-1]:
        h = run(layer, h)
    if reg_rows is not None:
        h = torch.index_select(h, 0, reg_rows)
    reg = body[-1](h)
    c = up.shape[-1]
    if reg_rows is None:
        reg = reg.view(b, n, -1)
    return up.view(b, n, c), cls.view(b, n), reg


def rpn_step_loss(cfg: NetConfig, rpn: RPN, samples: list[dict], device="cpu"):
    """``train.rpn_loss(cfg, *train.rpn_forward(rpn, samples))`` with :func:`rpn_forward`:
    ``(loss, parts)``."""
    from .train import mean_hwl

    pts = torch.as_tensor(np.stack([s["points"] for s in samples]), device=device)
    inten = torch.as_tensor(np.stack([s["intensity"] for s in samples]), device=device)[..., None]
    sa, fp = pipeline.collate_rpn([s["idx"] for s in samples], device)
    label = torch.as_tensor(np.stack([s["label"] for s in samples]), device=device)
    fg = label.reshape(-1) > 0
    rows = torch.nonzero(fg).reshape(-1)
    _, cls, reg = rpn_forward(rpn, pts, inten, sa, fp, reg_rows=rows)
    gt = torch.as_tensor(np.stack([s["gt"] for s in samples]), device=device, dtype=torch.float32)
    pos = (label > 0).float()
    w = (label >= 0).float() / torch.clamp(pos.sum(), min=1.0)
    r = cfg.rpn
    l_cls = sigmoid_focal(cls, pos, w, r.focal_alpha, r.focal_gamma)
    if len(rows):
        p, g = pts.reshape(-1, 3)[fg], gt.reshape(-1, 7)[fg]
        t = encode_rpn_targets(cfg, p, g, mean_hwl(cfg).to(device))
        l_reg = rpn_reg_loss(cfg, reg, t)
    else:
        l_reg = reg.sum() * 0
    return l_cls + l_reg, {"cls": float(l_cls), "reg": float(l_reg), "fg": int(fg.sum())}


def rcnn_forward(rcnn: RCNN, points, point_features, point_scores, rois, pooled_idx, sa_idx):
    """``rcnn(points, point_features, point_scores, rois, pooled_idx, sa_idx)``."""
    r, p = pooled_idx.shape
    flat = pooled_idx.reshape(-1)
    pts = torch.index_select(points, 0, flat).view(r, p, 3)
    h = rois[:, 3]
    centre = rois[:, 0:3] - torch.stack([torch.zeros_like(h), h / 2, torch.zeros_like(h)], -1)
    local = rot_points(pts - centre.unsqueeze(1), rois[:, 6].unsqueeze(1), inverse=True)
    depth = torch.sqrt((pts * pts).sum(-1, keepdim=True)) / rcnn.range_norm - 0.5
    score = torch.index_select(point_scores, 0, flat).view(r, p, 1)
    x = run(rcnn.xyz_up, torch.cat([local, score, depth], -1))
    x = run(rcnn.merge, torch.cat([x, torch.index_select(point_features, 0, flat).view(r, p, -1)], -1))
    xyz, x, cur = local.reshape(r * p, 3), x.reshape(r * p, -1), p
    for i, m in enumerate(rcnn.sa):
        if i < len(sa_idx):
            c, g = sa_idx[i]
            new_xyz = torch.index_select(xyz, 0, _flat(c, cur))
            x = group_mlp_max(m, xyz, x, new_xyz, _flat(g, cur), g.shape[-1], fold_xyz=True)
            xyz, cur = new_xyz, c.shape[1]
        else:
            x = _layers_after_first_max(m, F.linear(torch.cat([xyz, x], -1).view(r, cur, -1), _first_linear(m).weight,
                                                    _first_linear(m).bias))
    ry = rois[:, 6]
    rng = torch.sqrt(rois[:, 0] * rois[:, 0] + rois[:, 2] * rois[:, 2]) / rcnn.range_norm
    info = torch.stack([torch.cos(ry), torch.sin(ry), rng], -1)
    cls = run(rcnn.cls_head, x).squeeze(-1)
    if rcnn.reg_roi_size:
        size = torch.log(rois[:, 3:6]) - rois.new_tensor(rcnn.log_mean_hwl)
        res = run(rcnn.reg_head, torch.cat([x, size], -1))
    else:
        res = run(rcnn.reg_head, x)
    log_scales = run(rcnn.scale_head, torch.cat([x, info], -1))
    return cls, res, log_scales, decode_residual(rois, res)


