"""The RCNN's optional ROI-size input of its box regression (``rcnn.reg_roi_size``)."""

import pytest
import torch

from cumodels.config import ConfigError, NetConfig, load_config, replace
from cumodels.network import RCNN, load_rcnn_init


def _inputs(cfg: NetConfig, n: int = 300, r: int = 5, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    c = 128
    points = torch.randn(n, 3, generator=g) * 5 + torch.tensor([0.0, 1.0, 20.0])
    feats = torch.randn(n, c, generator=g)
    scores = torch.rand(n, generator=g)
    size = torch.tensor([1.5, 1.6, 3.9]) * (1 + 0.2 * torch.randn(r, 3, generator=g)).clamp(0.5, 1.5)
    rois = torch.cat([torch.randn(r, 3, generator=g) * 3 + torch.tensor([0.0, 1.6, 20.0]), size,
                      torch.rand(r, 1, generator=g) * 6 - 3], 1)
    p = cfg.rcnn.num_points
    pooled = torch.randint(0, n, (r, p), generator=g)
    sa_idx, prev = [], p
    for sa in cfg.rcnn.sa:
        if sa.npoint == -1:
            break
        m, k = sa.npoint, sa.nsample
        sa_idx.append((torch.randint(0, prev, (r, m), generator=g), torch.randint(0, prev, (r, m, k), generator=g)))
        prev = m
    return points, feats, scores, rois, pooled, sa_idx


def test_lite8k_weights_load_into_the_roi_size_head_unchanged():
    base, ext = load_config("lite8k"), load_config("lite8k-roisize")
    assert ext.rcnn.reg_roi_size is True and base.rcnn.reg_roi_size is False
    torch.manual_seed(3)
    a = RCNN(base, 128).eval()
    with torch.no_grad():  # non-trivial BatchNorm statistics and weights
        for m in a.modules():
            if isinstance(m, torch.nn.BatchNorm1d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
        a.reg_head[-1].weight.normal_(std=0.1)
    b = RCNN(ext, 128).eval()
    load_rcnn_init(b, a.state_dict())
    w = b.state_dict()["reg_head.0.net.0.weight"]
    assert w.shape[1] == a.state_dict()["reg_head.0.net.0.weight"].shape[1] + 3
    assert torch.count_nonzero(w[:, -3:]) == 0
    x = _inputs(base)
    with torch.no_grad():
        for u, v in zip(a(*x), b(*x)):
            torch.testing.assert_close(u, v, rtol=1e-5, atol=1e-6)  # zeros change the sum order only


def test_the_roi_size_reaches_the_residual_once_trained():
    cfg = load_config("lite8k-roisize")
    torch.manual_seed(4)
    net = RCNN(cfg, 128).eval()
    x = list(_inputs(cfg))
    with torch.no_grad():
        net.reg_head[0].net[0].weight[:, -3:].normal_(std=1.0)
        res = net(*x)[1]
        rois = x[3].clone()
        rois[:, 4] *= 1.3  # only the ROI's width changes; the pooled points are the same indices
        x[3] = rois
        res2 = net(*x)[1]
    assert (res2 - res).abs().max() > 1e-4


def test_reg_roi_size_must_be_a_bool():
    with pytest.raises(ConfigError, match=r"rcnn\.reg_roi_size: expected bool, got 1"):
        replace(load_config("lite8k"), {"rcnn.reg_roi_size": 1})
