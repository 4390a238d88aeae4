"""cu_kitti.index_ops (cu-infer's Rust index ops through PyO3) against the shared vectors of the
Python reference (models/testdata/index_ops.json), against brute force on larger clouds (the
binding runs the grid variants), and bad input raising ValueError that names the argument."""

import json
from pathlib import Path

import numpy as np
import pytest

from cu_kitti import index_ops

VECTORS = Path(__file__).resolve().parents[3] / "models" / "testdata" / "index_ops.json"
CASES = json.loads(VECTORS.read_text())["cases"]


def f32(a):
    return np.asarray(a, dtype=np.float32).reshape(-1, 3)


def cases(op):
    found = [c for c in CASES if c["op"] == op]
    assert found, f"no {op} case in {VECTORS}"
    return found


@pytest.mark.parametrize("case", cases("fps"), ids=lambda c: c["name"])
def test_fps_matches_the_shared_vectors(case):
    got = index_ops.fps(f32(case["xyz"]), case["m"])
    assert got.dtype == np.int64 and got.tolist() == case["expected"]


@pytest.mark.parametrize("case", cases("ball_query"), ids=lambda c: c["name"])
def test_ball_query_matches_the_shared_vectors(case):
    got = index_ops.ball_query(f32(case["xyz"]), f32(case["centers"]), case["radius"], case["nsample"])
    assert got.shape == (len(case["centers"]), case["nsample"]) and got.tolist() == case["expected"]


@pytest.mark.parametrize("case", cases("three_nn"), ids=lambda c: c["name"])
def test_three_nn_matches_the_shared_vectors(case):
    idx, w = index_ops.three_nn(f32(case["unknown"]), f32(case["known"]))
    assert idx.tolist() == case["expected_idx"]
    assert w.dtype == np.float32
    np.testing.assert_allclose(w, np.asarray(case["expected_weight"]), atol=case["weight_atol"], rtol=0)


@pytest.mark.parametrize("case", cases("roi_pool"), ids=lambda c: c["name"])
def test_roi_pool_matches_the_shared_vectors(case):
    idx, empty = index_ops.roi_pool(f32(case["xyz"]), case["box"], case["extra_width"], case["num_points"])
    assert idx.tolist() == case["expected"] and empty is case["expected_empty"]


def d2(a, b):
    """Squared distances as the rules compute them: float64 from float32, dx*dx + dy*dy + dz*dz."""
    d = a.astype(np.float64)[:, None, :] - b.astype(np.float64)[None, :, :]
    return d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2]


@pytest.fixture(scope="module")
def cloud():
    rng = np.random.default_rng(3)
    # A street-like cloud: most points near the ground plane, on a quantised grid so that
    # exact ties and points on a ball's boundary occur.
    xyz = np.round(rng.uniform([-20, -1, 0], [20, 2, 50], (3000, 3)) * 8) / 8
    return xyz.astype(np.float32)


def test_ball_query_equals_brute_force_on_a_large_cloud(cloud):
    centres = cloud[::37]
    for r, k in [(0.5, 16), (1.0, 32), (2.0, 8)]:
        got = index_ops.ball_query(cloud, centres, r, k)
        inside = d2(centres, cloud) < r * r
        for row, mask in zip(got, inside):
            hits = np.flatnonzero(mask)[:k]
            want = np.concatenate([hits, np.full(k - len(hits), hits[0] if len(hits) else 0)])
            assert row.tolist() == want.tolist()


def test_three_nn_equals_brute_force_on_a_large_cloud(cloud):
    known, unknown = cloud[::5], cloud[1::7]
    idx, w = index_ops.three_nn(unknown, known)
    dist = d2(unknown, known)
    want = np.argsort(dist, axis=1, kind="stable")[:, :3]
    assert idx.tolist() == want.tolist()
    recip = 1.0 / (np.sqrt(np.take_along_axis(dist, want, 1)) + 1e-8)
    np.testing.assert_allclose(w, recip / recip.sum(1, keepdims=True), atol=1e-6, rtol=0)


def test_fps_picks_the_farthest_point_each_time(cloud):
    idx = index_ops.fps(cloud, 64)
    assert idx[0] == 0 and len(set(idx.tolist())) == 64
    dist = d2(cloud, cloud[idx[:1]])[:, 0]
    for j in idx[1:]:
        assert j == int(np.argmax(dist))  # first maximum: ties to the lowest index
        dist = np.minimum(dist, d2(cloud, cloud[[j]])[:, 0])


