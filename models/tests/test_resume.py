"""Resumable training: a run stopped mid-epoch and resumed with ``--resume`` ends
with exactly the weights of a run that was never stopped.

Exact (``torch.equal``) on CPU: every batch draws from its own numpy generator, the DataLoader
from a generator of the epoch's own, and the checkpoint keeps the optimiser, the schedule and
every RNG state (dropout is on in both stages below, so the torch state matters)."""
import json
import os
import signal
from pathlib import Path

import pytest
import torch

from cumodels import toydata, train
from tiny import tiny_cfg


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    return toydata.write_dataset(tmp_path_factory.mktemp("data"), frames=4, seed=7)


def _args(data: Path, cfgp: Path, out: Path, *extra: str) -> list[str]:
    return ["--data", str(data), "--config", str(cfgp), "--out", str(out), "--batch-size", "1", "--log-every", "1",
            "--workers", "0", "--threads", "1", "--no-val", "--seed", "3", *extra]


def _weights(path: Path) -> dict:
    return torch.load(path, map_location="cpu", weights_only=True)


def _assert_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def _log(out: Path) -> list[dict]:
    return [json.loads(l) for l in (out / "log.jsonl").read_text().splitlines()]


def test_stop_after_mid_epoch_then_resume_equals_uninterrupted(tmp_path, data):
    """RPN stage, 2 epochs of 4 batches: stopped after step 3 (mid-epoch 0, by --stop-after),
    then one command with --resume; the resumed half runs with a DataLoader worker, the
    uninterrupted run without (the batches do not depend on it)."""
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    common = ["--stage", "rpn", "--epochs", "2", "--ckpt-every", "0"]
    ref = tmp_path / "ref"
    train.main(_args(data, cfgp, ref, *common))
    run = tmp_path / "run"
    train.main(_args(data, cfgp, run, *common, "--stop-after", "3"))
    assert not (run / "rpn.pt").exists()
    st = torch.load(run / "ckpt_rpn.pt", weights_only=False)
    assert (st["epoch"], st["batch"], st["step"]) == (0, 3, 3)
    assert sorted(st["rng"]) == ["numpy", "python", "torch"] and len(st["order"]) == 4
    assert st["run"] == {"seed": 3, "batch_size": 1, "world": 1, "frames": 4}
    assert not list(run.glob("*.tmp")) and not list(run.glob(".*.tmp"))  # written by rename
    train.main(_args(data, cfgp, run, *common, "--resume", "--workers", "1"))
    _assert_equal(_weights(ref / "rpn.pt"), _weights(run / "rpn.pt"))
    ev = [r.get("event") for r in _log(run)]
    assert ev.count("stopped") == 1 and ev.count("resume") == 1
    a, b = torch.load(ref / "ckpt_rpn.pt", weights_only=False), torch.load(run / "ckpt_rpn.pt", weights_only=False)
    assert a["sched"] == b["sched"] and (a["epoch"], a["step"]) == (b["epoch"], b["step"]) == (2, 8)
    # a resume with another seed (so another order and other batches) is refused
    with pytest.raises(RuntimeError, match="seed"):
        train.main(_args(data, cfgp, run, *common, "--resume", "--seed", "4"))


def test_crash_after_a_time_checkpoint_then_resume_equals_uninterrupted(tmp_path, data, monkeypatch):
    """RCNN stage with dropout on a frozen RPN: --ckpt-every 0 and a tiny --ckpt-minutes, so every
    mid-epoch checkpoint is a time-based one; the run crashes inside step 4 (the checkpoint of
    step 3 stands) and is resumed with the same command plus --resume."""
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg(rcnn_dropout=0.3).to_dict()))
    rpn_run = tmp_path / "rpn"
    train.main(_args(data, cfgp, rpn_run, "--stage", "rpn", "--epochs", "1"))
    common = ["--stage", "rcnn", "--epochs", "2", "--rpn", str(rpn_run), "--loss", "corner-laplace",
              "--ckpt-every", "0", "--ckpt-minutes", "1e-9"]
    ref = tmp_path / "ref"
    train.main(_args(data, cfgp, ref, *common))
    real, calls = train.rcnn_loss, {"n": 0}

    def crashing(*a, **k):
        calls["n"] += 1
        if calls["n"] == 4:
            raise RuntimeError("simulated crash")
        return real(*a, **k)

    run = tmp_path / "run"
    monkeypatch.setattr(train, "rcnn_loss", crashing)
    with pytest.raises(RuntimeError, match="simulated crash"):
        train.main(_args(data, cfgp, run, *common))
    monkeypatch.setattr(train, "rcnn_loss", real)
    st = torch.load(run / "ckpt_rcnn.pt", weights_only=False)
    assert (st["epoch"], st["batch"], st["step"]) == (0, 3, 3)
    assert [r["step"] for r in _log(run) if r.get("event") == "checkpoint"] == [1, 2, 3]
    train.main(_args(data, cfgp, run, *common, "--resume"))
    _assert_equal(_weights(ref / "rcnn.pt"), _weights(run / "rcnn.pt"))


def test_sigterm_checkpoints_after_the_step_and_exits(tmp_path, data, monkeypatch):
    """SIGTERM during step 2: the step is finished, checkpointed, the process exits 143; the
    resumed run ends where an uninterrupted one does."""
    cfgp = tmp_path / "tiny.json"
    cfgp.write_text(json.dumps(tiny_cfg().to_dict()))
    common = ["--stage", "rpn", "--epochs", "1", "--ckpt-every", "0", "--ckpt-minutes", "0"]
    ref = tmp_path / "ref"
    train.main(_args(data, cfgp, ref, *common))
    real, calls = train.rpn_loss, {"n": 0}

    def signalled(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return real(*a, **k)

    run = tmp_path / "run"
    monkeypatch.setattr(train, "rpn_loss", signalled)
    with pytest.raises(SystemExit) as e:
        train.main(_args(data, cfgp, run, *common))
    assert e.value.code == 128 + signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # the handler is gone again
    monkeypatch.setattr(train, "rpn_loss", real)
    st = torch.load(run / "ckpt_rpn.pt", weights_only=False)
    assert (st["epoch"], st["batch"], st["step"]) == (0, 2, 2)
    train.main(_args(data, cfgp, run, *common, "--resume"))
    _assert_equal(_weights(ref / "rpn.pt"), _weights(run / "rpn.pt"))
