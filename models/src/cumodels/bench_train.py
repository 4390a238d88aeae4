"""Training-step benchmark: the baseline path against the fast path, side by side.

    python -m cumodels.bench_train [--data ../shared/kitti-real-train] [--synth ROOT] \\
        [--config lite8k-roisize] [--batch 4] [--batches 2] [--reps 2] [--threads 1]

Times one stage-1 step (frame loading + augmentation, point budget + labels, RPN index ops,
RPN forward, loss, backward, optimiser) and one stage-2 step (the same data part, the frozen
RPN's forward, proposals + NMS, ROI sampling, ROI pooling + RCNN index ops, RCNN forward, loss,
backward, optimiser), per frame, on the same frames and threads, for

* ``baseline``: the reference code path (numpy index ops, ``train.rpn_sample`` /
  ``train.rcnn_batch`` / the modules' ``forward``), i.e. ``fast_ops.native(False)``;
* ``fast``: native index ops, ``fast_train``'s steps, and stage 2 from ``rcnn_cache`` (the
  cache is filled before timing; its one-off cost per frame is printed apart).

The two paths run interleaved (A B A B ...) in one process so that a shared machine's load hits
both alike; ratios are what to read. Times are exclusive (a part nested in another is not
counted twice): their sum is the step. ``OPENBLAS_NUM_THREADS`` defaults to 1 (both paths).
Real frames: ``--data`` (split ``--split``); synthetic:
``--synth ROOT``, else ``cu synth`` (``$CU`` or ``~/.cache/cu/target/release/cu``) writes a few
frames to a temporary directory, else :mod:`cumodels.toydata` (the report says which).
"""

from __future__ import annotations

import os

# numpy's BLAS on one thread, as models/README.md asks of training runs: frame loading's 3x3
# products over whole scans otherwise spin BLAS threads against the busy cores (both paths)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import contextlib
import copy
import functools
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch

from . import fast_ops, fast_train, index_ops, rcnn_cache
from . import train as T
from .config import NetConfig, load_config
from .data import KittiDataset, augment

PARTS = ["load+aug", "budget+labels", "FPS", "ball query", "three-NN", "RPN fwd (frozen)", "proposals+NMS",
         "cache read", "ROI sampling", "ROI pool", "forward", "loss", "backward", "optimiser"]


