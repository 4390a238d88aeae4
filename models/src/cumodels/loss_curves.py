"""Loss curves of the baseline and the fast training paths, against seed noise.

    python -m cumodels.loss_curves --data ../shared/kitti-real-train [--config lite8k-roisize] \\
        [--init ../models/lite8k-roof5/torch] [--repeat 4] [--seeds 0,1] [--out DIR] [--json FILE]

Trains both stages for one epoch (``--repeat`` passes over ``--split``'s frames) with
``python -m cumodels.train``, once per path and seed: ``baseline`` (the reference code path) and
``--fast``, on one thread each, logging every step. It then reads each run's ``log.jsonl`` and
prints, per stage:

* ``path gap``: the mean absolute difference between the two paths' curves at the same seed;
* ``seed gap``: the same between two seeds of one path (the noise a recipe change must beat);
* each run's mean loss over the epoch.

Curves are compared after a moving average of ``--window`` steps (the raw per-step loss of a
batch of 4 jumps by more than the curves' trend). A path gap at or below the seed gap is "within
seed noise". The fast path computes the same step up to float rounding
(``tests/test_bench_fastpath.py``), so its stage-1 curve starts on the baseline's and drifts
from it only as rounding differences grow through the updates; stage 2 trains on each path's own
stage 1, whose proposals may already differ a little.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from .runproc import run_logged

PATHS = ("baseline", "fast")
STAGES = ("rpn", "rcnn")


def run_dir(out: Path, path: str, seed: int) -> Path:
    """Where the run of ``path`` at ``seed`` trains."""
    return out / f"{path}-s{seed}"


def train(args: argparse.Namespace, path: str, seed: int) -> Path:
    """One epoch of both stages on ``path`` at ``seed`` (skipped when its log is complete)."""
    d = run_dir(args.out, path, seed)
    cmd = [sys.executable, "-m", "cumodels.train", "--data", str(args.data), "--train-split", args.split,
           "--config", args.config, "--stage", "both", "--epochs", "1", "--data-repeat", str(args.repeat),
           "--seed", str(seed), "--no-val", "--threads", "1", "--workers", "0", "--log-every", "1",
           "--ckpt-minutes", "0", "--ckpt-every", "0", "--out", str(d)]
    if args.init:
        cmd += ["--init", str(args.init)]
    if args.max_frames:
        cmd += ["--max-frames", str(args.max_frames)]
    if path == "fast":
        cmd.append("--fast")
    stamp = json.dumps(cmd[1:])
    if (d / "rcnn.pt").exists() and (d / "cmd.json").exists() and (d / "cmd.json").read_text() == stamp:
        return d  # finished with these very arguments
    if d.exists():
        shutil.rmtree(d)  # unfinished, or other arguments: start over
    d.mkdir(parents=True)
    (d / "cmd.json").write_text(stamp)
    print(f"loss_curves: {path} seed {seed} -> {d}", file=sys.stderr, flush=True)
    try:  # signals passed on, so training checkpoints and stops
        run_logged(cmd, d / "train.out", env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    except RuntimeError as e:
        raise SystemExit(f"loss_curves: the {path} run at seed {seed} failed: {e}") from e
    return d


def curve(d: Path, stage: str) -> np.ndarray:
    """Per-step losses of ``stage`` in the run ``d`` (its ``log.jsonl``), in step order."""
    steps: dict[int, float] = {}
    with open(d / "log.jsonl") as f:
        for n, line in enumerate(f, 1):
            try:
                e = json.loads(line)
            except json.JSONDecodeError as err:
                raise SystemExit(f"{d / 'log.jsonl'}:{n}: not JSON: {err}") from err
            if e.get("stage") == stage and "event" not in e and "loss" in e:
                steps[int(e["step"])] = float(e["loss"])
    if not steps:
        raise SystemExit(f"{d / 'log.jsonl'}: no {stage} steps logged")
    return np.array([steps[k] for k in sorted(steps)])


def smooth(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the first ``window - 1`` points average what there is)."""
    c = np.cumsum(np.concatenate([[0.0], x]))
    i = np.arange(1, len(x) + 1)
    lo = np.maximum(0, i - window)
    return (c[i] - c[lo]) / (i - lo)


