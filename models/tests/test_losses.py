"""Loss values vs hand computations, gradcheck in double, NLL finite for extreme inputs."""
import math

import numpy as np
import torch

from cumodels import geometry, losses
from cumodels.config import load_config
from cumodels.network import decode_residual, encode_residual


def test_nll_hand_values():
    x, mu, s = torch.tensor([1.0, 0.0, -2.0]), torch.tensor([0.5, 0.0, 1.0]), torch.tensor([0.0, -1.0, math.log(2)])
    want = [0 + math.log(2) + 0.5, -1 + math.log(2) + 0, math.log(2) + math.log(2) + 3 / 2]
    np.testing.assert_allclose(losses.laplace_nll(x, mu, s).numpy(), want, rtol=1e-6)


def test_nll_matches_laplace_density():
    b = 0.7
    x, mu = 1.3, 0.2
    p = math.exp(-abs(x - mu) / b) / (2 * b)
    got = losses.laplace_nll(torch.tensor(x), torch.tensor(mu), torch.tensor(math.log(b)))
    assert abs(float(got) + math.log(p)) < 1e-6


def test_nll_finite_extremes():
    big = torch.tensor([1e30, -1e30, 1e4, 0.0, -1e4], dtype=torch.float32)
    for s in (torch.tensor(-1e30), torch.tensor(1e30), torch.tensor(-80.0), torch.tensor(80.0), torch.tensor(0.0)):
        x = big.clone().requires_grad_(True)
        ss = s.expand(5).clone().requires_grad_(True)
        v = losses.laplace_nll(x.double() * 0 + x.double(), torch.zeros(5, dtype=torch.float64), ss.double())
        v.sum().backward()
        assert torch.isfinite(v).all(), (s, v)
        assert torch.isfinite(ss.grad).all() and torch.isfinite(x.grad).all()
    # float32 with realistic residuals and the clamp
    v = losses.laplace_nll(torch.tensor([1e3]), torch.tensor([0.0]), torch.tensor([-1e9]))
    assert torch.isfinite(v).all()


def test_nll_gradcheck():
    torch.manual_seed(0)
    x = torch.randn(6, dtype=torch.float64)
    mu = (x + torch.randn(6, dtype=torch.float64) * 0.5).requires_grad_(True)  # residuals away from 0
    s = torch.randn(6, dtype=torch.float64).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda m, t: losses.laplace_nll(x, m, t), (mu, s))


def test_residual_roundtrip_and_zero():
    rois = torch.tensor([[1.0, 1.6, 20, 1.5, 1.6, 3.9, 0.3], [-5, 1.7, 30, 1.4, 1.7, 4.2, -2.0]], dtype=torch.float64)
    gt = rois + torch.tensor([[0.2, 0.1, -0.3, 0.1, -0.1, 0.2, 0.1]] * 2, dtype=torch.float64)
    np.testing.assert_allclose(decode_residual(rois, encode_residual(rois, gt)).numpy(), gt.numpy(), atol=1e-9)
    np.testing.assert_allclose(decode_residual(rois, torch.zeros(2, 7, dtype=torch.float64)).numpy(), rois.numpy(), atol=1e-12)


def _setup():
    rois = torch.tensor([[1.0, 1.6, 20, 1.5, 1.6, 3.9, 0.3]], dtype=torch.float64)
    gt = torch.tensor([[1.3, 1.6, 20.2, 1.6, 1.7, 4.0, 0.3 + math.pi]], dtype=torch.float64)  # opposite heading
    return rois, gt


def test_corner_l1_hand_and_flip():
    rois, gt = _setup()
    res = torch.zeros(1, 7, dtype=torch.float64)
    boxes = decode_residual(rois, res)
    got = losses.stage2_reg_loss("corner-l1", rois, res, torch.zeros(1, 24, dtype=torch.float64), boxes, gt)
    pc = geometry.corners(boxes.numpy())[0]
    gc = geometry.corners(gt.numpy())[0]
    want = min(np.abs(pc - gc).sum(), np.abs(pc - gc[list(geometry.FLIP_PERM)]).sum())
    assert abs(float(got[0]) - want) < 1e-9
    # the flipped correspondence is the better one here (gt heading is opposite)
    assert np.abs(pc - gc[list(geometry.FLIP_PERM)]).sum() < np.abs(pc - gc).sum()


