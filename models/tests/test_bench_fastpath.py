"""The fast training path equals the reference path.

* native index ops (fast_ops' C kernels): bitwise equal to ``index_ops`` / the numpy path;
* ``train.rpn_sample`` with the native inside tests: the same arrays as with numpy's;
* ``fast_train``'s RPN step and RCNN forward vs the modules' forward + ``train``'s losses: run in
  float64 both, outputs, losses and parameter gradients agree to 1e-6 relative (each tensor's
  largest difference over its largest value). Not exact because sums run in another order
  (index_add, the first layer before grouping, a sparse product); float64 because the reference
  itself is ill-conditioned in float32 (its own gradients move by ~1e-3 relative when the points
  move by one float32 ulp or when torch uses 2 threads instead of 1), which would hide nothing
  but also prove nothing;
* ``rcnn_cache``: a cached view gives the batch ``train.rcnn_batch`` builds on that view.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from cumodels import fast_ops, fast_train, index_ops, rcnn_cache
from cumodels import train as T
from cumodels.config import load_config
from cumodels.data import KittiDataset, augment
from cumodels.toydata import write_dataset

pytestmark = pytest.mark.skipif(not fast_ops.native_available(), reason="no C compiler for fast_ops' kernels")


def cloud(rng: np.random.Generator, n: int) -> np.ndarray:
    r = 2.0 + rng.exponential(12.0, n)
    az = rng.uniform(-0.7, 0.7, n)
    p = np.stack([r * np.sin(az), 1.7 + rng.normal(0, 0.03, n), r * np.cos(az)], 1)
    blob = rng.uniform([-15, 0.8, 5], [15, 1.7, 50], (10, 3))[rng.integers(0, 10, n)] + rng.normal(0, [0.8, 0.4, 1.6], (n, 3))
    p = np.where((rng.random(n) < 0.3)[:, None], blob, p)
    dup = rng.integers(0, n, n // 40)
    p[dup[: len(dup) // 2]] = p[dup[len(dup) // 2: 2 * (len(dup) // 2)]]
    return p.astype(np.float32)


def numpy_path(f, *a):
    with fast_ops.native(False):
        return f(*a)


@pytest.mark.parametrize("seed", [0, 1])
def test_native_index_ops_equal_reference(seed):
    rng = np.random.default_rng(seed)
    x = cloud(rng, 8192)
    c = fast_ops.fps(x, 1024)
    assert np.array_equal(c, numpy_path(fast_ops.fps, x, 1024))
    new = x[c]
    for r, k in ((0.8, 16), (1.6, 32), (0.05, 4)):
        assert np.array_equal(fast_ops.ball_query(x, new, r, k), numpy_path(fast_ops.ball_query, x, new, r, k))
    i0, w0 = numpy_path(fast_ops.three_nn, x, new)
    i1, w1 = fast_ops.three_nn(x, new)
    assert np.array_equal(i0, i1) and np.array_equal(w0, w1)
    # batched, as the RCNN's indices: [R, P, 3]
    xb = rng.normal(0, 1, (16, 128, 3)).astype(np.float32)
    xb[:, 64:] = xb[:, :64]  # cyclic pooling repeats points
    cb = fast_ops.fps(xb, 32)
    assert np.array_equal(cb, index_ops.fps(xb, 32))
    nb = np.take_along_axis(xb, cb[..., None], 1)
    assert np.array_equal(fast_ops.ball_query(xb, nb, 0.4, 16), index_ops.ball_query(xb, nb, 0.4, 16))
    ib, wb = fast_ops.three_nn(xb, nb)
    ir, wr = index_ops.three_nn(xb, nb)
    assert np.array_equal(ib, ir) and np.array_equal(wb, wr)


def test_native_pooling_and_boxes_equal_reference():
    rng = np.random.default_rng(3)
    x = cloud(rng, 6000)
    # a lattice with points exactly on box faces (0.25 m steps, boxes on the lattice)
    g = np.stack(np.meshgrid(*[np.arange(-8, 9, dtype=np.float32) * 0.25] * 3), -1).reshape(-1, 3)
    pts = np.concatenate([x, g + np.float32([0, 1, 20])])
    boxes = np.concatenate([
        np.c_[pts[rng.choice(len(pts), 40)].astype(np.float64), rng.uniform(1.2, 2, 40), rng.uniform(1.4, 2, 40),
              rng.uniform(3, 5, 40), rng.uniform(-3.2, 3.2, 40)],
        [[0, 2, 20, 1.0, 1.0, 2.0, 0.0], [0, 1.5, 20, 0.5, 0.5, 0.5, np.pi / 2]],
    ])
    for extra, p in ((1.0, 128), (0.0, 512), (0.2, 7)):
        got = fast_ops.roi_pool_many(pts, boxes, extra, p)
        want = index_ops.roi_pool_many(pts, boxes, extra, p)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
    for extra in (0.0, 0.2):
        got = fast_ops.points_in_boxes(pts, boxes, extra)
        want = numpy_path(fast_ops.points_in_boxes, pts, boxes, extra)
        assert got.dtype == bool and np.array_equal(got, want)


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = write_dataset(tmp_path_factory.mktemp("toy"), frames=4, seed=2, n_cars=4)
    cfg = load_config("lite8k-roisize")
    return cfg, KittiDataset(root, "train", cfg)


def test_rpn_sample_equal(toy):
    cfg, ds = toy
    for i in range(2):
        f = augment(ds.load(i), cfg.train.aug, np.random.default_rng(i))
        a = T.rpn_sample(cfg, f, np.random.default_rng(7))
        b = numpy_path(T.rpn_sample, cfg, f, np.random.default_rng(7))
        for k in ("points", "intensity", "label", "gt"):
            assert np.array_equal(a[k], b[k]), k
        for (c1, g1), (c2, g2) in zip(a["idx"]["sa"], b["idx"]["sa"]):
            assert np.array_equal(c1, c2) and all(np.array_equal(u, v) for u, v in zip(g1, g2))
        for (i1, w1), (i2, w2) in zip(a["idx"]["fp"], b["idx"]["fp"]):
            assert np.array_equal(i1, i2) and np.array_equal(w1, w2)


def rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-30))


def grads(model) -> dict:
    return {n: p.grad.detach().clone() for n, p in model.named_parameters() if p.grad is not None}


def test_rpn_step_equal(toy):
    cfg, ds = toy
    samples = []
    for i in range(2):
        f = augment(ds.load(i), cfg.train.aug, np.random.default_rng(i))
        s = T.rpn_sample(cfg, f, np.random.default_rng(10 + i))
        samples.append(dict(s, points=s["points"].astype(np.float64)))
    torch.manual_seed(0)
    ref = T.RPN(cfg).double().train()
    fast = copy.deepcopy(ref)
    torch.manual_seed(5)  # the same dropout draws
    pts, out = T.rpn_forward(ref, samples)
    l_ref, parts_ref = T.rpn_loss(cfg, pts, out, samples)
    l_ref.backward()
    torch.manual_seed(5)
    l_fast, parts_fast = fast_train.rpn_step_loss(cfg, fast, samples)
    l_fast.backward()
    assert parts_ref["fg"] == parts_fast["fg"] > 0
    assert abs(float(l_fast) - float(l_ref)) <= 1e-9 * abs(float(l_ref))
    gr, gf = grads(ref), grads(fast)
    assert gr.keys() == gf.keys()
    for k in gr:
        assert rel(gf[k], gr[k]) < 1e-6, k
    for (k, b1), (_, b2) in zip(ref.named_buffers(), fast.named_buffers()):
        assert torch.allclose(b1.double(), b2.double(), rtol=1e-9, atol=1e-12), k
    # the forward's outputs themselves
    with torch.no_grad():
        ref.eval(), fast.eval()
        feat, cls, reg = ref(pts, None, *T.pipeline.collate_rpn([s["idx"] for s in samples]))
        f2, c2, r2 = fast_train.rpn_forward(fast, pts, None, *T.pipeline.collate_rpn([s["idx"] for s in samples]))
        for a, b in ((f2, feat), (c2, cls), (r2, reg)):
            assert rel(a, b) < 1e-9


def test_rcnn_forward_and_grads_equal(toy):
    cfg, ds = toy
    torch.manual_seed(1)
    rpn = T.RPN(cfg).eval()
    frames = [augment(ds.load(i), cfg.train.aug, np.random.default_rng(i)) for i in range(2)]
    batch = T.rcnn_batch(cfg, rpn, frames, np.random.default_rng(3), train=True)
    assert len(batch["rois"]) > 0
    b64 = {k: (v.double() if torch.is_tensor(v) and v.is_floating_point() else v) for k, v in batch.items()}
    ref = T.RCNN(cfg, rpn.cout).double().train()
    fast = copy.deepcopy(ref)
    args = (b64["points"], b64["features"], b64["scores"], b64["rois"], b64["pooled"], b64["sa"])
    o_ref, o_fast = ref(*args), fast_train.rcnn_forward(fast, *args)
    for a, b in zip(o_fast, o_ref):
        assert rel(a, b) < 1e-9
    for kind in ("corner-laplace",):
        T.rcnn_loss(cfg, kind, o_ref, b64)[0].backward()
        T.rcnn_loss(cfg, kind, o_fast, b64)[0].backward()
    gr, gf = grads(ref), grads(fast)
    assert gr.keys() == gf.keys()
    for k in gr:
        assert rel(gf[k], gr[k]) < 1e-6, k
    # float32, as trained: outputs within 1e-4 relative
    ref32, fast32 = T.RCNN(cfg, rpn.cout).train(), None
    fast32 = copy.deepcopy(ref32)
    a32 = (batch["points"], batch["features"], batch["scores"], batch["rois"], batch["pooled"], batch["sa"])
    for a, b in zip(fast_train.rcnn_forward(fast32, *a32), ref32(*a32)):
        assert rel(a, b) < 1e-4


def test_cached_views_give_rcnn_batch(toy, tmp_path):
    cfg, ds = toy
    torch.manual_seed(2)
    rpn = T.RPN(cfg).eval()
    cache = rcnn_cache.ViewCache(tmp_path, cfg, rpn, ds, seed=0, views=2)
    for i in range(2):
        hits, misses = cache.hits, cache.misses
        v0 = cache.get(i, 1)
        assert cache.misses == misses + 1 and cache.path(i, 1).exists()
        v1 = cache.get(i, 1)
        assert cache.hits == hits + 1
        for k in ("points", "features", "scores", "proposals", "boxes"):
            assert np.array_equal(getattr(v0, k), getattr(v1, k))
        # the baseline's batch on the same view
        f, s = rcnn_cache.draw_view(cfg, ds, i, 1, 0)
        want = T.rcnn_batch(cfg, rpn, [f], np.random.default_rng(9), train=True, samples=[s])
        got = cache.batch([i], epoch=3, rng=np.random.default_rng(9))  # epoch 3: view 1
        assert len(v0.points) < len(s["points"])  # only the poolable points are stored
        for k in ("rois", "gt", "iou"):
            assert torch.equal(got[k], want[k]), k
        assert torch.equal(got["points"][got["pooled"]], want["points"][want["pooled"]])
        assert torch.allclose(got["features"][got["pooled"]], want["features"][want["pooled"]], rtol=1e-5, atol=1e-6)
        assert torch.allclose(got["scores"][got["pooled"]], want["scores"][want["pooled"]], rtol=1e-5, atol=1e-6)
        for (c1, g1), (c2, g2) in zip(got["sa"], want["sa"]):
            assert torch.equal(c1, c2) and torch.equal(g1, g2)
    assert rcnn_cache.rpn_digest(rpn) != rcnn_cache.rpn_digest(T.RPN(cfg))


def test_bn_relu_kernels_float32():
    """The C BatchNorm + ReLU (float32 training) against torch's, values and gradients."""
    torch.manual_seed(4)
    x = (torch.randn(5000, 24) * 3 + 1).requires_grad_()
    bn_ref = torch.nn.BatchNorm1d(24).train()
    with torch.no_grad():
        bn_ref.weight.uniform_(-1.5, 1.5)
        bn_ref.bias.uniform_(-0.5, 0.5)
    bn_fast = copy.deepcopy(bn_ref)
    g = torch.randn(5000, 24)
    y_ref = torch.relu(bn_ref(x))
    (gx_ref, gw_ref, gb_ref) = torch.autograd.grad(y_ref, (x, bn_ref.weight, bn_ref.bias), g)
    y = fast_train._bn_relu(bn_fast, x)
    (gx, gw, gb) = torch.autograd.grad(y, (x, bn_fast.weight, bn_fast.bias), g)
    for a, b in ((y, y_ref), (gx, gx_ref), (gw, gw_ref), (gb, gb_ref)):
        assert rel(a, b) < 1e-5
    assert torch.equal(bn_fast.running_mean, bn_ref.running_mean)
    assert torch.equal(bn_fast.running_var, bn_ref.running_var)
    assert int(bn_fast.num_batches_tracked) == int(bn_ref.num_batches_tracked) == 1


