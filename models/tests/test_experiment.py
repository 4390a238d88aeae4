"""Experiments as data and cross-validation by drive: the file schema and
its errors, the fold assignment, --init's config check, and a whole 2-fold experiment on toy
frames (real training and export, a stand-in `cu` for detect and eval) that resumes by steps."""
import dataclasses
import json
import os
import shutil
import stat
import sys
from pathlib import Path

import pytest
import torch

from cumodels import experiment as E
from cumodels import experiment_spec as S
from cumodels import export, toydata, train
from cumodels.config import InitConfigError, load_config, replace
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


def need_shared() -> None:
    if not REAL_TRAIN.exists():
        if os.environ.get("CU_REQUIRE_SHARED") == "1":
            raise RuntimeError(f"CU_REQUIRE_SHARED=1 but {REAL_TRAIN} is missing")
        pytest.skip("needs ../shared/kitti-real-train")


def simulation_only(exp) -> bool:
    """The weights ``exp`` starts from never saw a real frame: a bundle trained on simulation
    only, or fold by fold the weights of a cross-validation that starts from one."""
    if exp.init in ("models/lite8k-long", "git:lite"):
        return True
    if exp.init and exp.init.startswith("experiment:"):
        other = E.load_experiment(exp.init.split(":", 1)[1])
        return other.cv is not None and not other.cv.in_sample and simulation_only(other)
    return False


def test_the_committed_experiments_are_valid(tmp_path, capsys):
    """Every committed experiment parses and validates (with the experiments and removed bundles
    its weights come from, and its datasets), and `check` prints its plan; the recipes of the
    training scripts they replace are among them."""
    names = sorted(p.stem for p in E.EXPERIMENTS_DIR.glob("*.json"))
    assert {"sim-only", "realft-rcnn", "realft-both", "sim8k-rcnn-4ep", "sim8k-real5-roisize-rcnn-plus2",
            "layouts-sim1000-lite-both", "noise-kitti-labels-4losses-s1", "loss-ablation-sim-4losses-3ep"} <= set(names)
    need_shared()
    for n in names:
        exp = E.load_experiment(n)
        plan = [s.name for s in E.Runner(exp, tmp_path).plan()]
        assert plan and len(exp.description) > 40, n
        assert E.main(["--runs", str(tmp_path), "check", n]) == 0
        out = capsys.readouterr().out
        assert out.startswith(f"{n}: {exp.description}\n")
        assert [line.split()[0] for line in out.split("  steps:\n")[1].splitlines()] == plan
        if exp.cv is not None:  # out-of-fold: the stages start from simulation-only weights
            # 4 folds or more where recipes are compared; the default's calibration folds
            # (roof-calib-cv*) are 2, so that its three runs fit one session
            assert exp.cv.folds >= (2 if n.startswith("roof-calib-cv") else 4), n
            assert exp.cv.in_sample or simulation_only(exp), n
        else:
            assert exp.eval_sets, f"{n} evaluates nothing"


# ----------------------------------------------------------------------------- --init's config


def test_init_with_another_network_config_fails_naming_both(tmp_path):
    """models/lite8k-roof5 was trained with lite8k-roisize (3 more RCNN inputs): --config
    lite8k would fail deep in PyTorch ("size mismatch for reg_head.0.net.0.weight")."""
    data = toydata.write_dataset(tmp_path / "data", frames=1, seed=1)
    rpn, _ = train.build_models(load_config("lite8k"))
    torch.save(rpn.state_dict(), tmp_path / "rpn.pt")  # a frozen RPN of the run's network
    argv = ["--data", str(data), "--config", "lite8k", "--out", str(tmp_path / "run"), "--stage", "rcnn",
            "--rpn", str(tmp_path / "rpn.pt"), "--init", str(REPO / "models/lite8k-roof5/torch"),
            "--epochs", "1", "--workers", "0", "--no-val"]
    with pytest.raises(InitConfigError, match=r"config 'lite8k-roisize'.*this run's config is 'lite8k'.*reg_roi_size"):
        train.main(argv)
    # another point budget (sim8k-rcnn-4ep: lite's weights at lite8k's) and the roisize upgrade stay allowed
    from cumodels.config import check_init_config

    assert check_init_config(load_config("lite"), REPO / "models/lite8k-long/torch") is not None
    assert check_init_config(load_config("lite8k-roisize"), REPO / "models/lite8k-long/torch") is not None


