"""Inference-only rewrites of a trained network that compute the same function with less work.

``fuse(module)`` returns a copy of an RPN or RCNN (or any module holding ``network.MLP``s) in
which every ``MLP`` is a ``FusedMLP`` and every ``FeaturePropagation`` a ``FusedFP``:

* **BatchNorm folded into the Linear before it** (eval mode: ``s = gamma / sqrt(var + eps)``,
  ``W' = s W``, ``b' = beta - s mean``, in float64, then float32). The graph loses every
  BatchNormalization and the Reshapes around it.
* **The last layer's bias and ReLU after the max over a group.** ``max_k relu(y_k + b) =
  relu(max_k y_k + b)`` holds exactly in floating point, because rounding is monotone: the
  bias and the ReLU run on ``M`` pooled rows instead of ``M * K`` grouped ones.
* **The first layer of a set abstraction applied to the features per point before grouping.**
  The first layer is linear in its input ``[x_g - c, f_g]``, so ``W [x_g - c, f_g] = W_x (x_g -
  c) + (W_f f)_g``: the features of ``N`` points are multiplied instead of ``M * K`` grouped
  copies, and the Concat goes. (The offsets ``x_g - c`` are still formed first: camera
  coordinates reach 70 m, and ``W_x x_g - W_x c`` would cancel.)
* **The first layer of a feature propagation step applied to the coarse level before the
  interpolation**: ``W_i (sum_j w_j f_(i_j)) = sum_j w_j (W_i f)_(i_j)``, ``M`` coarse points
  multiplied instead of ``N`` fine ones, the three neighbours gathered one at a time.
* **2-D matrix products**, so that ONNX Runtime fuses MatMul + Add + Relu into one Gemm.

The rewrites change the rounding only (float32 sums in another order); ``cumodels.export``
measures the result against the unfused PyTorch module and records the difference in
model.json (``parity_max_abs_diff``). Training never uses them: BatchNorm in training mode
needs the batch statistics.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from .network import MLP, FeaturePropagation, _BN, batched_gather

# What model.json's onnx.rewrites says the exported graphs are (cu-infer keeps it as text).
DESCRIPTION = (
    "cumodels.fuse: BatchNorm folded into the Linear layers; each set abstraction's last bias and "
    "ReLU after its max over the group (exact); its first layer applied per point before grouping; each "
    "feature propagation's first layer applied to the coarse level before the interpolation"
)


class FusedMLP(nn.Module):
    """An eval-mode ``MLP`` as ``(W, b, relu)`` layers, BatchNorm folded in."""

    def __init__(self, mlp: MLP):
        super().__init__()
        layers: list[tuple[torch.Tensor, torch.Tensor, bool]] = []
        mods = list(mlp.net)
        i = 0
        while i < len(mods):
            lin = mods[i]
            if not isinstance(lin, nn.Linear):
                raise TypeError(f"FusedMLP: expected Linear at layer {i}, got {type(lin).__name__}")
            w = lin.weight.detach().double()
            b = lin.bias.detach().double() if lin.bias is not None else torch.zeros(w.shape[0], dtype=torch.float64)
            relu = False
            i += 1
            if i < len(mods) and isinstance(mods[i], _BN):
                bn = mods[i]
                s = bn.weight.detach().double() / torch.sqrt(bn.running_var.double() + bn.eps)
                w = w * s.unsqueeze(1)
                b = (b - bn.running_mean.double()) * s + bn.bias.detach().double()
                i += 1
            if i < len(mods) and isinstance(mods[i], nn.ReLU):
                relu = True
                i += 1
            layers.append((w.float(), b.float(), relu))
        self.n = len(layers)
        for k, (w, b, _) in enumerate(layers):
            self.register_buffer(f"w{k}", w.t().contiguous())  # [in, out]: x @ w
            self.register_buffer(f"b{k}", b)
        self.relu = [r for _, _, r in layers]
        self.cout = mlp.cout

    def _w(self, k: int) -> torch.Tensor:
        return getattr(self, f"w{k}")

    def _b(self, k: int) -> torch.Tensor:
        return getattr(self, f"b{k}")

    def _act(self, k: int, y: torch.Tensor) -> torch.Tensor:
        return torch.relu(y) if self.relu[k] else y

    def _rest(self, x: torch.Tensor, start: int, stop: int) -> torch.Tensor:
        if start >= stop:
            return x
        shape = x.shape
        x = x.reshape(-1, shape[-1])  # 2-D, so that ONNX Runtime fuses MatMul + Add + Relu (Gemm)
        for k in range(start, stop):
            x = self._act(k, x @ self._w(k) + self._b(k))
        return x.reshape(*shape[:-1], x.shape[-1])

    def forward(self, x):
        return self._rest(x, 0, self.n)

    def _pool_tail(self, x: torch.Tensor, dim: int) -> torch.Tensor:
        """Layers 1.. (``n >= 2``) of ``x`` (layer 0's output), the last one's bias and ReLU
        after the max."""
        last = self.n - 1
        x = self._rest(x, 1, last) @ self._w(last)
        return self._act(last, x.amax(dim) + self._b(last))

    def pool(self, x, dim: int):
        if self.n == 1:
            return self._act(0, (x @ self._w(0)).amax(dim) + self._b(0))
        return self._pool_tail(self._act(0, x @ self._w(0) + self._b(0)), dim)

    def grouped_pool(self, xyz, feat, new_xyz, group):
        w0, b0 = self._w(0), self._b(0)
        # the offsets first: camera coordinates reach 70 m, so W_x x - W_x c would cancel
        gx = batched_gather(xyz, group) - new_xyz.unsqueeze(2)
        if feat is None:
            y = _linear(gx, w0, b0)
        else:  # the bias once per point, not per grouped copy
            y = gx @ w0[:3] + batched_gather(_linear(feat, w0[3:], b0), group)
        if self.n == 1:
            return self._act(0, y).amax(2)
        return self._pool_tail(self._act(0, y), 2)


def _linear(x: torch.Tensor, w: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``x @ w + b`` as one 2-D product (ONNX Runtime's Gemm), in ``x``'s shape."""
    shape = x.shape
    return (x.reshape(-1, shape[-1]) @ w + b).reshape(*shape[:-1], w.shape[-1])


class FusedFP(nn.Module):
    """An eval-mode ``FeaturePropagation`` whose first layer is applied to the coarse level's
    features before the three-NN interpolation: ``W_i (sum_j w_j f_(i_j)) = sum_j w_j (W_i
    f)_(i_j)``, so ``M`` coarse points are multiplied instead of ``N`` fine ones, and the three
    neighbours are gathered and weighted one at a time (no ``[N, 3, C]`` tensor)."""

    def __init__(self, fp: FeaturePropagation):
        super().__init__()
        self.mlp = FusedMLP(fp.mlp)
        self.cout = fp.cout

    def forward(self, skip, src_feat, idx, weight):
        m = self.mlp
        w0, b0 = m._w(0), m._b(0)
        cs = 0 if skip is None else skip.shape[-1]
        proj = src_feat @ w0[cs:]  # [B, M, C0]
        y = None
        for j in range(3):
            t = batched_gather(proj, idx[..., j]) * weight[..., j : j + 1]
            y = t if y is None else y + t
        y = y + b0 if skip is None else y + _linear(skip, w0[:cs], b0)
        return m._rest(m._act(0, y), 1, m.n)


def fuse(module: nn.Module) -> nn.Module:
    """An eval-mode copy of ``module`` with every ``MLP`` a ``FusedMLP`` and every
    ``FeaturePropagation`` a ``FusedFP``; ``module`` is untouched."""
    out = copy.deepcopy(module).eval()
    for _, child in list(out.named_modules()):
        for attr, sub in list(child.named_children()):
            if isinstance(sub, FeaturePropagation):
                setattr(child, attr, FusedFP(sub))
            elif isinstance(sub, MLP):
                setattr(child, attr, FusedMLP(sub))
    return out
