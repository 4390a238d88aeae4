"""Corner order and box convention identical to crates/cu-core/src/box3.rs."""
import math

import numpy as np
import torch

from cumodels import geometry


def test_corners_match_box3_table():
    # box3.rs: local (sx*l/2, top ? -h : 0, sz*w/2), camera = R(ry) local + location,
    # R(ry) = [[c,0,s],[0,1,0],[-s,0,c]]. Hand-computed for ry = pi/2 (c=0, s=1):
    # camera x = x + lz, camera z = z - lx.
    b = np.array([1.0, 2.0, 10.0, 1.5, 2.0, 4.0, math.pi / 2])
    want = np.array([
        [2.0, 2.0, 8.0], [0.0, 2.0, 8.0], [0.0, 2.0, 12.0], [2.0, 2.0, 12.0],
        [2.0, 0.5, 8.0], [0.0, 0.5, 8.0], [0.0, 0.5, 12.0], [2.0, 0.5, 12.0],
    ])
    np.testing.assert_allclose(geometry.corners(b), want, atol=1e-12)


def test_corners_ry0_signs():
    b = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 4.0, 0.0])
    c = geometry.corners(b)
    np.testing.assert_allclose(c[0], [2, 0, 1])
    np.testing.assert_allclose(c[1], [2, 0, -1])
    np.testing.assert_allclose(c[2], [-2, 0, -1])
    np.testing.assert_allclose(c[3], [-2, 0, 1])
    np.testing.assert_allclose(c[4:], c[:4] - np.array([0, 1, 0]))


def test_paper_eq1_equivalence():
    # eq. 1: M(psi) (±l/2, ±h/2, ±w/2) + geometric centre, psi = pi/2 - ry.
    rng = np.random.default_rng(1)
    for _ in range(10):
        b = np.concatenate([rng.normal(0, 5, 3), rng.uniform(1, 4, 3), rng.uniform(-3, 3, 1)])
        x, y, z, h, w, l, ry = b
        psi = math.pi / 2 - ry
        M = np.array([[math.sin(psi), 0, math.cos(psi)], [0, 1, 0], [-math.cos(psi), 0, math.sin(psi)]])
        c = np.array([x, y - h / 2, z])
        got = geometry.corners(b)
        for k, (sx, top, sz) in enumerate(geometry.CORNER_SIGNS):
            local = np.array([sx * l / 2, h / 2 - top * h, sz * w / 2])
            np.testing.assert_allclose(got[k], M @ local + c, atol=1e-9)


def test_flip_perm_and_torch_numpy_agree():
    b = np.array([[1.0, 1.5, 20.0, 1.5, 1.6, 3.9, 0.4]])
    c = geometry.corners(b)[0]
    cf = geometry.corners(geometry.flip_boxes(b))[0]
    np.testing.assert_allclose(cf, c[list(geometry.FLIP_PERM)], atol=1e-9)
    ct = geometry.corners(torch.tensor(b))[0].numpy()
    np.testing.assert_allclose(ct, c, atol=1e-12)


def test_iou_and_nms():
    a = np.array([[0, 0, 10, 1.5, 2, 4, 0.0]])
    assert abs(geometry.iou3d_matrix(a, a)[0, 0] - 1) < 1e-9
    # rotation by pi: same box
    assert abs(geometry.iou3d_matrix(a, geometry.flip_boxes(a))[0, 0] - 1) < 1e-9
    b = a.copy()
    b[0, 0] += 2  # half overlap in x (length 4 along x)
    assert abs(geometry.iou3d_matrix(a, b)[0, 0] - 1 / 3) < 1e-9
    b2 = a.copy()
    b2[0, 1] += 0.75  # half the height
    assert abs(geometry.iou3d_matrix(a, b2)[0, 0] - 1 / 3) < 1e-9
    keep = geometry.nms_bev(np.concatenate([a, b, a + [[50, 0, 0, 0, 0, 0, 0]]]), np.array([0.9, 0.8, 0.7]), 0.2, 10)
    assert keep.tolist() == [0, 2]