def test_corner_laplace_hand():
    rois, gt = _setup()
    res = torch.tensor([[0.01, 0.02, -0.01, 0.0, 0.05, 0.0, 0.02]], dtype=torch.float64)
    s = torch.linspace(-1, 1, 24, dtype=torch.float64)[None]
    boxes = decode_residual(rois, res)
    got = losses.stage2_reg_loss("corner-laplace", rois, res, s, boxes, gt)
    pc = geometry.corners(boxes.numpy())[0].reshape(-1)
    gcs = geometry.corners(gt.numpy())[0]
    sv = s.numpy()[0]
    cand = [np.sum(sv + math.log(2) + np.abs(g.reshape(-1) - pc) * np.exp(-sv)) for g in (gcs, gcs[list(geometry.FLIP_PERM)])]
    assert abs(float(got[0]) - min(cand)) < 1e-9


def test_l1_and_laplace_box_targets():
    rois, gt = _setup()
    res = torch.zeros(1, 7, dtype=torch.float64)
    l1 = losses.stage2_reg_loss("l1", rois, res, torch.zeros(1, 24, dtype=torch.float64), None, gt)
    tgt = encode_residual(rois, geometry.flip_boxes(gt))  # heading matched by the flip
    tgt[:, 6] = geometry.wrap_angle(tgt[:, 6])
    assert abs(float(l1[0]) - float(tgt.abs().sum())) < 1e-9
    lap = losses.stage2_reg_loss("laplace", rois, res, torch.zeros(1, 24, dtype=torch.float64), None, gt)
    assert abs(float(lap[0]) - float((math.log(2) + tgt.abs()).sum())) < 1e-9


def test_stage2_gradcheck_all_losses():
    torch.manual_seed(1)
    rois = torch.tensor([[1.0, 1.6, 20, 1.5, 1.6, 3.9, 0.3], [-4, 1.7, 30, 1.4, 1.7, 4.2, -2.0]], dtype=torch.float64)
    gt = rois + torch.tensor([[0.3, 0.1, -0.3, 0.1, -0.1, 0.2, 0.15], [-0.2, 0.05, 0.4, -0.1, 0.1, -0.2, -0.1]], dtype=torch.float64)
    res = (torch.randn(2, 7, dtype=torch.float64) * 0.01).requires_grad_(True)
    s = (torch.randn(2, 24, dtype=torch.float64) * 0.3).requires_grad_(True)
    for kind in losses.STAGE2_LOSSES:
        f = lambda r, t: losses.stage2_reg_loss(kind, rois, r, t, decode_residual(rois, r), gt)  # noqa: E731
        assert torch.autograd.gradcheck(f, (res, s)), kind


def test_focal_hand():
    lg, y = torch.tensor([0.0, 2.0]), torch.tensor([1.0, 0.0])
    got = losses.sigmoid_focal(lg, y, torch.ones(2), 0.25, 2.0)
    p = 1 / (1 + math.exp(-2))
    want = 0.25 * 0.5**2 * math.log(2) + 0.75 * p**2 * -math.log(1 - p)
    assert abs(float(got) - want) < 1e-6


def test_rpn_bins_roundtrip():
    cfg = load_config("lite")
    rng = np.random.default_rng(0)
    gt = torch.tensor(np.concatenate([rng.normal(0, 5, (20, 3)), rng.uniform(1.3, 4.5, (20, 3)), rng.uniform(-3.1, 3.1, (20, 1))], 1), dtype=torch.float32)
    pts = gt[:, :3] + torch.tensor(rng.uniform(-1.5, 1.5, (20, 3)), dtype=torch.float32)
    mean = torch.tensor(cfg.mean_size_hwl[0], dtype=torch.float32)
    t = losses.encode_rpn_targets(cfg, pts, gt, mean)
    lay = losses.bin_layout(cfg)
    reg = torch.zeros(20, 76)
    for k in ("x", "z", "ry"):
        reg[torch.arange(20), lay[k + "_bin"] + t[k + "_bin"]] = 10.0
        reg[torch.arange(20), lay[k + "_res"] + t[k + "_bin"]] = t[k + "_res"]
    reg[:, lay["y_res"]] = t["y_res"]
    reg[:, lay["size_res"] : lay["size_res"] + 3] = t["size_res"]
    dec = losses.decode_rpn(cfg, pts, reg, mean)
    np.testing.assert_allclose(dec[:, :6].numpy(), gt[:, :6].numpy(), atol=1e-4)
    np.testing.assert_allclose(geometry.wrap_angle(dec[:, 6] - gt[:, 6]).numpy(), 0, atol=1e-4)
    assert float(losses.rpn_reg_loss(cfg, reg, t)) < 0.1