def gap(a: np.ndarray, b: np.ndarray, window: int) -> float:
    """Mean absolute difference of two smoothed curves over their common steps."""
    n = min(len(a), len(b))
    return float(np.mean(np.abs(smooth(a[:n], window) - smooth(b[:n], window))))


def compare(curves: dict, seeds: list[int], window: int) -> dict:
    """Path gap, seed gap and per-run means per stage, from ``curves[(path, seed, stage)]``."""
    out = {}
    for stage in STAGES:
        path_gaps = [gap(curves[("baseline", s, stage)], curves[("fast", s, stage)], window) for s in seeds]
        seed_gaps = {p: [gap(curves[(p, a, stage)], curves[(p, b, stage)], window)
                         for i, a in enumerate(seeds) for b in seeds[i + 1:]] for p in PATHS}
        noise = [g for v in seed_gaps.values() for g in v]
        out[stage] = {
            "steps": int(min(len(curves[(p, s, stage)]) for p in PATHS for s in seeds)),
            "path_gap": float(np.mean(path_gaps)),
            "path_gap_per_seed": path_gaps,
            "seed_gap": float(np.mean(noise)) if noise else None,
            "seed_gap_per_path": {p: (float(np.mean(v)) if v else None) for p, v in seed_gaps.items()},
            "mean_loss": {f"{p}-s{s}": float(np.mean(curves[(p, s, stage)])) for p in PATHS for s in seeds},
        }
        out[stage]["within_seed_noise"] = (None if out[stage]["seed_gap"] is None
                                           else out[stage]["path_gap"] <= out[stage]["seed_gap"])
    return out


def table(res: dict, window: int) -> str:
    """The report as text."""
    lines = [f"loss curves, moving average of {window} steps (mean |difference| per step)"]
    for stage, r in res.items():
        verdict = {True: "within seed noise", False: "OUTSIDE seed noise", None: "no second seed"}[r["within_seed_noise"]]
        sg = "n/a" if r["seed_gap"] is None else f"{r['seed_gap']:.4f}"
        lines.append(f"{stage}: {r['steps']} steps; path gap (baseline vs fast, same seed) {r['path_gap']:.4f}; "
                     f"seed gap {sg}: {verdict}")
        lines.append("  mean loss: " + ", ".join(f"{k} {v:.4f}" for k, v in r["mean_loss"].items()))
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cumodels.loss_curves", description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", required=True, type=Path, help="KITTI-layout root to train on")
    ap.add_argument("--split", default="train")
    ap.add_argument("--config", default="lite8k-roisize")
    ap.add_argument("--init", type=Path, help="start both stages from these weights (default: from scratch)")
    ap.add_argument("--repeat", type=int, default=4, help="passes over the split in the epoch (default 4)")
    ap.add_argument("--max-frames", type=int)
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds (two or more measure seed noise)")
    ap.add_argument("--window", type=int, default=10)
    ap.add_argument("--out", type=Path, default=Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "cu" / "loss-curves",
                    help="run directories (a finished run is reused; default ~/.cache/cu/loss-curves)")
    ap.add_argument("--json", type=Path, help="also write the report as JSON")
    args = ap.parse_args(argv)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--seeds {args.seeds!r}: expected integers, e.g. 0,1")
    if not seeds or len(set(seeds)) != len(seeds):
        ap.error(f"--seeds {args.seeds!r}: expected distinct integers")
    if args.window < 1 or args.repeat < 1:
        ap.error("--window and --repeat must be >= 1")
    curves = {}
    for s in seeds:
        for p in PATHS:
            d = train(args, p, s)
            for stage in STAGES:
                curves[(p, s, stage)] = curve(d, stage)
    res = compare(curves, seeds, args.window)
    print(table(res, args.window))
    if args.json:
        args.json.write_text(json.dumps({"window": args.window, "seeds": seeds, "config": args.config,
                                         "data": str(args.data), "repeat": args.repeat, "stages": res}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
