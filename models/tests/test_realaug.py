"""Real-scan training data: mixed sets, GT-box sampling, object / beam / point dropout."""

import numpy as np
import pytest

from cumodels import geometry, realaug, toydata, train
from cumodels.config import load_config
from cumodels.data import KittiDataset


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = tmp_path_factory.mktemp("toy")
    toydata.write_dataset(root, frames=4, seed=11)
    return root


def test_parse_set():
    assert realaug.parse_set("/a/b") == ("/a/b", "train", 1)
    assert realaug.parse_set("/a/b:val") == ("/a/b", "val", 1)
    assert realaug.parse_set("/a/b:train:8") == ("/a/b", "train", 8)
    with pytest.raises(ValueError):
        realaug.parse_set("/a:b:0")
    with pytest.raises(ValueError):
        realaug.parse_set("/a:b:1:2")


def test_mixed_dataset_repeats_each_set(toy):
    cfg = load_config("lite")
    mix = realaug.MixedDataset([(str(toy), "train", 1), (str(toy), "val", 3)], cfg)
    n_train = len(KittiDataset(toy, "train", cfg))
    n_val = len(KittiDataset(toy, "val", cfg))
    assert len(mix) == n_train + 3 * n_val
    assert mix.ids[n_train:] == KittiDataset(toy, "val", cfg).ids * 3
    f = mix.load(n_train)
    assert f.id == KittiDataset(toy, "val", cfg).ids[0]


def test_gt_sample_pastes_without_overlap(toy):
    cfg = load_config("lite")
    db = realaug.GtDatabase.build(toy, "train", cfg, min_points=5)
    assert len(db) > 0
    ds = KittiDataset(toy, "train", cfg)
    f = ds.load(0)
    target = len(f.boxes) + 3
    g = realaug.gt_sample(f, db, np.random.default_rng(0), target)
    added = g.boxes[len(f.boxes):]
    assert len(g.boxes) > len(f.boxes)
    # no two boxes of the frame overlap in BEV after pasting
    iou = geometry.iou3d_matrix(g.boxes, g.boxes, bev_only=True)
    np.fill_diagonal(iou, 0)
    assert (iou == 0).all()
    # each pasted box holds exactly its database points (the frame's own ones there are gone)
    for b in added:
        e = next(e for e in db.entries if np.array_equal(e.box, b))
        m = geometry.points_in_box(g.points, geometry.enlarge(b, 0.1))
        assert m.sum() == len(e.points)
        assert e.frame != f.id
    # a frame already at the target is unchanged
    assert realaug.gt_sample(f, db, np.random.default_rng(0), len(f.boxes)) is f


def test_object_dropout_only_thins_boxes(toy):
    cfg = load_config("lite")
    f = KittiDataset(toy, "train", cfg).load(0)
    g = realaug.object_dropout(f, np.random.default_rng(1), 0.9)
    outside_f = ~np.any([geometry.points_in_box(f.points, b) for b in f.boxes], 0)
    outside_g = ~np.any([geometry.points_in_box(g.points, b) for b in g.boxes], 0)
    assert outside_f.sum() == outside_g.sum()  # nothing outside the boxes is touched
    for b in f.boxes:
        n_f = geometry.points_in_box(f.points, b).sum()
        n_g = geometry.points_in_box(g.points, b).sum()
        assert n_g <= n_f and (n_g >= 5 or n_g == n_f)
    assert len(g.points) < len(f.points)


def test_beam_dropout_removes_whole_rings(toy):
    cfg = load_config("lite")
    f = KittiDataset(toy, "train", cfg).load(0)
    o = realaug.sensor_origin(f)
    d = f.points.astype(np.float64) - o
    elev = np.degrees(np.arctan2(-d[:, 1], np.hypot(d[:, 0], d[:, 2])))
    ring = np.clip(((elev + 24.8) / 26.8 * 64).astype(int), 0, 63)
    g = realaug.beam_dropout(f, np.random.default_rng(2), prob=1.0, max_share=0.5)
    kept = set(map(tuple, np.round(g.points, 5)))
    rows = np.array([tuple(p) in kept for p in np.round(f.points, 5)])
    for r in np.unique(ring):
        assert rows[ring == r].all() or not rows[ring == r].any(), f"ring {r} partly dropped"
    assert realaug.beam_dropout(f, np.random.default_rng(2), prob=0.0, max_share=0.5) is f


