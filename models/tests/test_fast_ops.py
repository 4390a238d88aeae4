"""fast_ops (voxel-grid ball query / three-NN, buffered FPS) equal the reference index_ops."""
import json
from pathlib import Path

import numpy as np
import pytest

from cumodels import fast_ops, index_ops
from cumodels.config import load_config

VECTORS = Path(__file__).resolve().parents[1] / "testdata" / "index_ops.json"


def lidar_like(rng, n):
    """A KITTI-like FOV crop in camera rect: dense near the sensor, flat ground, car blobs."""
    r = 2.0 + rng.exponential(12.0, n)
    az = rng.uniform(-0.7, 0.7, n)
    x, z = r * np.sin(az), r * np.cos(az)
    y = 1.7 + rng.normal(0, 0.03, n)
    obj = rng.random(n) < 0.3
    centres = rng.uniform([-15, 0.8, 5], [15, 1.7, 50], (12, 3))
    c = centres[rng.integers(0, 12, n)]
    blob = c + rng.normal(0, [0.8, 0.4, 1.6], (n, 3))
    p = np.where(obj[:, None], blob, np.stack([x, y, z], 1))
    dup = rng.integers(0, n, n // 50)  # exact duplicates: ties
    p[dup[: len(dup) // 2]] = p[dup[len(dup) // 2 : 2 * (len(dup) // 2)]]
    return p.astype(np.float32)


def check_ball(x, c, r, k):
    assert np.array_equal(fast_ops.ball_query(x, c, r, k), index_ops.ball_query(x, c, r, k))


def check_3nn(u, k):
    i0, w0 = index_ops.three_nn(u, k)
    i1, w1 = fast_ops.three_nn(u, k)
    assert i1.dtype == np.int64 and w1.dtype == np.float32
    assert np.array_equal(i0, i1)
    np.testing.assert_allclose(w1, w0, rtol=0, atol=1e-7)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lite_rpn_levels_equal(seed):
    """Every RPN level of the lite config on a 4096-point lidar-like cloud."""
    cfg = load_config("lite")
    rng = np.random.default_rng(seed)
    levels = [lidar_like(rng, cfg.points.num_points)]
    for sa in cfg.rpn.sa:
        cur = levels[-1]
        c = fast_ops.fps(cur, sa.npoint)
        assert np.array_equal(c, index_ops.fps(cur, sa.npoint))
        new = cur[c]
        for r, k in zip(sa.radius, sa.nsample):
            check_ball(cur, new, r, k)
        levels.append(new)
    for a, b in zip(levels[:-1], levels[1:]):
        check_3nn(a, b)


def test_uniform_and_boundary_radii():
    rng = np.random.default_rng(7)
    x = rng.uniform(-20, 20, (3000, 3)).astype(np.float32)
    c = x[rng.choice(3000, 700, replace=False)]
    for r in (0.3, 1.0, 2.5, 9.0):
        check_ball(x, c, r, 16)
    # Points exactly at distance r on a lattice: d2 == r*r must be excluded (strict <).
    g = np.stack(np.meshgrid(*[np.arange(-12, 13, dtype=np.float32) * 0.5] * 3), -1).reshape(-1, 3)
    check_ball(g, g[::7], 0.5, 8)
    check_ball(g, g[::7], 1.0, 32)
    check_3nn(g, g[::5])  # many exact ties in d2: lower index first


def test_off_cloud_queries_and_fallbacks():
    rng = np.random.default_rng(8)
    k = rng.normal(0, 1, (400, 3)).astype(np.float32)
    u = np.concatenate([rng.normal(0, 1, (300, 3)), rng.uniform(-200, 200, (50, 3))]).astype(np.float32)
    check_3nn(u, k)  # far unknowns take the reference fallback
    c = rng.uniform(-50, 50, (300, 3)).astype(np.float32)
    check_ball(k, c, 0.7, 5)  # centres with no point inside: rows all 0


def test_small_and_batched_delegate():
    rng = np.random.default_rng(9)
    x = rng.normal(size=(32, 128, 3)).astype(np.float32)
    c = index_ops.fps(x, 32)
    assert np.array_equal(fast_ops.fps(x, 32), c)
    new = np.take_along_axis(x, c[..., None], 1)
    assert np.array_equal(fast_ops.ball_query(x, new, 0.4, 16), index_ops.ball_query(x, new, 0.4, 16))
    assert np.array_equal(fast_ops.fps(x[0], 200), index_ops.fps(x[0], 200))  # m > N repeats 0


@pytest.mark.parametrize("small", [fast_ops.SMALL, 0])
def test_shared_vectors_with_fast_ops(monkeypatch, small):
    """The shared JSON cases; with SMALL = 0 even these tiny ones take the grid paths."""
    monkeypatch.setattr(fast_ops, "SMALL", small)
    data = json.loads(VECTORS.read_text())
    seen = set()
    for case in data["cases"]:
        op = case["op"]
        if op == "fps":
            got = fast_ops.fps(np.asarray(case["xyz"], np.float32), case["m"])
            assert got.tolist() == case["expected"]
        elif op == "ball_query":
            x, c = np.asarray(case["xyz"], np.float32), np.asarray(case["centers"], np.float32)
            got = fast_ops.ball_query(x, c, case["radius"], case["nsample"])
            assert got.tolist() == case["expected"]
        elif op == "three_nn":
            u, k = np.asarray(case["unknown"], np.float32), np.asarray(case["known"], np.float32)
            i, w = fast_ops.three_nn(u, k)
            assert i.tolist() == case["expected_idx"]
            np.testing.assert_allclose(w, np.asarray(case["expected_weight"]), rtol=0, atol=case["weight_atol"])
        else:
            continue
        seen.add(op)
    assert seen == {"fps", "ball_query", "three_nn"}


def test_grid_paths_on_small_inputs(monkeypatch):
    monkeypatch.setattr(fast_ops, "SMALL", 0)
    rng = np.random.default_rng(10)
    for n in (3, 5, 40, 300):
        x = lidar_like(rng, n)
        check_ball(x, x[: max(1, n // 3)], 1.2, 6)
        check_3nn(x, x[fast_ops.fps(x, 3 if n < 10 else n // 4)])


def test_index_ops_run_cu_infers_rust_code():
    """FPS, ball query, three-NN and ROI pooling go to cu_kitti.index_ops (the code `cu detect`
    runs) in the project's venv, where `make test` installs the wheel before these tests; with
    `native(False)` the numpy code gives the same results."""
    from unittest import mock

    assert fast_ops.rust_available(), "cu_kitti is not installed: make wheel"
    rng = np.random.default_rng(5)
    xyz = np.round(rng.uniform([-20, -1, 0], [20, 2, 50], (3000, 3)) * 4).astype(np.float32) / 4
    boxes = np.array([[0, 1, 10, 1.5, 1.6, 3.9, 0.3], [5, 1, 30, 1.5, 1.6, 3.9, -1.0]])
    rust = fast_ops._load_rust()
    calls = []
    spy = {n: (lambda f, n=n: lambda *a: calls.append(n) or f(*a))(getattr(rust, n))
           for n in ("fps", "ball_query", "three_nn", "roi_pool_many")}
    with mock.patch.multiple(rust, **spy):
        c = fast_ops.fps(xyz, 256)
        g = fast_ops.ball_query(xyz, xyz[c], 1.6, 16)
        i, w = fast_ops.three_nn(xyz, xyz[c])
        pooled, empty = fast_ops.roi_pool_many(xyz, boxes, 1.0, 64)
    assert calls == ["fps", "ball_query", "three_nn", "roi_pool_many"]
    with fast_ops.native(False):
        assert (fast_ops.fps(xyz, 256) == c).all()
        assert (fast_ops.ball_query(xyz, xyz[c], 1.6, 16) == g).all()
        i2, w2 = fast_ops.three_nn(xyz, xyz[c])
        assert (i2 == i).all() and np.allclose(w2, w, atol=1e-6, rtol=0)
        p2, e2 = fast_ops.roi_pool_many(xyz, boxes, 1.0, 64)
        assert (p2 == pooled).all() and (e2 == empty).all()
    assert (index_ops.fps(xyz, 256) == c).all()