def test_bn_relu_max_float32():
    """BatchNorm + ReLU + group max (C group extremum, float32) against torch's layers + amax."""
    torch.manual_seed(6)
    y = (torch.randn(300, 16, 24) * 2 + 0.5)
    y[:, 8:] = y[:, :8]  # repeated members: ties
    y.requires_grad_()
    bn_ref = torch.nn.BatchNorm1d(24).train()
    with torch.no_grad():
        bn_ref.weight.uniform_(-1.5, 1.5)  # some negative scales: the minimum is the maximum
    bn_fast = copy.deepcopy(bn_ref)
    g = torch.randn(300, 24)
    want = torch.relu(bn_ref(y.reshape(-1, 24))).reshape(300, 16, 24).amax(1)
    got = fast_train.bn_relu_max(bn_fast, y)
    assert rel(got, want) < 1e-5
    w1 = torch.autograd.grad(want, (bn_ref.weight, bn_ref.bias), g)
    w2 = torch.autograd.grad(got, (bn_fast.weight, bn_fast.bias), g)
    for a, b in zip(w2, w1):
        assert rel(a, b) < 1e-4
    assert torch.equal(bn_fast.running_mean, bn_ref.running_mean)
    assert torch.equal(bn_fast.running_var, bn_ref.running_var)
