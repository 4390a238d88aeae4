"""Data reader, overfit on toy frames, train CLI with resume, export parity ORT vs PyTorch."""
import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from cumodels import export, geometry, toydata, train
from cumodels.config import Aug, load_config, replace
from cumodels.data import KittiDataset, augment
from cumodels.losses import STAGE2_LOSSES

# The real KITTI sample beside the clone (as CI lays it out), or $CU_KITTI_SAMPLE.
KITTI_SAMPLE = Path(
    os.environ.get("CU_KITTI_SAMPLE", Path(__file__).resolve().parents[2] / ".." / "shared" / "kitti-sample")
)
# `make test` sets CU_REQUIRE_SHARED=1 under CI (.ci/run): there a missing sample fails the run.
if os.environ.get("CU_REQUIRE_SHARED") == "1" and not KITTI_SAMPLE.exists():
    raise RuntimeError(f"CU_REQUIRE_SHARED=1 but the KITTI sample is missing: {KITTI_SAMPLE}")


def tiny_cfg():
    changes = {"points.num_points": 1024, "rcnn.roi_per_image": 16, "rcnn.num_points": 64}
    changes.update({f"rpn.sa.{i}.npoint": n for i, n in enumerate((256, 64, 16, 8))})
    return replace(load_config("lite"), changes)


@pytest.mark.skipif(not KITTI_SAMPLE.exists(), reason="needs ../shared/kitti-sample")
def test_real_kitti_frame():
    cfg = load_config("lite")
    ds = KittiDataset(KITTI_SAMPLE, "val", cfg)
    f = ds.load(0)
    assert f.points.dtype == np.float32 and len(f.points) > 1000
    assert (f.points[:, 2] > 0).all()
    # most labelled cars near the sensor contain points
    assert len(f.boxes) >= 1
    assert geometry.points_in_box(f.points, f.boxes[0]).sum() > 0


def test_augment_keeps_points_in_boxes(tmp_path):
    cfg = tiny_cfg()
    toydata.write_dataset(tmp_path, frames=1, seed=3)
    f = KittiDataset(tmp_path, "train", cfg).load(0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        a = augment(f, Aug(flip=True, rot_range_deg=30.0, scale=(0.9, 1.1)), rng)
        for b0, b1 in zip(f.boxes, a.boxes):
            m0, m1 = geometry.points_in_box(f.points, b0), geometry.points_in_box(a.points, b1)
            # toy points lie exactly on box faces: float32 rounding may flip a few
            assert m0.sum() > 20 and (m0 != m1).sum() <= max(2, 0.05 * m0.sum())


def test_overfit_two_frames(tmp_path):
    torch.manual_seed(0)
    cfg = tiny_cfg()
    toydata.write_dataset(tmp_path, frames=2, seed=1)
    ds = KittiDataset(tmp_path, "train", cfg)
    frames = [ds.load(i) for i in range(2)]
    rpn, rcnn = train.build_models(cfg)
    opt = torch.optim.Adam(rpn.parameters(), lr=3e-3)
    rng = np.random.default_rng(0)
    samples = [train.rpn_sample(cfg, f, rng) for f in frames]
    hist = []
    for _ in range(40):
        pts, o = train.rpn_forward(rpn, samples)
        loss, _ = train.rpn_loss(cfg, pts, o, samples)
        opt.zero_grad()
        loss.backward()
        opt.step()
        hist.append(float(loss))
    assert hist[-1] < 0.5 * hist[0], hist[::8]
    # stage 2 on the frozen RPN, the paper's loss
    rpn.eval()
    opt2 = torch.optim.Adam(rcnn.parameters(), lr=3e-3)
    batch = train.rcnn_batch(cfg, rpn, frames, np.random.default_rng(1), train=True)
    assert len(batch["rois"]) > 0
    h2 = []
    for _ in range(40):
        o = rcnn(batch["points"], batch["features"], batch["scores"], batch["rois"], batch["pooled"], batch["sa"])
        loss, parts = train.rcnn_loss(cfg, "corner-laplace", o, batch)
        opt2.zero_grad()
        loss.backward()
        opt2.step()
        h2.append(float(loss))
    assert parts["fg"] > 0
    assert h2[-1] < h2[0] - 5, h2[::8]


def test_train_cli_resume_and_val(tmp_path):
    data = toydata.write_dataset(tmp_path / "data", frames=2, seed=2)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    out = tmp_path / "run"
    common = ["--data", str(data), "--config", str(cfgp), "--out", str(out), "--batch-size", "2", "--log-every", "1"]
    train.main(common + ["--stage", "rpn", "--epochs", "1"])
    train.main(common + ["--stage", "rpn", "--epochs", "2", "--resume"])
    log = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]
    assert any(r.get("event") == "resume" and r["epoch"] == 1 for r in log)
    train.main(common + ["--stage", "rcnn", "--epochs", "1", "--loss", "l1"])
    res = sorted((out / "val").glob("*.txt"))
    assert res, "validation wrote no result file"
    for line in res[0].read_text().splitlines():
        assert len(line.split()) == 16
    # Validation evaluates in process with cu_kitti (crates/cu-py), as `cu eval --json` would.
    report = json.loads((out / "val" / "eval.json").read_text())
    assert report["frames"] == len(res) and set(report["ap"]) == {"Car"}


