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


# ------------------------------------------------ vectorised IoU / NMS vs the pure-Python reference


def _rand_boxes(rng, n, spread, size=(0.5, 4.0)):
    return np.concatenate(
        [rng.normal(0, spread, (n, 3)), rng.uniform(*size, (n, 3)), rng.uniform(-math.pi, math.pi, (n, 1))], 1
    )


def _special_pairs():
    """(a, b) rows: identical, rotated 90 / 180 degrees about the same centre, shared edges,
    touching corners, disjoint, containment, same footprint at other heights, degenerate."""
    base = np.array([1.0, 1.5, 10.0, 1.5, 2.0, 4.0, 0.3])
    out = []

    def add(b, **kw):
        c = base.copy() if b is None else np.array(b, dtype=np.float64)
        for k, v in kw.items():
            c["xyzhwlr".index(k[0]) if k != "ry" else 6] += v
        out.append((base.copy(), c))

    add(None)
    add(None, ry=math.pi / 2)
    add(None, ry=math.pi)
    add(None, ry=-math.pi / 2)
    # shared edges (the box is l=4 along its heading, w=2 across): shifted by exactly l or w
    c, s = math.cos(0.3), math.sin(0.3)
    for dl, dw in [(4.0, 0.0), (0.0, 2.0), (4.0, 2.0), (2.0, 0.0), (0.0, 1.0), (-4.0, 0.0), (2.0, 1.0)]:
        b = base.copy()
        b[0] += c * dl + s * dw
        b[2] += -s * dl + c * dw
        out.append((base.copy(), b))
    # axis-aligned shared edges, exact in binary
    a0 = np.array([0.0, 0.0, 0.0, 1.0, 2.0, 4.0, 0.0])
    for dx, dz in [(4.0, 0.0), (0.0, 2.0), (4.0, 2.0), (2.0, 1.0), (1.0, 0.0), (0.0, 0.5)]:
        out.append((a0.copy(), a0 + [dx, 0, dz, 0, 0, 0, 0]))
    out.append((a0.copy(), a0 + [0, 0, 0, 0, 0, 0, math.pi / 2]))
    # disjoint, far and near
    add(None, x=50.0)
    add(None, z=-3.0, ry=0.2)
    # containment both ways, and concentric different sizes
    small = base.copy(); small[3:6] *= 0.4
    out.append((base.copy(), small)); out.append((small, base.copy()))
    small2 = small.copy(); small2[6] += 1.1; small2[0] += 0.3
    out.append((base.copy(), small2)); out.append((small2, base.copy()))
    # same footprint, vertical overlap / none / touching
    for dy in (0.75, 1.5, 3.0, -1.5):
        add(None, y=dy)
    # degenerate width or length
    d = base.copy(); d[4] = 0.0
    out.append((base.copy(), d)); out.append((d, base.copy()))
    a = np.stack([p[0] for p in out]); b = np.stack([p[1] for p in out])
    return a, b


def test_fast_iou_matches_reference_special_pairs():
    a, b = _special_pairs()
    for bev in (False, True):
        want = np.array([geometry.iou3d_matrix_reference(a[k], b[k], bev)[0, 0] for k in range(len(a))])
        got = np.array([geometry.iou3d_matrix(a[k], b[k], bev)[0, 0] for k in range(len(a))])
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
        # and as one matrix (all cross pairs too)
        np.testing.assert_allclose(geometry.iou3d_matrix(a, b, bev), geometry.iou3d_matrix_reference(a, b, bev), rtol=0, atol=1e-9)
    # sanity values of the specials
    iou = geometry.iou3d_matrix(a[:4], b[:4])
    np.testing.assert_allclose(np.diag(iou), [1, 2 * 2 / (16 - 4), 1, 2 * 2 / (16 - 4)], atol=1e-9)


def test_fast_iou_matches_reference_random():
    rng = np.random.default_rng(7)
    for spread, na, nb in [(1.0, 60, 50), (3.0, 80, 70), (10.0, 40, 90)]:
        a, b = _rand_boxes(rng, na, spread), _rand_boxes(rng, nb, spread)
        # near-duplicates of a too
        b = np.concatenate([b, a[:20] + rng.normal(0, 1e-3, (20, 7)), a[20:25]])
        for bev in (False, True):
            want = geometry.iou3d_matrix_reference(a, b, bev)
            got = geometry.iou3d_matrix(a, b, bev)
            assert (want > 0).sum() > 20
            np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)
            assert np.array_equal(got > 0, want > 0)
    assert geometry.iou3d_matrix(np.zeros((0, 7)), a).shape == (0, len(a))
    assert geometry.iou3d_matrix(a, np.zeros((0, 7))).shape == (len(a), 0)


