"""``python -m cumodels.loss_curves``: the gaps it reports, and a real pair of runs whose two
paths start from the same loss."""
import json
from pathlib import Path

import numpy as np
import pytest

from cumodels import loss_curves, toydata
from tiny import tiny_cfg


def _curves(base: dict, fast: dict) -> dict:
    return {(p, s, st): np.asarray(v) for p, d in (("baseline", base), ("fast", fast))
            for (s, st), v in d.items()}


def test_smooth_is_a_trailing_mean():
    x = np.array([1.0, 3.0, 5.0, 7.0])
    np.testing.assert_allclose(loss_curves.smooth(x, 2), [1.0, 2.0, 4.0, 6.0])
    np.testing.assert_allclose(loss_curves.smooth(x, 1), x)


def test_equal_paths_are_within_seed_noise_and_a_shifted_path_is_not():
    rng = np.random.default_rng(0)
    s0, s1 = rng.normal(size=50), rng.normal(size=50)
    same = {(0, st): s0 for st in loss_curves.STAGES} | {(1, st): s1 for st in loss_curves.STAGES}
    res = loss_curves.compare(_curves(same, same), [0, 1], window=5)
    for st in loss_curves.STAGES:
        assert res[st]["path_gap"] == 0.0
        assert res[st]["seed_gap"] > 0.1
        assert res[st]["within_seed_noise"] is True
    shifted = {k: v + 10.0 for k, v in same.items()}
    res = loss_curves.compare(_curves(same, shifted), [0, 1], window=5)
    for st in loss_curves.STAGES:
        assert res[st]["path_gap"] == pytest.approx(10.0)
        assert res[st]["within_seed_noise"] is False
    one = loss_curves.compare(_curves({(0, st): s0 for st in loss_curves.STAGES},
                                      {(0, st): s0 for st in loss_curves.STAGES}), [0], window=5)
    assert one["rpn"]["seed_gap"] is None and one["rpn"]["within_seed_noise"] is None
    assert "no second seed" in loss_curves.table(one, 5)


def test_a_bad_log_line_is_named(tmp_path):
    (tmp_path / "log.jsonl").write_text('{"stage": "rpn", "step": 1, "loss": 1.0}\nnot json\n')
    with pytest.raises(SystemExit, match=r"log.jsonl:2: not JSON"):
        loss_curves.curve(tmp_path, "rpn")
    (tmp_path / "log.jsonl").write_text('{"stage": "rpn", "step": 1, "loss": 1.0}\n')
    with pytest.raises(SystemExit, match="no rcnn steps"):
        loss_curves.curve(tmp_path, "rcnn")


def test_both_paths_start_from_the_same_loss_and_finished_runs_are_reused(tmp_path):
    data = toydata.write_dataset(tmp_path / "data", frames=4, seed=7)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    out, js = tmp_path / "runs", tmp_path / "r.json"
    argv = ["--data", str(data), "--config", str(cfgp), "--repeat", "1", "--seeds", "0", "--window", "1",
            "--out", str(out), "--json", str(js)]
    assert loss_curves.main(argv) == 0
    rep = json.loads(js.read_text())
    assert rep["seeds"] == [0]
    for st in loss_curves.STAGES:
        b, f = (loss_curves.curve(loss_curves.run_dir(out, p, 0), st) for p in loss_curves.PATHS)
        assert len(b) == len(f) == rep["stages"][st]["steps"] >= 1
        # stage 1's first step sees the same weights and batch on both paths: equal up to
        # rounding; stage 2 starts on each path's own stage 1 (weights a rounding apart, so
        # proposals may shift): close, not equal
        assert f[0] == pytest.approx(b[0], rel=1e-5 if st == "rpn" else 1e-2)
    stamp = (loss_curves.run_dir(out, "fast", 0) / "rcnn.pt").stat().st_mtime_ns
    assert loss_curves.main(argv) == 0  # the same arguments: nothing retrained
    assert (loss_curves.run_dir(out, "fast", 0) / "rcnn.pt").stat().st_mtime_ns == stamp