@pytest.mark.parametrize("roi_size", [False, True], ids=["plain", "reg_roi_size"])
def test_export_parity(tmp_path, roi_size):
    torch.manual_seed(0)
    cfg = replace(tiny_cfg(), {"rcnn.reg_roi_size": roi_size})
    rpn, rcnn = train.build_models(cfg)
    # make BatchNorm statistics non-trivial so parity is tested on a non-identity graph
    for m in list(rpn.modules()) + list(rcnn.modules()):
        if isinstance(m, torch.nn.BatchNorm1d):
            m.running_mean.uniform_(-0.1, 0.1)
            m.running_var.uniform_(0.5, 2)
    if roi_size:  # non-zero weights on the ROI-size inputs, so that their path is in the graph's parity
        with torch.no_grad():
            rcnn.reg_head[0].net[0].weight[:, -3:].normal_(std=0.5)
    m = export.export_bundle(cfg, rpn, rcnn, tmp_path / "b", {"loss": "corner-laplace"})
    for g, d in m["parity_max_abs_diff"].items():
        assert max(d.values()) < 1e-4, (g, d)
    assert m["onnx"]["ir_version"] <= 10 and m["onnx"]["opset"] <= 20
    assert m["sha256"]["rpn.onnx"] == export.sha256(tmp_path / "b" / "rpn.onnx")


MODELS = Path(__file__).resolve().parents[1]
# Every bundle committed under models/ (a directory with a model.json): no hand-kept list.
COMMITTED = sorted(p.name for p in MODELS.iterdir() if (p / "model.json").is_file())
# The untrained test bundle of cu-infer (`make random-lite`), checked like the committed ones.
RANDOM_LITE = MODELS.parent / "crates" / "cu-infer" / "tests" / "data" / "random-lite"
BUNDLES = {**{n: MODELS / n for n in COMMITTED}, "random-lite": RANDOM_LITE}


def test_bundles_are_committed():
    assert COMMITTED, f"no bundle (a directory with model.json) under {MODELS}"
    assert (RANDOM_LITE / "model.json").is_file()


@pytest.mark.parametrize("name", sorted(BUNDLES))
def test_committed_bundle_is_current(name):
    b = BUNDLES[name]
    m = json.loads((b / "model.json").read_text())
    for f in ("rpn.onnx", "rcnn.onnx"):
        assert m["sha256"][f] == export.sha256(b / f)
    assert m["format_version"] == export.FORMAT_VERSION


def test_mid_epoch_checkpoint_and_resume(tmp_path, monkeypatch):
    """--ckpt-every writes mid-epoch checkpoints; --resume continues at the next batch, and the
    per-batch generators make the batches independent of where the run was resumed."""
    data = toydata.write_dataset(tmp_path / "data", frames=4, seed=3)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    out = tmp_path / "run"
    common = ["--data", str(data), "--config", str(cfgp), "--out", str(out), "--batch-size", "1",
              "--log-every", "1", "--ckpt-every", "2", "--workers", "0", "--stage", "rpn", "--epochs", "1"]
    real, calls = train.rpn_loss, {"n": 0}

    def crashing(*a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(train, "rpn_loss", crashing)
    with pytest.raises(KeyboardInterrupt):
        train.main(common)
    st = torch.load(out / "ckpt_rpn.pt", weights_only=False)
    assert (st["epoch"], st["batch"], st["step"]) == (0, 2, 2)
    monkeypatch.setattr(train, "rpn_loss", real)
    train.main(common + ["--resume"])
    log = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]
    assert any(r.get("event") == "resume" and r["batch"] == 2 for r in log)
    steps = [r for r in log if r.get("stage") == "rpn" and "loss" in r and "event" not in r]
    assert [r["batch"] for r in steps] == [1, 2, 3, 3, 4]  # batch 3 redone after the crash
    assert steps[2]["cls"] == steps[3]["cls"]  # the same points and labels
    st = torch.load(out / "ckpt_rpn.pt", weights_only=False)
    assert (st["epoch"], st["batch"], st["step"]) == (1, 0, 4)
    cfg = tiny_cfg()
    ds = KittiDataset(data, "train", cfg)
    a = train.EpochBatches(ds, cfg, np.arange(len(ds)), 1, 0, 0, 0)
    b = train.EpochBatches(ds, cfg, np.arange(len(ds)), 1, 0, 0, 0)
    assert np.array_equal(a[2][1][0]["points"], b[2][1][0]["points"])