def test_batched_calls_equal_one_cloud_at_a_time(cloud):
    xyz = cloud[:2400].reshape(4, 600, 3)
    idx = index_ops.fps(xyz, 50)
    assert idx.shape == (4, 50) and all((idx[b] == index_ops.fps(xyz[b], 50)).all() for b in range(4))
    centres = np.take_along_axis(xyz, idx[..., None], axis=1)
    g = index_ops.ball_query(xyz, centres, 1.5, 8)
    assert g.shape == (4, 50, 8)
    assert all((g[b] == index_ops.ball_query(xyz[b], centres[b], 1.5, 8)).all() for b in range(4))
    i, w = index_ops.three_nn(xyz, centres)
    assert i.shape == w.shape == (4, 600, 3)
    for b in range(4):
        ib, wb = index_ops.three_nn(xyz[b], centres[b])
        assert (i[b] == ib).all() and (w[b] == wb).all()
    # Two leading dims, and an empty cloud.
    assert index_ops.fps(xyz.reshape(2, 2, 600, 3), 5).shape == (2, 2, 5)
    assert index_ops.fps(np.zeros((3, 0, 3), np.float32), 5).shape == (3, 0)


def test_roi_pool_many_equals_roi_pool_per_box():
    case = next(c for c in cases("roi_pool") if c["name"] == "dense")
    xyz = f32(case["xyz"])
    boxes = [c["box"] for c in cases("roi_pool")]
    idx, empty = index_ops.roi_pool_many(xyz, boxes, 0.5, 16)
    assert idx.shape == (len(boxes), 16) and empty.dtype == bool
    for b, row, e in zip(boxes, idx, empty):
        one, one_empty = index_ops.roi_pool(xyz, b, 0.5, 16)
        assert row.tolist() == one.tolist() and e == one_empty
    idx, empty = index_ops.roi_pool_many(xyz, [], 0.5, 16)
    assert idx.shape == (0, 16) and empty.shape == (0,)


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: index_ops.fps(np.zeros((4, 3)), 2), "xyz: expected a float32 numpy array of shape \\(N, 3\\), got a float64"),
        (lambda: index_ops.fps(np.zeros((4, 4), np.float32), 2), "xyz: expected shape \\(N, 3\\).*\\(4, 4\\)"),
        (lambda: index_ops.fps(np.array([[0, 0, np.nan]], np.float32), 1), "xyz: point 0 has a non-finite"),
        (lambda: index_ops.ball_query(np.zeros((4, 3), np.float32), [[0, 0, 0]], 1.0, 2), "centres: expected a float32"),
        (lambda: index_ops.ball_query(np.zeros((4, 3), np.float32), np.zeros((1, 3), np.float32), -1.0, 2), "radius"),
        (lambda: index_ops.three_nn(np.zeros((4, 3), np.float32), np.zeros((2, 3), np.float32)), "at least 3 known points, got 2"),
        (lambda: index_ops.roi_pool(np.zeros((4, 3), np.float32), [0, 0, 0, 1, 1, float("inf"), 0], 0.5, 4), "box: expected 7 finite"),
        (lambda: index_ops.roi_pool(np.zeros((4, 3), np.float32), [0, 0, 0, 1, 1, 1, 0], -0.5, 4), "extra_width"),
        (lambda: index_ops.roi_pool_many(np.zeros((4, 3), np.float32), [[0] * 7, [0, 0, float("nan"), 1, 1, 1, 0]], 0.5, 4), "boxes\\[1\\]: expected 7 finite"),
        (lambda: index_ops.roi_pool(np.zeros((2, 4, 3), np.float32), [0, 0, 0, 1, 1, 1, 0], 0.5, 4), "xyz: expected shape \\(N, 3\\), got"),
        (lambda: index_ops.ball_query(np.zeros((2, 4, 3), np.float32), np.zeros((3, 1, 3), np.float32), 1.0, 2), "leading shapes differ, \\(2\\) against \\(3\\)"),
    ],
)
def test_bad_input_raises_a_value_error_naming_the_argument(call, message):
    with pytest.raises(ValueError, match=message):
        call()