def test_an_init_may_change_only_how_many_points_a_set_abstraction_groups():
    """sa32x8-roof-cv trains the default's weights with the RCNN's first set abstraction at 8
    neighbours (16 before): no weight's shape depends on a level's centres or neighbours. Its
    radius and its MLP stay checked."""
    from cumodels.config import check_init_config, network_diff

    base = load_config("lite8k-roisize")
    fast = load_config("lite8k-roisize-sa32x8")
    assert fast.rcnn.sa[0].nsample == 8 and base.rcnn.sa[0].nsample == 16
    assert network_diff(fast, base) == [] and network_diff(base, fast) == []
    assert check_init_config(fast, REPO / "models/lite8k-roof5/torch") is not None
    assert network_diff(replace(base, {"rpn.sa.1.npoint": 128, "rpn.sa.0.nsample": [32]}), base) == []
    for change, key in [({"rcnn.sa.0.radius": 0.5}, "rcnn.sa"), ({"rcnn.sa.0.mlp": [64, 64, 64]}, "rcnn.sa"),
                        ({"rpn.sa.0.radius": [0.9]}, "rpn.sa"), ({"rpn.sa.3.mlps": [[128, 128, 128]]}, "rpn.sa")]:
        assert [k for k, *_ in network_diff(replace(base, change), base)] == [key], change
    with pytest.raises(InitConfigError, match=r"rcnn\.sa"):
        check_init_config(replace(fast, {"rcnn.sa.0.radius": 0.5}), REPO / "models/lite8k-roof5/torch")