def test_several_losses_side_by_side_equal_separate_runs(tmp_path):
    """--loss a,b trains each loss on the same batches and ROIs as a run of that loss alone:
    the weights are the same, and each gets a complete run dir OUT/<loss>/ with val results."""
    data = toydata.write_dataset(tmp_path / "data", frames=2, seed=4)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    common = ["--data", str(data), "--config", str(cfgp), "--batch-size", "2", "--log-every", "1",
              "--workers", "0", "--threads", "1"]
    rpn_run = tmp_path / "rpn"
    train.main(common + ["--out", str(rpn_run), "--stage", "rpn", "--epochs", "1"])
    both = tmp_path / "both"
    train.main(common + ["--out", str(both), "--stage", "rcnn", "--epochs", "2", "--rpn", str(rpn_run),
                         "--loss", "l1,corner-laplace", "--ckpt-every", "1", "--save-epochs"])
    # --save-epochs keeps each epoch's weights; the last equals the final rcnn.pt
    for loss in ("l1", "corner-laplace"):
        saved = sorted(p.name for p in (both / loss / "epochs").iterdir())
        assert saved == ["rcnn-e1.pt", "rcnn-e2.pt"]
        last = torch.load(both / loss / "epochs" / "rcnn-e2.pt", weights_only=True)
        final = torch.load(both / loss / "rcnn.pt", weights_only=True)
        assert all(torch.equal(last[k], final[k]) for k in final)
    alone = tmp_path / "alone"
    train.main(common + ["--out", str(alone), "--stage", "rcnn", "--epochs", "2", "--rpn", str(rpn_run),
                         "--loss", "corner-laplace"])
    a = torch.load(both / "corner-laplace" / "rcnn.pt", weights_only=True)
    b = torch.load(alone / "rcnn.pt", weights_only=True)
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k
    l1 = torch.load(both / "l1" / "rcnn.pt", weights_only=True)
    assert any(not torch.equal(l1[k], a[k]) for k in a if a[k].is_floating_point())
    for loss in ("l1", "corner-laplace"):
        d = both / loss
        assert (d / "rpn.pt").exists() and (d / "config.json").exists()
        assert json.loads((d / "meta.json").read_text())["loss"] == loss
        assert sorted(p.name for p in (d / "val").glob("*.txt")) == sorted(p.name for p in (alone / "val").glob("*.txt"))
        recs = [json.loads(l) for l in (d / "log.jsonl").read_text().splitlines()]
        assert all(r["head"] == loss for r in recs)
    assert (both / "corner-laplace" / "val" / "000000.txt").read_text() == (alone / "val" / "000000.txt").read_text()
    # resuming a finished pair of runs is refused when only one of them has a checkpoint
    (both / "l1" / "ckpt_rcnn.pt").unlink()
    with pytest.raises(RuntimeError, match="only some"):
        train.main(common + ["--out", str(both), "--stage", "rcnn", "--epochs", "2", "--rpn", str(rpn_run),
                             "--loss", "l1,corner-laplace", "--resume"])
    with pytest.raises(SystemExit):
        train.parse_args(["--data", "x", "--out", "y", "--loss", "l1,l1"])