def test_point_dropout_share(toy):
    cfg = load_config("lite")
    f = KittiDataset(toy, "train", cfg).load(0)
    g = realaug.point_dropout(f, np.random.default_rng(3), 0.5)
    assert 0.45 * len(f.points) <= len(g.points) <= len(f.points)


def test_train_cli_with_mix_init_and_real_aug(toy, tmp_path):
    """One RPN and one RCNN epoch on a mix, started from given weights, with every
    augmentation on; meta.json records them."""
    import json

    first = tmp_path / "first"
    train.main(["--data", str(toy), "--config", "lite", "--stage", "both", "--out", str(first), "--epochs", "1",
                "--threads", "1", "--workers", "0", "--no-val"])
    out = tmp_path / "ft"
    common = ["--data", str(toy), "--config", "lite", "--epochs", "1", "--threads", "1", "--workers", "0",
              "--init", str(first), "--mix", f"{toy}:val:2", "--gt-db", f"{toy}:train", "--gt-target", "5",
              "--object-dropout", "0.3", "--beam-dropout", "0.5:0.2", "--point-dropout", "0.1", "--aug-sets", "mix",
              "--no-val"]
    train.main(common + ["--stage", "rpn", "--out", str(out)])
    train.main(common + ["--stage", "rcnn", "--rpn", str(out), "--out", str(out)])
    meta = json.loads((out / "meta.json").read_text())
    # paths are recorded portably (cumodels.provenance: relative to the repository, or "<elsewhere>/...")
    assert meta["init"].endswith("/first") and len(meta["mix"]) == 1 and meta["mix"][0].endswith(":val:2")
    assert meta["real_aug"]["gt_target"] == 5 and meta["real_aug"]["aug_sets"] == "mix"
    assert (out / "rcnn.pt").exists()


def test_parse_aug_sets():
    assert realaug.parse_aug_sets("all", 1) is None
    assert realaug.parse_aug_sets("mix", 3) == frozenset({1, 2})
    assert realaug.parse_aug_sets("0,2", 3) == frozenset({0, 2})
    with pytest.raises(ValueError, match="no --mix"):
        realaug.parse_aug_sets("mix", 1)
    with pytest.raises(ValueError, match="set 3 does not exist"):
        realaug.parse_aug_sets("1,3", 3)
    with pytest.raises(ValueError, match="expected all, mix"):
        realaug.parse_aug_sets("real", 2)


def test_aug_sets_limits_the_augmentation_to_those_sets(toy):
    """With ``--aug-sets mix`` the frames of --data keep every point and box; the frames of the
    --mix set get the dropouts (here: up to 90 % of all points)."""
    cfg = load_config("lite")
    mix = realaug.MixedDataset([(str(toy), "train", 1), (str(toy), "val", 2)], cfg)
    aug = realaug.RealAug(point_dropout=0.9)
    order = np.arange(len(mix))
    only_mix = train.EpochBatches(mix, cfg, order, 1, 0, 0, 0, aug, realaug.parse_aug_sets("mix", 2))
    every = train.EpochBatches(mix, cfg, order, 1, 0, 0, 0, aug, None)
    n_data = len(KittiDataset(toy, "train", cfg))
    assert 0 < n_data < len(mix)
    dropped = {"only_mix": 0, "every": 0}
    for j in range(len(mix)):
        n = len(mix.load(j).points)
        kept_mix = len(only_mix[j][0][0].points)
        kept_all = len(every[j][0][0].points)
        if mix.set_of(j) == 0:
            assert kept_mix == n, f"frame {j} of --data was augmented"
        dropped["only_mix"] += kept_mix < n
        dropped["every"] += kept_all < n
    # the dropout draws U(0, 0.9): it removes points from (nearly) every augmented frame
    assert dropped["only_mix"] >= len(mix) - n_data - 1
    assert dropped["every"] > dropped["only_mix"]


def test_train_cli_refuses_a_bad_aug_sets(toy, tmp_path):
    with pytest.raises(SystemExit):
        train.parse_args(["--data", str(toy), "--out", str(tmp_path), "--aug-sets", "2", "--mix", f"{toy}:val"])