def test_the_train_cli_reports_an_init_of_another_config_in_one_line(tmp_path, capsys):
    """As a new user would try it: the default bundle's weights with the plain lite8k config.
    One line naming both configs, exit 2, and no run directory written; a frozen RPN of another
    network (--rpn) likewise."""
    out = tmp_path / "run"
    rc = train.cli(["--data", str(tmp_path), "--init", str(REPO / "models/lite8k-roof5/torch"),
                    "--config", "lite8k", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1 and not out.exists()
    assert "config 'lite8k-roisize'" in err and "this run's config is 'lite8k'" in err and "rcnn.reg_roi_size" in err
    cfgp = tmp_path / "tiny.json"
    # another RPN network: its first level's radius (fewer centres alone would fit lite's weights)
    cfgp.write_text(json.dumps(replace(tiny_cfg(), {"rpn.sa.0.radius": [0.5]}).to_dict()))
    rc = train.cli(["--data", str(tmp_path), "--config", str(cfgp), "--stage", "rcnn", "--out", str(out),
                    "--rpn", str(REPO / "models/lite8k-long/torch/rpn.pt")])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("cumodels.train: error: --rpn ") and "rpn.sa" in err and not out.exists()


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
    print("  --bootstrap <N>  resamples\n  --groups <FILE>  by group\n  --compare <DIR>  paired")
elif a[0] == "detect":
    out = Path(a[a.index("--out") + 1]); out.mkdir(parents=True, exist_ok=True)
    for s in a[1:a.index("--model")]:
        (out / (Path(s).stem + ".txt")).write_text("")
elif a[0] == "eval":
    ids = [l for l in Path(a[a.index("--split") + 1]).read_text().split()]
    rep = {"ap": {"Car": {"3d": {"R40": [1.0, 2.0, 3.0]}}}, "frames": len(ids), "gt": {"Car": [1, 2, 3]},
           "detections": {"Car": 0}}
    if "--bootstrap" in a:
        rep["bootstrap"] = {"n": int(a[a.index("--bootstrap") + 1])}
    if "--compare" in a:
        rep["difference"] = {"Car": {"3d": {"R40": [{"diff": 0.5, "interval": [-1.0, 2.0]}] * 3}}}
        print("B - A, paired bootstrap (fake)")
    Path(a[a.index("--json") + 1]).write_text(json.dumps(rep))
elif a[0] == "synth":
    sys.path.insert(0, {src!r})
    from cumodels import toydata
    out = Path(a[a.index("--out") + 1])
    toydata.write_dataset(out, frames=int(a[a.index("--frames") + 1]), seed=int(a[a.index("--seed") + 1]))
'''


def fake_cu() -> str:
    return FAKE_CU.replace("{python}", sys.executable).replace("{src!r}", repr(str(REPO / "models" / "src")))


def _init_bundle(cfg, bundle: Path) -> Path:
    """An untrained bundle of ``cfg`` with its torch weights: an experiment's init."""
    rpn, rcnn = train.build_models(cfg)
    export.export_bundle(cfg, rpn, rcnn, bundle, {"loss": "corner-laplace"})
    (bundle / "torch").mkdir()
    torch.save(rpn.state_dict(), bundle / "torch" / "rpn.pt")
    torch.save(rcnn.state_dict(), bundle / "torch" / "rcnn.pt")
    return bundle


def _toy_cv(tmp_path, monkeypatch) -> tuple[dict, list[str], Path, Path, Path, Path, Path]:
    """A 2-fold experiment ``toy`` on 6 toy frames of 3 drives (an untrained tiny init, the
    stand-in `cu`): ``(spec, base argv, exps, runs, results, cu, data)``."""
    torch.manual_seed(0)
    cfg = tiny_cfg()
    data = toydata.write_dataset(tmp_path / "real", frames=6, seed=9)
    (data / "drives.tsv").write_text("".join(f"{i:06d}\tdrive{i // 2}\n" for i in range(6)))  # 3 drives
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(cfg.to_dict()))
    bundle = _init_bundle(cfg, tmp_path / "init")
    cu = tmp_path / "cu"
    cu.write_text(fake_cu())
    cu.chmod(cu.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("FAKE_CU_LOG", str(tmp_path / "cu.log"))
    exps, runs, results = tmp_path / "exps", tmp_path / "runs", tmp_path / "results.jsonl"
    spec = {"description": "toy cv", "init": str(bundle), "config": str(cfgp), "seed": 1,
            "data": [{"root": str(data), "split": "train", "repeat": 1}],
            "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4, "batch_size": 2}],
            "cv": {"folds": 2, "root": str(data), "bootstrap": 1000},
            "train": {"threads": 1, "workers": 0, "log_every": 1}}
    write(exps, "toy", spec)
    base = ["--experiments", str(exps), "--runs", str(runs), "--results", str(results), "--cu", str(cu),
            "--state", str(tmp_path / "state")]
    return spec, base, exps, runs, results, cu, data


def test_cv_experiment_runs_resumes_by_steps_and_records_one_result(tmp_path, monkeypatch, capsys):
    spec, base, exps, runs, results, cu, data = _toy_cv(tmp_path, monkeypatch)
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
    # two finished experiments compared on the same frames: B's groups and bootstrap, nothing recorded
    shutil.copytree(runs / "toy", runs / "toy-copy")
    assert E.main(base + ["compare", "toy-copy", "toy"]) == 0
    assert "B - A, paired bootstrap (fake)" in capsys.readouterr().out
    cmp = json.loads((tmp_path / "cu.log").read_text().splitlines()[-1])
    assert cmp[cmp.index("--pred") + 1] == str(runs / "toy-copy" / "oof")
    assert cmp[cmp.index("--compare") + 1] == str(runs / "toy" / "oof")
    assert cmp[cmp.index("--groups") + 1] == str(runs / "toy" / "splits" / "groups.tsv")
    assert (runs / "toy" / "compare-toy-copy.json").exists() and len(results.read_text().splitlines()) == 1
    assert E.main(base + ["compare", "never-run", "toy"]) == 1
    assert "never-run has not finished" in capsys.readouterr().err
    # fold-wise chaining: an experiment with the same folds starts fold k from toy's fold k
    write(exps, "toy-next", {**spec, "init": "experiment:toy"})
    nxt = E.Runner(E.load_experiment("toy-next", exps), runs, results, cu, experiments=exps)
    for k in range(2):
        argv = nxt.train_argv(k, 0, {})
        assert argv[argv.index("--init") + 1] == str(runs / "toy" / f"fold{k}-export" / "src")
        assert argv[argv.index("--rpn") + 1] == str(runs / "toy" / f"fold{k}-export" / "src" / "rpn.pt")
    for name, other in [("toy-3folds", {**spec, "cv": {**spec["cv"], "folds": 3}}),
                        ("toy-nocv", {k: v for k, v in spec.items() if k != "cv"} | {"eval": [{"root": str(data)}]})]:
        write(exps, name, {**other, "init": "experiment:toy"})
        with pytest.raises(E.ExperimentError, match="same cv"):
            E.load_experiment(name, exps)
    # --jobs: toy-next's two folds in two child processes at once, then its pooled steps
    assert E.main(base + ["run", "toy-next", "--jobs", "2", "--fold", "0"]) == 2
    assert "--jobs 2: needs" in capsys.readouterr().err
    assert E.main(base + ["run", "toy-next", "--jobs", "2"]) == 0
    err = capsys.readouterr().err
    assert "fold 0 done" in err and "fold 1 done" in err
    st = {n: s for n, s, _ in nxt.status()}
    assert all(v == "done" for v in st.values()), st
    for k in range(2):
        log = (runs / "toy-next" / f"fold{k}-run.out").read_text()
        assert f"fold{k}-train0-rcnn" in log and f"fold{1 - k}-" not in log  # each child ran its own fold
    assert [json.loads(l)["experiment"] for l in results.read_text().splitlines()] == ["toy", "toy-next"]
    # run again: nothing to do, no second result; a changed file is refused
    assert E.main(base + ["run", "toy"]) == 0
    assert len(results.read_text().splitlines()) == 2
    # synval: fold 0's bundle on another set, one frame at a time, one result line with its ms/scan
    sv = base + ["synval", "toy", "--root", str(data), "--split", "train", "--first", "4"]
    assert E.main(sv) == 0
    det = json.loads((tmp_path / "cu.log").read_text().splitlines()[-2])
    assert det[0] == "detect" and len(det[1:det.index("--model")]) == 4
    assert det[det.index("--model") + 1] == str(runs / "toy" / "fold0-export" / "bundle")
    assert det[det.index("--jobs") + 1] == "1"
    rec = json.loads(results.read_text().splitlines()[-1])
    assert rec["role"] == "synthetic-val" and rec["frames"] == 4 and rec["bootstrap"] == 1000
    assert rec["measure"].startswith("fold 0's bundle") and rec["ms_per_scan"] >= 0
    assert E.main(sv) == 0 and len(results.read_text().splitlines()) == 3  # done: not again
    assert "synthetic val 3D mod" in E.results_table(E.read_results(results))
    write(exps, "toy-unrun", spec)
    assert E.main(base + ["synval", "toy-unrun", "--root", str(data), "--split", "train"]) == 1
    assert "has not finished its fold0-export step" in capsys.readouterr().err
    write(exps, "toy", {**spec, "seed": 2})
    assert E.main(base + ["run", "toy"]) == 2


def test_a_packed_run_is_restored_by_run_by_a_chained_init_and_by_restore(tmp_path, monkeypatch, capsys):
    """``pack`` keeps a finished run's weights, records and out-of-fold detections (not its
    bundles or checkpoints); a missing run directory comes back from it with its bundles exported
    again to the same bytes, so nothing runs again; a pack of another recipe, one whose bundle
    would export to other bytes and an unfinished run are refused by name."""
    import tarfile

    from cumodels import runpack

    spec, base, exps, runs, results, cu, data = _toy_cv(tmp_path, monkeypatch)
    state = tmp_path / "state"
    assert E.main(base + ["pack", "toy"]) == 1  # never run
    assert "no run directory" in capsys.readouterr().err
    assert E.main(base + ["run", "toy", "--fold", "0"]) == 0
    assert E.main(base + ["pack", "toy"]) == 1  # fold 1 and the eval are missing
    assert "no finished eval step" in capsys.readouterr().err
    assert E.main(base + ["run", "toy"]) == 0
    run = runs / "toy"
    assert E.main(base + ["pack", "toy"]) == 0
    assert "2 bundles to export again" in capsys.readouterr().out
    pk = state / "toy.tar.gz"
    with tarfile.open(pk) as tar:
        members = {m.name: m for m in tar.getmembers()}
    names = set(members)
    assert {"experiment.json", "folds.json", "state.json", "steps/eval.json", "steps/fold1-export.json",
            "fold0-export/src/rcnn.pt", "fold1-export/src/rpn.pt", "splits/groups.tsv",
            "fold0-train0-rcnn/log.jsonl"} <= names
    assert {f"oof/{i:06d}.txt" for i in range(6)} <= names
    assert not [n for n in names if "/bundle" in n or n.endswith(".lock") or "ckpt" in n
                or n.startswith("fold0-train0-rcnn/") and n.endswith(".pt")]
    assert members["fold1-export/src/rpn.pt"].islnk()  # the frozen RPN of both folds, stored once
    bundles = {f"fold{k}": {p.name: p.read_bytes() for p in (run / f"fold{k}-export" / "bundle").iterdir()}
               for k in range(2)}
    oof = {p.name: p.read_bytes() for p in (run / "oof").iterdir()}
    shutil.move(run, tmp_path / "toy-ran")
    n_calls, n_results = len((tmp_path / "cu.log").read_text().splitlines()), len(results.read_text().splitlines())
    # `run` restores it: every step done, the bundles the same bytes, nothing run again
    assert E.main(base + ["run", "toy"]) == 0
    assert "restoring" in capsys.readouterr().err
    for k in range(2):
        assert {p.name: p.read_bytes() for p in (run / f"fold{k}-export" / "bundle").iterdir()} == bundles[f"fold{k}"]
    assert {p.name: p.read_bytes() for p in (run / "oof").iterdir()} == oof
    assert len((tmp_path / "cu.log").read_text().splitlines()) == n_calls
    assert len(results.read_text().splitlines()) == n_results
    r = E.Runner(E.load_experiment("toy", exps), runs, results, cu, state=state)
    assert all(st == "done" for _, st, _ in r.status())
    assert not list(run.glob(".toy.restore-*")) and not list(runs.glob(".toy.restore-*"))
    # an experiment starting from experiment:toy restores toy by itself
    shutil.rmtree(run)
    write(exps, "toy-next", {**spec, "init": "experiment:toy"})
    nxt = E.Runner(E.load_experiment("toy-next", exps), runs, results, cu, experiments=exps, state=state)
    argv = nxt.train_argv(1, 0, {})
    assert argv[argv.index("--init") + 1] == str(run / "fold1-export" / "src") and (run / "fold1-export" / "src" / "rcnn.pt").exists()
    # `restore` refuses a present run directory, and a pack missing
    assert E.main(base + ["restore", "toy"]) == 1
    assert "exists" in capsys.readouterr().err
    assert E.main(base + ["restore", "toy-next"]) == 1
    assert "no pack of toy-next" in capsys.readouterr().err
    # a pack whose bundle would export to other bytes: refused, and no run directory is left
    shutil.rmtree(run)
    with tarfile.open(pk) as tar:
        tar.extractall(tmp_path / "unpacked", filter="data")
    man = json.loads((tmp_path / "unpacked" / "state.json").read_text())
    man["bundles"]["fold0-export/bundle"]["rcnn.onnx"] = "0" * 64
    (tmp_path / "unpacked" / "state.json").write_text(json.dumps(man))
    bad = tmp_path / "bad" / "toy.tar.gz"
    bad.parent.mkdir()
    with tarfile.open(bad, "w:gz") as tar:
        for name in ["state.json"] + sorted(n for n in names if n != "state.json"):
            tar.add(tmp_path / "unpacked" / name, arcname=name, recursive=False)
    with pytest.raises(runpack.StateError, match=r"fold0-export/bundle exported again differs .* rcnn\.onnx"):
        runpack.restore(bad, run, sys.executable)
    assert not run.exists() and not list(runs.glob(".toy.restore-*"))
    # a pack of another version of the recipe is refused, naming the keys
    write(exps, "toy", {**spec, "seed": 2})
    assert E.main(base + ["run", "toy"]) == 2
    assert "another version of experiment 'toy' (keys seed differ)" in capsys.readouterr().err
    assert not run.exists()


def test_the_committed_packs_are_of_the_committed_experiments():
    """Every ``models/state/NAME.tar.gz`` is a finished run of ``experiments/NAME`` as it is
    now (a restore would refuse it otherwise), with its bundles' digests to check against."""
    from cumodels import runpack

    packs = sorted(runpack.STATE_DIR.glob("*.tar.gz"))
    assert packs, "models/state has no pack"
    for p in packs:
        name = p.name[: -len(".tar.gz")]
        man, raw = runpack.read_manifest(p)
        assert man["experiment"] == name
        assert E.same_experiment(raw, S.read_raw(S.experiment_file(name, S.EXPERIMENTS_DIR))), name
        assert man["bundles"] and all(set(b) == {"model.json", "rpn.onnx", "rcnn.onnx"} for b in man["bundles"].values())
        assert p.stat().st_size <= runpack.MAX_BYTES


def test_the_3dop_val_fraction_has_one_value():
    """0.50387 (3712 train / 3769 val of 7481 under cu synth's floor rule) is named once, in
    config.py; the datasets say "3dop" for it."""
    import math

    from cumodels.config import SYNTH_VAL_FRACTION_3DOP as f

    assert sum(math.floor((i + 1) * f) > math.floor(i * f) for i in range(7481)) == 3769
    files = [p for d in ("src", "scripts", "experiments", "tests") for p in (REPO / "models" / d).rglob("*")
             if p.suffix in (".py", ".sh", ".json", ".toml") and p.name != "test_experiment.py"]
    files += [REPO / "models" / "datasets.json", REPO / "Makefile", *(REPO / "mk").glob("*.mk")]
    holders = [p.relative_to(REPO).as_posix() for p in files if "0.50387" in p.read_text()]
    assert holders == ["models/src/cumodels/config.py"]
    assert S.datasets()["synth-kitti"].synth.fraction() == f


def test_toml_experiment_files_read_like_json(tmp_path):
    root = toydata.write_dataset(tmp_path / "toy", frames=2)
    (tmp_path / "t.toml").write_text('description = "baseline"\ninit = "models/lite8k-long"\n'
                                     f'[eval]\nroot = "{root}"\nsplit = "train"\n')
    exp = E.load_experiment("t", tmp_path)
    assert exp.eval == E.EvalSet(root=str(root), split="train") and exp.stages == ()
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
    old = {**line, "experiment": "b-old", "compare": {"against": "a", "difference": {"Car": {"3d": {"R40": [d, d, d]}}}}}
    t = E.results_table([line, old]).splitlines()
    assert t[0].count("|") == 9 and "paired 3D difference" in t[0]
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
    assert "intervals" not in t
    v = {"value": 0.0123, "interval": [0.01, 0.09]}
    summary["recalibrated_interval"] = {
        "bootstrap": {"resamples": 200, "units": 20, "unit": "group", "seed": 1}, "min_iou": 0.5,
        "quantities": [{"name": "y", "raw_ece": v, "calibrated_ece": v,
                        "ece_change": {"value": -0.05, "interval": [-0.08, -0.01]},
                        "calibrated_mean_z2": {"value": 1.04, "interval": [0.6, 1.9]},
                        "calibrated_coverage_90": {"value": None, "interval": [None, None]}}]}
    t = realcal.table(summary)
    assert "200 resamples of 20 groups" in t
    assert "| y | 0.012 [0.010, 0.090] | 0.012 [0.010, 0.090] | -0.050 [-0.080, -0.010] | 1.04 [0.60, 1.90] | - |" in t
    del summary["recalibrated_interval"]
    # --unmapped auto: a map no better than no map (y here is better; corner y has no calibrated
    # score, so it stays mapped; a tie counts as no better).
    assert realcal.no_better_than_raw(summary) == []
    al = summary["recalibrated"]["thresholds"][0]["all"]
    al["params"].append({"name": "ry", "recovered": s, "calibrated": {**s, "ece": 0.05}})
    al["params"].append({"name": "x", "recovered": s, "calibrated": s})
    al["corner_axes"].append({"name": "corner x", "raw": s, "calibrated": {**s, "ece": 0.02}})
    assert realcal.no_better_than_raw(summary) == ["ry", "x", "corner-x"]
    assert realcal.no_better_than_raw({}) == []


# ----------------------------------------------------------------------------- sources, variants, datasets


def test_sources_variants_and_datasets_are_checked(tmp_path, monkeypatch):
    ds = tmp_path / "datasets.json"
    ds.write_text(json.dumps({"toy": {"description": "made", "root": str(tmp_path / "toy"),
                                      "synth": {"frames": 4, "seed": 1}},
                              "gone": {"description": "copy it from the shared drive", "root": str(tmp_path / "gone")},
                              "val": {"description": "val frames", "root": "../shared/kitti-sample"}}))
    monkeypatch.setattr(S, "DATASETS", ds)
    base = {"description": "x", "init": "models/lite8k-long", "data": [{"root": "dataset:toy"}],
            "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4}]}
    write(tmp_path, "ok", base)
    exp = E.load_experiment("ok", tmp_path)  # a missing synthetic dataset is made when run
    assert [s.name for s in E.Runner(exp, tmp_path / "runs").plan()] == ["train0-rcnn", "export"]
    cases = {
        "gone": ({**base, "data": [{"root": "dataset:gone"}]}, "copy it from the shared drive"),
        "nosuch": ({**base, "data": [{"root": "dataset:nosuch"}]}, "no dataset 'nosuch'"),
        "valset": ({**base, "data": [{"root": "dataset:val", "split": "val"}]}, "val frames"),
        "split": ({**base, "data": [{"root": "dataset:toy", "split": "val500"}]}, "cu synth writes train, val"),
        "gitnone": ({**base, "init": "git:no-such-bundle"}, "no models/no-such-bundle in the git history"),
        "noexp": ({**base, "init": "experiment:nope"}, "no experiment 'nope'"),
        "self": ({**base, "init": "experiment:self"}, "comes back to this experiment"),
        "rpnstage": ({**base, "rpn": "models/lite8k-long", "stages": [{"stage": "rpn", "epochs": 1, "lr": 1e-4}]},
                     "an rpn stage trains the RPN"),
        "losses": ({**base, "loss": ["l1", "laplace"], "stages": [{"stage": "rpn", "epochs": 1, "lr": 1e-4},
                                                                   {"stage": "rcnn", "epochs": 1, "lr": 1e-4}]},
                   "one rcnn stage, the only stage"),
        "epochs": ({**base, "eval_epochs": [2]}, "eval_epochs: epochs of the last stage"),
        "twosets": ({**base, "eval": [{"root": "dataset:toy", "split": "val"}, {"root": "dataset:toy", "split": "val"}]},
                    "two sets are named 'toy-val'"),
    }
    for name, (spec, msg) in cases.items():
        write(tmp_path, name, spec)
        with pytest.raises(E.ExperimentError, match=msg):
            E.load_experiment(name, tmp_path)
    # git:lite8k's torch/ is a link to lite's: its weights are there
    write(tmp_path, "linked", {**base, "init": "git:lite8k", "config": "lite8k"})
    assert E.load_experiment("linked", tmp_path).init == "git:lite8k"
    # an experiment's weights: the config must take them (lite8k-roisize's RCNN under lite8k)
    write(tmp_path, "roisize", {**base, "config": "lite8k-roisize", "init": "models/lite8k-roof5"})
    write(tmp_path, "fromit", {**base, "config": "lite8k", "init": "experiment:roisize"})
    with pytest.raises(E.ExperimentError, match=r"fromit\.init: experiment:roisize's weights .* 'lite8k-roisize'"):
        E.load_experiment("fromit", tmp_path)
    write(tmp_path, "cyc1", {**base, "init": "experiment:cyc2"})
    write(tmp_path, "cyc2", {**base, "init": "experiment:cyc1"})
    with pytest.raises(E.ExperimentError, match="comes back"):
        E.load_experiment("cyc1", tmp_path)


def test_a_chain_of_experiments_with_a_made_dataset_losses_side_by_side_and_epochs(tmp_path, monkeypatch):
    """`base` trains on a dataset that `cu synth` makes first and is evaluated on two sets (one
    its first 2 frames); `next` starts from base's final weights, trains two stage-2 losses side
    by side and evaluates each after epoch 1: one export, detection and result line each."""
    torch.manual_seed(0)
    cfg = tiny_cfg()
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(cfg.to_dict()))
    bundle = _init_bundle(cfg, tmp_path / "init")
    ds = tmp_path / "datasets.json"
    toy = tmp_path / "data" / "toy"
    ds.write_text(json.dumps({"toy": {"description": "toy frames", "root": str(toy),
                                      "synth": {"frames": 4, "seed": 3, "val_fraction": 0.5}}}))
    monkeypatch.setattr(S, "DATASETS", ds)
    cu = tmp_path / "cu"
    cu.write_text(fake_cu())
    cu.chmod(cu.stat().st_mode | stat.S_IEXEC)
    monkeypatch.setenv("FAKE_CU_LOG", str(tmp_path / "cu.log"))
    exps, runs, results = tmp_path / "exps", tmp_path / "runs", tmp_path / "results.jsonl"
    opts = {"threads": 1, "workers": 0, "log_every": 1}
    write(exps, "base", {"description": "toy base", "init": str(bundle), "config": str(cfgp), "seed": 1,
                         "data": [{"root": "dataset:toy", "split": "train", "first": 3}],
                         "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4, "batch_size": 2}],
                         "eval": [{"root": "dataset:toy", "split": "val", "name": "val"},
                                  {"root": "dataset:toy", "split": "train", "first": 2}],
                         "train": opts})
    write(exps, "next", {"description": "toy next", "init": "experiment:base", "config": str(cfgp), "seed": 1,
                         "loss": ["corner-laplace", "l1"], "eval_epochs": [1],
                         "data": [{"root": "dataset:toy", "split": "train"}],
                         "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4, "batch_size": 2}],
                         "eval": {"root": "dataset:toy", "split": "val"}, "train": opts})
    base = ["--experiments", str(exps), "--runs", str(runs), "--results", str(results), "--cu", str(cu),
            "--datasets", str(ds)]
    assert E.main(base + ["run", "next"]) == 1  # base has not run: its weights are not there
    assert E.main(base + ["run", "base"]) == 0
    assert (toy / "synth.json").exists() and KittiRootIds(toy, "train") == [f"{i:06d}" for i in range(4)]
    r = E.Runner(E.load_experiment("base", exps), runs, results, cu, experiments=exps)
    assert "first3.txt" in r.record("train0-rcnn")["command"]
    assert [s.name for s in r.plan()] == ["train0-rcnn", "export", "detect-val", "detect-toy-train-first2",
                                          "eval-val", "eval-toy-train-first2"]
    assert sorted(p.name for p in (runs / "base" / "oof-toy-train-first2").iterdir()) == ["000000.txt", "000001.txt"]
    real = E.run_logged

    def copy_export(argv, log, env=None, cwd=None):  # next's exports: base's bundle (the export is tested above)
        if argv[1:3] == ["-m", "cumodels.export"]:
            shutil.copytree(runs / "base" / "export" / "bundle", argv[argv.index("--out") + 1])
            return None
        return real(argv, log, env, cwd)

    monkeypatch.setattr(E, "run_logged", copy_export)
    assert E.main(base + ["run", "next"]) == 0
    n = E.Runner(E.load_experiment("next", exps), runs, results, cu, experiments=exps)
    cmd = n.record("train0-rcnn")["command"]
    assert f"--init {runs / 'base' / 'export' / 'src'}" in cmd and "--loss corner-laplace,l1" in cmd
    assert "--save-epochs" in cmd
    calls = [json.loads(l) for l in (tmp_path / "cu.log").read_text().splitlines()]
    for loss in ("corner-laplace", "l1"):
        assert n.record(f"export-{loss}-e1") and n.record(f"eval-{loss}-e1")
        src = runs / "next" / f"export-{loss}-e1" / "src"
        meta = json.loads((src / "meta.json").read_text())
        assert meta["loss"] == loss and meta["epoch"] == 1
        trained = runs / "next" / "train0-rcnn" / loss
        assert (src / "rcnn.pt").read_bytes() == (trained / "epochs" / "rcnn-e1.pt").read_bytes()
        assert (src / "rpn.pt").read_bytes() == (trained / "rpn.pt").read_bytes()
        model = [c[c.index("--model") + 1] for c in calls if c[0] == "detect" and f"oof-{loss}-e1" in c[c.index("--out") + 1]]
        assert model == [str(src.parent / "bundle")]
    lines = [json.loads(l) for l in results.read_text().splitlines()]
    assert [(l["experiment"], l.get("eval_set"), (l.get("variant") or {}).get("loss")) for l in lines] == [
        ("base", "val", None), ("base", "toy-train-first2", None), ("next", None, "corner-laplace"), ("next", None, "l1")]
    table = E.results_table(lines).splitlines()
    assert table[2].startswith("| `base` on val |") and table[5].startswith("| `next` (l1, epoch 1) |")
    synths = [c for c in calls if c[0] == "synth"]
    assert len(synths) == 1 and "--val-fraction" in synths[0]


def KittiRootIds(root: Path, split: str) -> list[str]:
    from cumodels.layout import KittiRoot

    return KittiRoot(root).read_split(split)


def test_a_removed_bundle_is_restored_with_the_bundle_its_links_point_into(tmp_path, monkeypatch):
    """git:lite8k-longreal: its torch/rpn.pt is a link to ../../lite/torch/rpn.pt (the RPN it
    was trained on), so lite is restored beside it."""
    monkeypatch.setattr(S, "RESTORED", tmp_path)
    out = S.restore_bundle("lite8k-longreal")
    assert out == tmp_path / "lite8k-longreal" and (out / "model.json").is_file()
    assert (tmp_path / "lite" / "model.json").is_file()
    assert (out / "torch" / "rpn.pt").read_bytes() == (REPO / "models/lite8k-long/torch/rpn.pt").read_bytes()


def test_git_sources_without_the_history_validate_and_fail_clearly_when_run(monkeypatch, tmp_path):
    """A shallow clone (or one without .git) still validates every committed experiment: a
    `git:` source is checked when it runs, where restoring it says what is missing."""
    from cumodels import experiment_spec as S

    monkeypatch.setattr(S, "history_available", lambda: False)
    monkeypatch.setattr(S, "RESTORED", tmp_path)
    with pytest.raises(RuntimeError, match="git:lite: needs the git history"):
        S.restore_bundle("lite")
    names = sorted(p.stem for p in S.EXPERIMENTS_DIR.glob("*.json"))
    assert any('"git:' in (S.EXPERIMENTS_DIR / f"{n}.json").read_text() for n in names)
    need_shared()  # the committed experiments read ../shared's real frames
    for n in names:
        E.load_experiment(n)


def test_a_partial_synthetic_root_is_refused_where_it_would_shrink_the_recipe(tmp_path, monkeypatch):
    """A root of `dataset:NAME` written with `cu synth --only` lists fewer frames than the
    dataset has: an experiment reading a whole split of it (or more of it than it lists) is
    refused, naming the root and how to complete it; one reading its first N frames runs."""
    cfg = tiny_cfg()
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(cfg.to_dict()))
    bundle = _init_bundle(cfg, tmp_path / "init")
    toy = toydata.write_dataset(tmp_path / "data" / "toy", frames=4, seed=3)
    (toy / "ImageSets" / "trainval.txt").write_text("".join(f"{i:06d}\n" for i in range(4)))
    ds = tmp_path / "datasets.json"
    ds.write_text(json.dumps({"toy": {"description": "toy frames", "root": str(toy),
                                      "synth": {"frames": 8, "seed": 3, "val_fraction": 0.5}}}))
    monkeypatch.setattr(S, "DATASETS", ds)
    exps = tmp_path / "exps"
    for name, first in [("whole", None), ("first3", 3), ("first9", 9)]:
        data = {"root": "dataset:toy", "split": "train", **({"first": first} if first else {})}
        write(exps, name, {"description": name, "init": str(bundle), "config": str(cfgp), "seed": 1,
                           "data": [data], "stages": [{"stage": "rcnn", "epochs": 1, "lr": 1e-4}],
                           "eval": [{"root": str(toy), "split": "val"}], "train": {"threads": 1}})
    runner = lambda n: E.Runner(E.load_experiment(n, exps), tmp_path / "runs", tmp_path / "r.jsonl",  # noqa: E731
                                Path("/bin/true"), experiments=exps)
    runner("first3").prepare_data()
    for name in ("whole", "first9"):
        with pytest.raises(RuntimeError, match=r"holds 4 of its 8 frames .*--overwrite"):
            runner(name).prepare_data()


def test_a_run_goes_on_after_its_description_changes_but_not_after_its_recipe_does(tmp_path):
    """The run directory keeps the experiment as started: a new description (documentation) is
    the same experiment; any other changed key is refused, naming it."""
    raw = {"description": "a first description of the toy run", "init": "models/lite8k-long", "seed": 1}
    exp = dataclasses.replace(E.from_dict(E.Experiment, raw, "toy"), name="toy")
    E.Runner(exp, tmp_path).start(raw)
    E.Runner(exp, tmp_path).start({**raw, "description": "the same run, described better"})
    assert E.same_experiment(raw, {**raw, "description": "other"})
    assert not E.same_experiment(raw, {**raw, "seed": 2})
    with pytest.raises(E.ExperimentError, match=r"keys seed differ"):
        E.Runner(exp, tmp_path).start({**raw, "seed": 2})


def test_a_synthetic_set_with_a_car_roof_gap_passes_it_to_cu_synth():
    """``synth.car_roof_gap`` of datasets.json becomes ``cu synth --car-roof-gap``; without it
    the command is the one every existing set was made with."""
    plain = S.Synth(frames=10, seed=1)
    roof = S.Synth(frames=10, seed=1, car_roof_gap=0.05)
    a, b = plain.argv(Path("cu"), Path("out")), roof.argv(Path("cu"), Path("out"))
    assert "--car-roof-gap" not in a
    assert b[b.index("--car-roof-gap") + 1] == "0.05" and [x for x in b if x not in ("--car-roof-gap", "0.05")] == a
    ds = S.datasets()
    assert ds["synth-kitti-roof5"].synth.car_roof_gap == 0.05
    assert dataclasses.replace(ds["synth-kitti-roof5"].synth, car_roof_gap=0.0) == ds["synth-kitti"].synth