def test_resume_with_other_epochs_reschedules(tmp_path):
    """--resume with a different --epochs keeps the weights and continues the OneCycle shape of
    the new length at the checkpoint's step."""
    data = toydata.write_dataset(tmp_path / "data", frames=4, seed=5)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    out = tmp_path / "run"
    common = ["--data", str(data), "--config", str(cfgp), "--out", str(out), "--batch-size", "2",
              "--log-every", "1", "--workers", "0", "--stage", "rpn"]
    train.main(common + ["--epochs", "1"])  # 2 steps of a 2-step schedule... then 3 epochs = 6 steps
    train.main(common + ["--epochs", "3", "--resume"])
    log = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]
    re = [r for r in log if r.get("event") == "reschedule"]
    assert len(re) == 1 and (re[0]["step"], re[0]["total_steps_was"], re[0]["total_steps"]) == (2, 2, 6)
    ref = torch.optim.lr_scheduler.OneCycleLR(
        torch.optim.AdamW([torch.zeros(1, requires_grad=True)], lr=0.002), max_lr=0.002, total_steps=6, pct_start=0.3)
    lrs = []
    for _ in range(6):
        ref.optimizer.step()
        ref.step()
        lrs.append(ref.get_last_lr()[0])
    steps = [r for r in log if r.get("stage") == "rpn" and "loss" in r and "event" not in r]
    assert [r["step"] for r in steps] == [1, 2, 3, 4, 5, 6]
    for r in steps[2:]:
        assert abs(r["lr"] - lrs[r["step"] - 1]) < 1e-12, (r["step"], r["lr"], lrs)
    st = torch.load(out / "ckpt_rpn.pt", weights_only=False)
    assert st["step"] == 6 and st["sched"]["total_steps"] == 6
    with pytest.raises(RuntimeError, match="steps"):
        train.main(common + ["--epochs", "2", "--resume"])


def test_torchrun_ddp_two_cpu_processes(tmp_path):
    """`torchrun --nproc_per_node 2` (gloo on CPU): both stages, two losses side by side (one of
    them leaves the scale head unused), equal shards per rank, rank 0 writes and validates."""
    import shutil
    import subprocess
    import sys

    torchrun = Path(sys.executable).with_name("torchrun")
    if not torchrun.exists() and shutil.which("torchrun") is None:
        pytest.skip("no torchrun")
    data = toydata.write_dataset(tmp_path / "data", frames=5, seed=6)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    out = tmp_path / "run"
    cmd = [str(torchrun if torchrun.exists() else "torchrun"), "--standalone", "--nproc_per_node", "2",
           "-m", "cumodels.train", "--data", str(data), "--config", str(cfgp), "--out", str(out),
           "--stage", "both", "--epochs", "1", "--batch-size", "1", "--threads", "1", "--workers", "0",
           "--log-every", "1", "--loss", "corner-laplace,l1"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600, cwd=Path(__file__).parents[1])
    assert r.returncode == 0, r.stderr[-4000:]
    rpn_log = [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]
    # 5 frames over 2 ranks: 2 each (the fifth dropped), so 2 batches of 1 per epoch
    assert [x["of"] for x in rpn_log if x.get("stage") == "rpn" and "loss" in x and "event" not in x] == [2, 2]
    for loss in ("corner-laplace", "l1"):
        assert (out / loss / "rcnn.pt").exists()
        assert sorted(p.name for p in (out / loss / "val").glob("*.txt"))


@pytest.mark.parametrize("name", sorted(BUNDLES))
def test_committed_bundle_has_no_absolute_path(name):
    """model.json says where its data and command were without naming the machine."""
    from cumodels.provenance import absolute_paths

    m = json.loads((BUNDLES[name] / "model.json").read_text())
    assert absolute_paths(m) == []
    assert m["rcnn"]["log_scales"] == export.LOG_SCALES[m["loss"]]
    assert m["nms"]["final_max_boxes"] == m["config"]["rcnn"]["final_max_boxes"]


def test_portable_paths_and_commands(tmp_path):
    from cumodels.provenance import absolute_paths, portable_command, portable_meta, portable_path

    repo, home = Path("/src/cu"), Path("/home/u")
    assert portable_path("/src/cu/models/lite8k-long", repo, home) == "models/lite8k-long"
    assert portable_path("/home/u/.cache/cu/data", repo, home) == "~/.cache/cu/data"
    assert portable_path("/mnt/big/kitti/object", repo, home) == "<elsewhere>/kitti/object"
    assert portable_path("rel/dir", repo, home) == "rel/dir"
    cmd = portable_command(["/src/cu/models/src/cumodels/train.py", "--data", "/home/u/d", "--out=/src/cu/runs/x",
                            "--epochs", "3"], repo, home)
    assert cmd == "python -m cumodels.train --data ~/d --out=runs/x --epochs 3"
    meta = portable_meta({"data": "/home/u/d", "command": "/x/cumodels/train.py --rpn /home/u/r", "seed": 0,
                          "nested": {"list": ["/mnt/a/b/c"]}}, repo, home)
    assert absolute_paths(meta) == [], meta
    assert absolute_paths({"a": {"b": "x --out /abs/p"}}) == ["a.b: /abs/p"]


