"""Experiments as data and cross-validation by drive: the file schema and
its errors, the fold assignment, --init's config check, and a whole 2-fold experiment on toy
frames (real training and export, a stand-in `cu` for detect and eval) that resumes by steps."""
import json
import os
import stat
import sys
from pathlib import Path

import pytest
import torch

from cumodels import experiment as E
from cumodels import export, toydata, train
from cumodels.config import InitConfigError, load_config
from tiny import tiny_cfg

REPO = Path(__file__).resolve().parents[2]
REAL_TRAIN = REPO.parent / "shared" / "kitti-real-train"


def write(d: Path, name: str, obj: dict) -> None:
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.json").write_text(json.dumps(obj))


# ----------------------------------------------------------------------------- schema


def test_unknown_missing_and_mistyped_keys_are_named(tmp_path):
    write(tmp_path, "a", {"description": "x", "init": "models/lite8k-long", "stagse": []})
    with pytest.raises(E.ExperimentError, match=r"unknown key 'stagse' \(did you mean 'stages'\?\)"):
        E.load_experiment("a", tmp_path)
    write(tmp_path, "b", {"init": "models/lite8k-long"})
    with pytest.raises(E.ExperimentError, match="missing key 'description'"):
        E.load_experiment("b", tmp_path)
    write(tmp_path, "c", {"description": "x", "init": "models/lite8k-long", "cv": {"folds": "4"}})
    with pytest.raises(E.ExperimentError, match=r"c\.cv\.folds: expected int"):
        E.load_experiment("c", tmp_path)
    write(tmp_path, "d", {"description": "x", "init": "models/lite8k-long", "data": [{"root": ".", "repet": 2}],
                          "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4}]})
    with pytest.raises(E.ExperimentError, match=r"d\.data\[0\]: unknown key 'repet'"):
        E.load_experiment("d", tmp_path)
    with pytest.raises(E.ExperimentError, match="no experiment 'nope'"):
        E.load_experiment("nope", tmp_path)


def test_val_frames_are_refused_as_training_data(tmp_path):
    write(tmp_path, "v", {"description": "x", "init": "models/lite8k-long",
                          "data": [{"root": "../shared/kitti-sample", "split": "val"}],
                          "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4}]})
    with pytest.raises(E.ExperimentError, match="val frames"):
        E.load_experiment("v", tmp_path)


def test_the_committed_experiments_are_valid():
    names = sorted(p.stem for p in E.EXPERIMENTS_DIR.glob("*.json"))
    assert {"sim-only", "realft-rcnn", "realft-both"} <= set(names)
    if not REAL_TRAIN.exists():
        pytest.skip("needs ../shared/kitti-real-train")
    for n in names:
        exp = E.load_experiment(n)
        assert exp.cv is not None and exp.cv.folds >= 4
        assert (E.repo_path(exp.init) / "model.json").is_file()  # a committed bundle
        # out-of-fold: the stages start from the simulation-only bundle, which saw no real frame
        assert exp.cv.in_sample or exp.init == "models/lite8k-long"


# ----------------------------------------------------------------------------- --init's config


def test_init_with_another_network_config_fails_naming_both(tmp_path):
    """models/lite8k-longreal2 was trained with lite8k-roisize (3 more RCNN inputs): --config
    lite8k used to fail deep in PyTorch ("size mismatch for reg_head.0.net.0.weight")."""
    data = toydata.write_dataset(tmp_path / "data", frames=1, seed=1)
    rpn, _ = train.build_models(load_config("lite8k"))
    torch.save(rpn.state_dict(), tmp_path / "rpn.pt")  # a frozen RPN of the run's network
    argv = ["--data", str(data), "--config", "lite8k", "--out", str(tmp_path / "run"), "--stage", "rcnn",
            "--rpn", str(tmp_path / "rpn.pt"), "--init", str(REPO / "models/lite8k-longreal2/torch"),
            "--epochs", "1", "--workers", "0", "--no-val"]
    with pytest.raises(InitConfigError, match=r"config 'lite8k-roisize'.*this run's config is 'lite8k'.*reg_roi_size"):
        train.main(argv)
    # another point budget (long_train.sh E: lite's weights at lite8k's) and the roisize upgrade stay allowed
    from cumodels.config import check_init_config

    assert check_init_config(load_config("lite"), REPO / "models/lite8k-long/torch") is not None
    assert check_init_config(load_config("lite8k-roisize"), REPO / "models/lite8k-long/torch") is not None


# ----------------------------------------------------------------------------- folds


def test_assign_folds_keeps_groups_whole_and_balances_weight():
    ids = [f"{i:06d}" for i in range(12)]
    group = {i: f"d{int(i) % 5}" for i in ids}
    w = {i: 1 + int(i) % 3 for i in ids}
    a = E.assign_folds(ids, group, w, 3)
    assert a == E.assign_folds(ids, group, w, 3)  # deterministic
    assert sorted(x for f in a for x in f) == ids
    drives = [{group[i] for i in f} for f in a]
    assert all(not (drives[p] & drives[q]) for p in range(3) for q in range(p + 1, 3))
    loads = [sum(w[i] for i in f) for f in a]
    assert max(loads) - min(loads) <= max(sum(w[i] for i in ids if group[i] == g) for g in set(group.values()))
    with pytest.raises(E.ExperimentError, match="groups"):
        E.assign_folds(ids, group, w, 6)


@pytest.mark.skipif(not REAL_TRAIN.exists(), reason="needs ../shared/kitti-real-train")
def test_real_train_frames_in_four_folds_by_drive():
    from cumodels.layout import KittiRoot

    ids = KittiRoot(REAL_TRAIN).read_split("train")
    group = E.read_groups(REAL_TRAIN / "drives.tsv")
    cars = {i: E.count_cars(REAL_TRAIN, i) for i in ids}
    folds = E.assign_folds(ids, group, cars, 4)
    assert len(ids) == 100 and sum(cars.values()) == 388
    assert sorted(i for f in folds for i in f) == sorted(ids) and all(folds)
    seen: dict[str, int] = {}
    for k, f in enumerate(folds):
        for i in f:
            assert seen.setdefault(group[i], k) == k  # no drive in two folds


# ----------------------------------------------------------------------------- a whole experiment

FAKE_CU = r'''#!{python}
"""Stand-in for `cu`: detect writes an empty result per scan, eval a fixed report; each call is logged."""
import json, os, sys
from pathlib import Path
a = sys.argv[1:]
with open(os.environ["FAKE_CU_LOG"], "a") as f:
    f.write(json.dumps(a) + "\n")
if a[:2] == ["eval", "--help"]:
    print("  --bootstrap <N>  resamples\n  --groups <FILE>  by group")
elif a[0] == "detect":
    out = Path(a[a.index("--out") + 1]); out.mkdir(parents=True, exist_ok=True)
    for s in a[1:a.index("--model")]:
        (out / (Path(s).stem + ".txt")).write_text("")
elif a[0] == "eval":
    ids = [l for l in Path(a[a.index("--split") + 1]).read_text().split()]
    rep = {"ap": {"Car": {"3d": {"R40": [1.0, 2.0, 3.0]}}}, "frames": len(ids), "gt": {"Car": [1, 2, 3]},
           "detections": {"Car": 0}, "bootstrap": {"n": int(a[a.index("--bootstrap") + 1])}}
    Path(a[a.index("--json") + 1]).write_text(json.dumps(rep))
'''


def test_cv_experiment_runs_resumes_by_steps_and_records_one_result(tmp_path, monkeypatch):
    torch.manual_seed(0)
    cfg = tiny_cfg()
    data = toydata.write_dataset(tmp_path / "real", frames=6, seed=9)
    (data / "drives.tsv").write_text("".join(f"{i:06d}\tdrive{i // 2}\n" for i in range(6)))  # 3 drives
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(cfg.to_dict()))
    bundle = tmp_path / "init"
    rpn, rcnn = train.build_models(cfg)
    export.export_bundle(cfg, rpn, rcnn, bundle, {"loss": "corner-laplace"})
    (bundle / "torch").mkdir()
    torch.save(rpn.state_dict(), bundle / "torch" / "rpn.pt")
    torch.save(rcnn.state_dict(), bundle / "torch" / "rcnn.pt")
    cu = tmp_path / "cu"
    cu.write_text(FAKE_CU.replace("{python}", sys.executable))
    cu.chmod(cu.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("FAKE_CU_LOG", str(tmp_path / "cu.log"))
    exps, runs, results = tmp_path / "exps", tmp_path / "runs", tmp_path / "results.jsonl"
    spec = {"description": "toy cv", "init": str(bundle), "config": str(cfgp), "seed": 1,
            "data": [{"root": str(data), "split": "train", "repeat": 1}],
            "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4, "batch_size": 2}],
            "cv": {"folds": 2, "root": str(data), "bootstrap": 1000},
            "train": {"threads": 1, "workers": 0, "log_every": 1}}
    write(exps, "toy", spec)
    base = ["--experiments", str(exps), "--runs", str(runs), "--results", str(results), "--cu", str(cu)]
    assert E.main(base + ["run", "toy", "--fold", "0"]) == 0
    r = E.Runner(E.load_experiment("toy", exps), runs, results, cu)
    st = {n: s for n, s, _ in r.status()}
    assert st["fold0-detect"] == "done" and st["fold1-train0-rcnn"] == "pending" and st["eval"] == "pending"
    first = r.record("fold0-train0-rcnn")
    assert E.main(base + ["run", "toy"]) == 0
    assert r.record("fold0-train0-rcnn") == first  # a finished step is not run again
    folds = json.loads((runs / "toy" / "folds.json").read_text())
    test_ids = [set((runs / "toy" / "splits" / f"fold{k}-test.txt").read_text().split()) for k in range(2)]
    assert sum(f["frames"] for f in folds) == 6 and not (test_ids[0] & test_ids[1])
    # each fold trained on the other fold's frames only
    for k in range(2):
        cmd = r.record(f"fold{k}-train0-rcnn")["command"]
        assert f"fold{k}-train.txt" in cmd and "--resume" in cmd
        train_ids = set((runs / "toy" / "splits" / f"fold{k}-train.txt").read_text().split())
        assert train_ids == test_ids[1 - k]
        assert (runs / "toy" / f"fold{k}-export" / "bundle" / "model.json").exists()
    assert sorted(p.stem for p in (runs / "toy" / "oof").glob("*.txt")) == [f"{i:06d}" for i in range(6)]
    calls = [json.loads(l) for l in (tmp_path / "cu.log").read_text().splitlines()]
    ev = [c for c in calls if c[0] == "eval" and "--help" not in c]
    assert len(ev) == 1 and ev[0][ev[0].index("--bootstrap") + 1] == "1000"
    groups = Path(ev[0][ev[0].index("--groups") + 1]).read_text().splitlines()
    assert groups[0] == "000000\tdrive0" and len(groups) == 6
    lines = results.read_text().splitlines()
    assert len(lines) == 1
    rec = json.loads(lines[0])
    assert rec["experiment"] == "toy" and rec["frames"] == 6 and rec["bootstrap"] == 1000
    assert rec["ap"]["Car"]["3d"]["R40"] == [1.0, 2.0, 3.0] and len(rec["folds"]) == 2
    # run again: nothing to do, no second result; a changed file is refused
    assert E.main(base + ["run", "toy"]) == 0
    assert len(results.read_text().splitlines()) == 1
    write(exps, "toy", {**spec, "seed": 2})
    assert E.main(base + ["run", "toy"]) == 2


def test_the_3dop_val_fraction_has_one_value():
    """0.50387 (3712 train / 3769 val of 7481 under cu synth's floor rule) is named once in Python
    and once in real_train.sh, with the same value."""
    import math
    import re

    from cumodels.config import SYNTH_VAL_FRACTION_3DOP as f

    assert sum(math.floor((i + 1) * f) > math.floor(i * f) for i in range(7481)) == 3769
    sh = (REPO / "models/scripts/real_train.sh").read_text()
    m = re.search(r"^VAL_FRACTION_3DOP=([0-9.]+)$", sh, re.M)
    assert m and float(m.group(1)) == f and sh.count("0.50387") == 1


def test_toml_experiment_files_read_like_json(tmp_path):
    (tmp_path / "t.toml").write_text('description = "baseline"\ninit = "models/lite8k-long"\n'
                                     '[eval]\nroot = "../shared/kitti-real-train"\nsplit = "train"\n')
    exp = E.load_experiment("t", tmp_path)
    assert exp.eval == E.EvalSet(root="../shared/kitti-real-train", split="train") and exp.stages == ()
    assert [s.name for s in E.Runner(exp, tmp_path / "runs").plan()] == ["detect", "eval"]


def test_compare_lists_in_sample_and_fast_are_read_and_checked(tmp_path):
    base = {"description": "x", "init": "models/lite8k-long",
            "cv": {"folds": 4, "root": "../shared/kitti-real-train"}}
    # one name or a list
    write(tmp_path, "one", {**base, "cv": {**base["cv"], "compare": "sim-only"}})
    write(tmp_path, "two", {**base, "cv": {**base["cv"], "compare": ["sim-only", "default-insample"]}})
    raw_one, raw_two = E.read_raw(tmp_path / "one.json"), E.read_raw(tmp_path / "two.json")
    assert E.from_dict(E.CV, raw_one["cv"], "one.cv").compare == ("sim-only",)
    assert E.from_dict(E.CV, raw_two["cv"], "two.cv").compare == ("sim-only", "default-insample")
    assert E.from_dict(E.TrainOpts, {"fast": True}, "t").fast is True
    # in_sample only for a baseline without stages; no self-comparison
    root = tmp_path / "real"
    root.mkdir()
    (root / "drives.tsv").write_text("000000\tdrive0\n")
    cv = E.CV(folds=4, root=str(root), in_sample=True)
    exp = E.Experiment(description="x", init="models/lite8k-long", name="b",
                       data=(E.DataSet(root=str(root)),), stages=(E.Stage(stage="rcnn", epochs=1, lr=1e-4),), cv=cv)
    with pytest.raises(E.ExperimentError, match="in_sample"):
        E.validate(exp)
    E.validate(E.Experiment(description="x", init="models/lite8k-long", name="b", cv=cv))
    with pytest.raises(E.ExperimentError, match="compared with itself"):
        E.validate(E.Experiment(description="x", init="models/lite8k-long", name="me",
                                cv=E.CV(folds=4, root=str(root), compare=("me",))))


def test_fast_reaches_the_training_command_and_the_table_shows_paired_differences(tmp_path):
    exp = E.Experiment(description="x", init="models/lite8k-long", config="lite8k", name="f",
                       data=(E.DataSet(root="models", split="train"),),
                       stages=(E.Stage(stage="rpn", epochs=1, lr=1e-4),),
                       train=E.TrainOpts(fast=True))
    r = E.Runner(exp, tmp_path, tmp_path / "r.jsonl", Path("/bin/true"))
    assert "--fast" in r.train_argv(None, 0, {})
    slow = E.Runner(E.Experiment(**{**exp.__dict__, "train": E.TrainOpts()}), tmp_path, tmp_path / "r.jsonl",
                    Path("/bin/true"))
    assert "--fast" not in slow.train_argv(None, 0, {})
    d = {"diff": 2.5, "interval": [-1.25, 6.0], "b_better": 0.8}
    line = {"experiment": "b", "measure": "m", "frames": 100,
            "ap": {"Car": {"3d": {"R40": [1, 40.0, 3]}, "bev": {"R40": [1, 50.0, 3]}}},
            "report": {"interval": {"Car": {"3d": {"R40": [[0, 1], [30.0, 50.0], [0, 1]]}}}},
            "compare": [{"against": "a", "difference": {"Car": {"3d": {"R40": [d, d, d]}}}},
                        {"against": "c", "skipped": "c has not finished"}]}
    old = {**line, "compare": {"against": "a", "difference": {"Car": {"3d": {"R40": [d, d, d]}}}}}
    t = E.results_table([line, old]).splitlines()
    assert t[0].count("|") == 7 and "paired 3D difference" in t[0]
    assert "| 40.00 [30.0, 50.0] | 50.00 | +2.50 [-1.2, +6.0] vs `a` | 100 |" in t[2]
    assert "+2.50 [-1.2, +6.0] vs `a`" in t[3]  # the one-comparison form of older lines


def test_realcal_table_reads_the_recalibrated_report():
    from cumodels import realcal

    s = {"ece": 0.0123, "mean_z2": 1.04, "coverage_50_90_95": [0.5, 0.9, 0.95]}
    summary = {"recalibrated": {"thresholds": [{"min_iou": 0.5, "all": {
        "n_boxes": 10, "n_calibrated": 10,
        "params": [{"name": "y", "raw": s, "recovered": {**s, "ece": 0.3}, "calibrated": s}],
        "corner_axes": [{"name": "corner y", "raw": {**s, "ece": 0.2}, "calibrated": None}]}}]}}
    t = realcal.table(summary)
    assert "10 boxes" in t
    assert "| y | 0.300 / 1.04 / 0.90 | 0.012 / 1.04 / 0.90 |" in t  # raw: the recovery before the map
    assert "| corner y | 0.200 / 1.04 / 0.90 | - |" in t
    assert "no recalibrated report" in realcal.table({})
