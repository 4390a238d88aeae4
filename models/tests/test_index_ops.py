"""Index ops against the committed shared test vectors, plus rule checks."""
import json
from pathlib import Path

import numpy as np
import pytest

from cumodels import index_ops, testvectors

VECTORS = Path(__file__).resolve().parents[1] / "testdata" / "index_ops.json"
DATA = json.loads(VECTORS.read_text())


@pytest.mark.parametrize("case", DATA["cases"], ids=lambda c: f"{c['op']}-{c['name']}")
def test_vector(case):
    for got, want in testvectors.run_case(case):
        assert got == want


def test_vectors_file_is_current():
    assert testvectors.build() == json.loads(json.dumps(testvectors.build())) == DATA


def test_fps_brute_force():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 3)).astype(np.float32)
    got = index_ops.fps(x, 10)
    sel = [0]
    for _ in range(9):
        d = np.min([[np.sum((p.astype(np.float64) - x[s].astype(np.float64)) ** 2) for s in sel] for p in x], 1)
        sel.append(int(np.argmax(d)))
    assert got.tolist() == sel


def test_ball_query_brute_force():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(80, 3)).astype(np.float32)
    c = x[:10]
    got = index_ops.ball_query(x, c, 0.9, 6)
    for i in range(10):
        inside = [j for j in range(80) if np.sum((x[j].astype(np.float64) - c[i]) ** 2) < 0.81][:6]
        want = inside + [inside[0]] * (6 - len(inside))
        assert got[i].tolist() == want


def test_three_nn_weights_sum_to_one_and_batched():
    rng = np.random.default_rng(5)
    u, k = rng.normal(size=(2, 20, 3)), rng.normal(size=(2, 7, 3))
    i, w = index_ops.three_nn(u, k)
    np.testing.assert_allclose(w.sum(-1), 1, atol=1e-6)
    i0, w0 = index_ops.three_nn(u[1], k[1])
    assert (i[1] == i0).all() and np.allclose(w[1], w0)


def test_roi_pool_rules():
    x = np.array([[0, 0, 0], [0.5, -0.5, 0], [5, 0, 0], [-0.5, -1.0, 0.2]], np.float32)
    box = np.array([0, 0, 0, 1.0, 1.0, 1.0, 0.0])  # y in [-1, 0], x,z in [-0.5, 0.5] (inclusive)
    idx, empty = index_ops.roi_pool(x, box, 0.0, 5)
    assert not empty and idx.tolist() == [0, 1, 3, 0, 1]
    idx, empty = index_ops.roi_pool(x, box, 0.0, 2)
    assert idx.tolist() == [0, 1]  # (k * 3) // 2 = 0, 1
    idx, empty = index_ops.roi_pool(x, box + [10, 0, 0, 0, 0, 0, 0], 0.0, 3)
    assert empty and idx.tolist() == [0, 0, 0]


def test_range_aware_training_budget_keeps_every_far_point():
    from cumodels import pipeline

    rng = np.random.default_rng(3)
    depth = np.concatenate([rng.uniform(0, 39.9, 500), rng.uniform(40, 70, 30)])
    rng.shuffle(depth)
    far = set(np.flatnonzero(depth >= 40).tolist())
    for sampler in (np.random.default_rng(1), None):  # training (random) and inference (deterministic)
        sel = pipeline.sample_points(len(depth), 64, sampler, depth, 40.0)
        assert len(sel) == 64 and np.all(np.diff(sel) >= 0)
        assert far <= set(sel.tolist())
        assert len(set(sel.tolist())) == 64  # enough near points: none repeated
    # the far points alone over budget: a subset of them, no near point
    sel = pipeline.sample_points(len(depth), 20, np.random.default_rng(2), depth, 40.0)
    assert set(sel.tolist()) <= far and len(set(sel.tolist())) == 20
    # too few points: all kept, some repeated
    sel = pipeline.sample_points(10, 16, np.random.default_rng(2), depth[:10], 40.0)
    assert set(sel.tolist()) == set(range(10)) and len(sel) == 16
    with pytest.raises(ValueError, match="depth"):
        pipeline.sample_points(10, 16, None, None, 40.0)