class Timers:
    """Exclusive wall-clock time per part (a nested part's time is taken off its parent)."""

    def __init__(self) -> None:
        self.t: dict[str, float] = {}
        self.stack: list[list] = []

    @contextlib.contextmanager
    def part(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        self.stack.append([name, 0.0])
        try:
            yield
        finally:
            _, inner = self.stack.pop()
            dt = time.perf_counter() - t0
            self.t[name] = self.t.get(name, 0.0) + dt - inner
            if self.stack:
                self.stack[-1][1] += dt

    def wrap(self, name: str, f: Callable) -> Callable:
        @functools.wraps(f)
        def g(*a, **k):
            with self.part(name), torch.profiler.record_function(name):
                return f(*a, **k)

        return g


@contextlib.contextmanager
def patched(tm: Timers, stage: str) -> Iterator[None]:
    """Times the index ops and the stage-2 pieces where the training code calls them."""
    targets = [(T, "rpn_forward", "RPN fwd (frozen)")] if stage == "stage2" else []
    targets += [(fast_ops, "fps", "FPS"), (fast_ops, "ball_query", "ball query"), (fast_ops, "three_nn", "three-NN"),
               (index_ops, "roi_pool_many", "ROI pool"), (fast_ops, "roi_pool_many", "ROI pool"),
               (T, "proposals", "proposals+NMS"),
               (T, "sample_rois", "ROI sampling"), (rcnn_cache, "load_view", "cache read")]
    old = [(m, n, getattr(m, n)) for m, n, _ in targets]
    try:
        for m, n, part in targets:
            setattr(m, n, tm.wrap(part, getattr(m, n)))
        yield
    finally:
        for m, n, f in old:
            setattr(m, n, f)


def synth_root(arg: "str | None", frames: int, tmp: Path) -> tuple[Path, str]:
    """The synthetic frames' root and a line saying where they come from."""
    if arg:
        return Path(arg), f"synthetic frames of {arg}"
    cu = Path(os.environ.get("CU", Path.home() / ".cache/cu/target/release/cu"))
    if cu.exists():
        out = tmp / "synth"
        r = subprocess.run([str(cu), "synth", "--out", str(out), "--frames", str(frames), "--seed", "1"],
                           capture_output=True, text=True)
        if r.returncode == 0:
            return out, f"{frames} frames written by `{cu} synth --seed 1`"
        print(f"cu synth failed ({r.returncode}): {r.stderr.strip()[-300:]}; using cumodels.toydata", file=sys.stderr)
    from .toydata import write_dataset

    return write_dataset(tmp / "toy", frames=frames, seed=0, n_cars=6), f"{frames} cumodels.toydata frames (no cu binary)"


class Path_:
    """One path's models, optimisers and steps."""

    def __init__(self, name: str, cfg: NetConfig, rpn0, rcnn0, ds, cache: "rcnn_cache.ViewCache | None"):
        self.name, self.cfg, self.ds, self.cache = name, cfg, ds, cache
        self.fast = name == "fast"
        self.rpn = copy.deepcopy(rpn0)  # stage 1 (trained)
        self.frozen = copy.deepcopy(rpn0).eval()  # stage 2's frozen RPN
        for p in self.frozen.parameters():
            p.requires_grad_(False)
        self.rcnn = copy.deepcopy(rcnn0)
        self.opt1 = torch.optim.AdamW(self.rpn.parameters(), lr=1e-4, weight_decay=1e-3)
        self.opt2 = torch.optim.AdamW(self.rcnn.parameters(), lr=1e-4, weight_decay=1e-3)

    def _data(self, tm: Timers, ids, rng) -> tuple[list, list]:
        frames, samples = [], []
        for i in ids:
            with tm.part("load+aug"):
                f = augment(self.ds.load(int(i)), self.cfg.train.aug, rng)
            with tm.part("budget+labels"):
                s = T.rpn_sample(self.cfg, f, rng)
            frames.append(f)
            samples.append(s)
        return frames, samples

    def _update(self, tm: Timers, model, opt, loss) -> None:
        with tm.part("backward"):
            opt.zero_grad()
            loss.backward()
        with tm.part("optimiser"):
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            opt.step()

    def stage1(self, tm: Timers, ids, key) -> None:
        rng = np.random.default_rng(key)
        with fast_ops.native(self.fast):
            _, samples = self._data(tm, ids, rng)
            self.rpn.train()
            if self.fast:  # forward and loss in one (the box layer runs on the foreground only)
                with tm.part("forward"):
                    loss, _ = fast_train.rpn_step_loss(self.cfg, self.rpn, samples)
            else:
                with tm.part("forward"):
                    pts, o = T.rpn_forward(self.rpn, samples)
                with tm.part("loss"):
                    loss, _ = T.rpn_loss(self.cfg, pts, o, samples)
            self._update(tm, self.rpn, self.opt1, loss)

    def stage2(self, tm: Timers, ids, key, epoch: int) -> int:
        rng = np.random.default_rng(key)
        self.rcnn.train()
        with fast_ops.native(self.fast):
            if self.fast:
                assert self.cache is not None
                batch = self.cache.batch(ids, epoch, rng)
            else:
                frames, samples = self._data(tm, ids, rng)
                batch = T.rcnn_batch(self.cfg, self.frozen, frames, rng, train=True, samples=samples)
            if len(batch["rois"]) == 0:
                return 0
            args = (batch["points"], batch["features"], batch["scores"], batch["rois"], batch["pooled"], batch["sa"])
            with tm.part("forward"):
                o = fast_train.rcnn_forward(self.rcnn, *args) if self.fast else self.rcnn(*args)
            with tm.part("loss"):
                loss, _ = T.rcnn_loss(self.cfg, "corner-laplace", o, batch)
            self._update(tm, self.rcnn, self.opt2, loss)
            return len(batch["rois"])


def run_source(label: str, ds, cfg: NetConfig, a, rpn0, rcnn0, cache_root: Path) -> dict:
    """Interleaved A/B timing on one dataset: {stage: {path: Timers.t}} per frame, + cache fill."""
    n = min(len(ds), a.batch * a.batches)
    batches = [list(range(k, min(k + a.batch, n))) for k in range(0, n, a.batch)]
    cache = rcnn_cache.ViewCache(cache_root / label, cfg, rpn0.eval(), ds, seed=0, views=1)
    t0 = time.perf_counter()
    with fast_ops.native(True):
        for b in batches:
            for i in b:
                cache.get(i, 0)
    fill = (time.perf_counter() - t0) / n
    paths = {p: Path_(p, cfg, rpn0, rcnn0, ds, cache) for p in ("baseline", "fast")}
    res: dict = {"stage1": {p: {} for p in paths}, "stage2": {p: {} for p in paths}}
    frames = {"stage1": {p: 0 for p in paths}, "stage2": {p: 0 for p in paths}}
    warm = True
    for rep in range(a.reps + 1):  # rep 0 warms up (allocator, first calls), not counted
        order = ("baseline", "fast") if rep % 2 == 0 else ("fast", "baseline")
        for j, b in enumerate(batches):
            for stage in ("stage1", "stage2"):
                for p in order:
                    tm = Timers()
                    torch.manual_seed(1000 * rep + j)
                    with patched(tm, stage), torch.profiler.record_function(f"{stage}/{p}"):
                        if stage == "stage1":
                            paths[p].stage1(tm, b, [rep, j])
                        else:
                            paths[p].stage2(tm, b, [rep, j], epoch=0)
                    if not warm:
                        for k, v in tm.t.items():
                            res[stage][p][k] = res[stage][p].get(k, 0.0) + v
                        frames[stage][p] += len(b)
        warm = False
    for stage in res:
        for p in res[stage]:
            res[stage][p] = {k: v / max(frames[stage][p], 1) for k, v in res[stage][p].items()}
    res["cache_fill_s_per_frame"] = fill
    res["frames"] = n
    return res


def report(label: str, where: str, res: dict) -> list[str]:
    lines = [f"== {label}: {where}; {res['frames']} frames"]
    for stage, title in (("stage1", "stage-1 step (RPN)"), ("stage2", "stage-2 step (RCNN, frozen RPN)")):
        b, f = res[stage]["baseline"], res[stage]["fast"]
        tb, tf = sum(b.values()), sum(f.values())
        lines.append(f"  {title}: baseline {1 / tb:.2f} frames/s ({tb * 1e3:.0f} ms/frame), fast {1 / tf:.2f} frames/s "
                     f"({tf * 1e3:.0f} ms/frame): x{tb / tf:.2f}")
        lines.append(f"    {'part (ms/frame)':<18} {'baseline':>9} {'fast':>9} {'ratio':>7}")
        for k in PARTS:
            if k in b or k in f:
                vb, vf = b.get(k, 0.0) * 1e3, f.get(k, 0.0) * 1e3
                ratio = f"x{vb / vf:.1f}" if vf > 0.05 else ("-" if vb < 0.05 else "gone")
                lines.append(f"    {k:<18} {vb:9.1f} {vf:9.1f} {ratio:>7}")
    lines.append(f"  stage-2 cache fill, once per frame and view (fast path, not in the step): "
                 f"{res['cache_fill_s_per_frame'] * 1e3:.0f} ms/frame")
    return lines


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(prog="python -m cumodels.bench_train", description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[3] / "../shared/kitti-real-train"),
                    help="real KITTI-layout frames (default ../shared/kitti-real-train)")
    ap.add_argument("--split", default="train")
    ap.add_argument("--synth", help="synthetic KITTI-layout root (default: `cu synth` or toydata frames)")
    ap.add_argument("--synth-split", default="train")
    ap.add_argument("--config", default="lite8k-roisize")
    ap.add_argument("--rpn", help="RPN weights for stage 2's proposals (default: the embedded bundle's)")
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--batches", type=int, default=2, help="batches per source and rep")
    ap.add_argument("--reps", type=int, default=2, help="timed A/B rounds (after one warm-up round)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--only", choices=["real", "synth", "both"], default="both")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    a = ap.parse_args(argv)
    torch.set_num_threads(a.threads)
    cfg = load_config(a.config)
    torch.manual_seed(0)
    rpn0, rcnn0 = T.build_models(cfg)
    rpn_pt = Path(a.rpn) if a.rpn else Path(__file__).resolve().parents[2] / "lite8k-roof5/torch/rpn.pt"
    if rpn_pt.exists():
        rpn0.load_state_dict(torch.load(rpn_pt, map_location="cpu", weights_only=True))
        rpn_note = str(rpn_pt)
    else:
        rpn_note = "random RPN weights (no bundle)"
    out: dict = {"config": cfg.name, "threads": a.threads, "batch": a.batch, "rpn": rpn_note,
                 "native": fast_ops.native_available(), "command": " ".join(sys.argv)}
    lines = [f"bench_train: config {cfg.name}, {cfg.points.num_points} points, batch {a.batch}, "
             f"{a.threads} torch thread(s), RPN {rpn_note}, native kernels {'on' if out['native'] else 'unavailable'}",
             f"A/B interleaved, {a.reps} timed rounds after 1 warm-up; ratios = baseline time / fast time"]
    with tempfile.TemporaryDirectory(prefix="bench_train-") as tmp:
        tmpd = Path(tmp)
        sources = []
        if a.only in ("real", "both"):
            sources.append(("real", KittiDataset(a.data, a.split, cfg), f"real frames of {a.data} ({a.split})"))
        if a.only in ("synth", "both"):
            root, where = synth_root(a.synth, max(a.batch * a.batches, 4), tmpd)
            sources.append(("synth", KittiDataset(root, a.synth_split, cfg), where))
        for label, ds, where in sources:
            res = run_source(label, ds, cfg, a, rpn0, rcnn0, tmpd / "cache")
            out[label] = res
            out[label]["where"] = where
            rep = report(label, where, res)
            lines += rep
            print("\n".join(rep), flush=True)
        shutil.rmtree(tmpd / "cache", ignore_errors=True)
    print("\n".join(lines[:2]))
    if a.json:
        a.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