def test_fast_iou_chunking(monkeypatch):
    rng = np.random.default_rng(3)
    a = _rand_boxes(rng, 40, 1.0)
    want = geometry.iou3d_matrix(a, a)
    monkeypatch.setattr(geometry, "PAIR_CHUNK", 7)
    assert np.array_equal(geometry.iou3d_matrix(a, a), want)


def _clusters(rng, n, ncars, spread, size_sd=0.1, ry_sd=0.3):
    cars = np.concatenate([rng.uniform(-15, 15, (ncars, 1)), rng.uniform(0.5, 2, (ncars, 1)), rng.uniform(5, 50, (ncars, 1)),
                           np.tile([[1.5, 1.6, 3.9]], (ncars, 1)), rng.uniform(-math.pi, math.pi, (ncars, 1))], 1)
    c = cars[rng.integers(0, ncars, n)]
    c[:, :3] += rng.normal(0, spread, (n, 3))
    c[:, 3:6] *= np.exp(rng.normal(0, size_sd, (n, 3)))
    c[:, 6] += rng.normal(0, ry_sd, n)
    return c


def test_fast_nms_keeps_reference_indices_1024():
    rng = np.random.default_rng(11)
    # loose clusters (keep fills up), near-identical ones (most suppressed: every box is compared
    # with all kept ones), stage-2's 0.1
    cases = [(6, 0.3, 0.1, 0.3, 0.85, 64), (30, 0.02, 0.005, 0.005, 0.85, 64), (10, 0.04, 0.01, 0.01, 0.8, 64),
             (3, 0.6, 0.1, 0.3, 0.8, 64), (12, 0.2, 0.1, 0.3, 0.1, 100)]
    for ncars, spread, size_sd, ry_sd, thresh, post in cases:
        boxes = _clusters(rng, 1024, ncars, spread, size_sd, ry_sd)
        scores = rng.uniform(0, 1, 1024).astype(np.float32)
        scores[:50] = scores[50:100]  # ties: lower index first
        want = geometry.nms_bev_reference(boxes, scores, thresh, post)
        got = geometry.nms_bev(boxes, scores, thresh, post)
        assert got.dtype == want.dtype and got.tolist() == want.tolist()
        assert len(want) > 5


def test_fast_nms_threshold_ties_and_edge_cases():
    rng = np.random.default_rng(5)
    boxes = _clusters(rng, 40, 2, 0.4)
    scores = rng.uniform(0, 1, 40)
    ref_iou = geometry.iou3d_matrix_reference(boxes, boxes, bev_only=True)
    # thresholds exactly at reference IoU values: `>` must decide as the reference does
    for t in ref_iou[(ref_iou > 0.05) & (ref_iou < 0.95)][:15]:
        assert geometry.nms_bev(boxes, scores, float(t), 64).tolist() == geometry.nms_bev_reference(boxes, scores, float(t), 64).tolist()
    for mk in (0, 1, 3):
        assert geometry.nms_bev(boxes, scores, 0.5, mk).tolist() == geometry.nms_bev_reference(boxes, scores, 0.5, mk).tolist()
    assert geometry.nms_bev(np.zeros((0, 7)), np.zeros(0), 0.5, 10).tolist() == []


def test_wrap_angle_matches_the_shared_vectors():
    """models/testdata/angles.json pins wrap_angle bit for bit (cu-core checks the same file)."""
    import json
    from pathlib import Path

    from cumodels.testvectors import angle_vectors

    path = Path(__file__).resolve().parents[1] / "testdata" / "angles.json"
    stored = json.loads(path.read_text())
    assert stored == angle_vectors()
    for kind, dt in (("f64", np.float64), ("f32", np.float32)):
        pi = dt(math.pi)
        for _, y in stored[kind]:
            w = np.array([y], dtype=np.uint64 if kind == "f64" else np.uint32).view(dt)[0]
            assert -pi <= w <= pi