def test_export_records_what_the_log_scales_mean(tmp_path):
    """Every stage-2 loss has a log-scale layout, and Rust knows each name
    (cu_core::sidecar::LogScaleLayout)."""
    assert set(export.LOG_SCALES) == set(STAGE2_LOSSES) | {None}
    rust = (Path(__file__).resolve().parents[2] / "crates/cu-core/src/sidecar.rs").read_text()
    for name in set(export.LOG_SCALES.values()):
        assert f'=> "{name}"' in rust, name


def test_format_version_is_the_one_rust_reads():
    """export.FORMAT_VERSION and cu-infer's contract::FORMAT_VERSION are the same number."""
    import re

    rust = (Path(__file__).resolve().parents[2] / "crates/cu-infer/src/contract.rs").read_text()
    m = re.search(r"pub const FORMAT_VERSION: u32 = (\d+);", rust)
    assert m and int(m.group(1)) == export.FORMAT_VERSION


def test_migrate_upgrades_a_format_1_bundle_and_keeps_its_graphs():
    b = MODELS / "lite8k-roof5"  # the embedded default
    m = json.loads((b / "model.json").read_text())
    old = json.loads(json.dumps(m))
    old["format_version"] = 1
    del old["config"]["rcnn"]["final_max_boxes"]
    del old["nms"]["final_max_boxes"]
    old["training"]["command"] = "/abs/models/src/cumodels/train.py --data /nowhere/x"
    new = export.migrate(old)
    assert new["format_version"] == export.FORMAT_VERSION
    assert new["config"]["rcnn"]["final_max_boxes"] == new["nms"]["final_max_boxes"] == 100
    assert new["sha256"] == m["sha256"]
    assert new["training"]["command"] == "python -m cumodels.train --data <elsewhere>/nowhere/x"
    with pytest.raises(ValueError):
        export.migrate({**m, "format_version": 99})


def test_lr_zero_is_a_learning_rate_and_negative_is_refused():
    """`--lr 0` used to fall back to the config's lr (`args.lr or cfg`): it must stay 0."""
    a = train.parse_args(["--data", "D", "--out", "O", "--lr", "0"])
    assert a.lr == 0.0
    assert train.parse_args(["--data", "D", "--out", "O"]).lr is None
    with pytest.raises(SystemExit):
        train.parse_args(["--data", "D", "--out", "O", "--lr", "-1e-3"])


def test_config_base_merges_over_its_base(tmp_path):
    """`"base": NAME` configs: lite8k is lite with 8192 points; nested keys merge, a cycle is refused."""
    lite, l8 = load_config("lite"), load_config("lite8k")
    assert l8.points.num_points == 8192 and l8.name == "lite8k"
    assert l8.points.area_z == lite.points.area_z and l8.rpn == lite.rpn
    assert "base" not in l8.to_dict()
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps({"base": str(b)}))
    b.write_text(json.dumps({"base": str(a)}))
    with pytest.raises(ValueError, match="comes back to itself"):
        load_config(str(a))


@pytest.mark.parametrize("fast", [False, True], ids=["reference", "fast"])
def test_bn_stats_moves_only_the_batchnorm_statistics(tmp_path, fast):
    """`--bn-stats`: every weight stays --init's; the running statistics become the cumulative
    mean over the epoch's batches (one batch here: exactly that batch's statistics)."""
    data = toydata.write_dataset(tmp_path / "data", frames=2, seed=3)
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    common = ["--data", str(data), "--config", str(cfgp), "--batch-size", "2", "--no-val", "--workers", "0"]
    common += ["--fast"] if fast else []
    init = tmp_path / "init"
    train.main(common + ["--out", str(init), "--stage", "rpn", "--epochs", "1"])
    out = tmp_path / "bn"
    train.main(common + ["--out", str(out), "--stage", "rpn", "--epochs", "2", "--bn-stats", "--init", str(init)])
    before = torch.load(init / "rpn.pt", weights_only=True)
    after = torch.load(out / "rpn.pt", weights_only=True)
    assert before.keys() == after.keys()
    moved = {k for k in before if not torch.equal(before[k], after[k])}
    stats = {k for k in before if k.endswith(("running_mean", "running_var", "num_batches_tracked"))}
    assert moved and moved <= stats, f"weights moved: {sorted(moved - stats)[:5]}"
    # two epochs of one batch each: the statistics of 2 batches, cumulatively averaged
    assert all(int(after[k]) == 2 for k in stats if k.endswith("num_batches_tracked"))
    with pytest.raises(SystemExit):
        train.parse_args(["--data", "D", "--out", "O", "--bn-stats"])  # nothing to re-estimate
