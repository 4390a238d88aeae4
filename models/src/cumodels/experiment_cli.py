"""The command line of :mod:`cumodels.experiment` (``python -m cumodels.experiment``):
``run``, ``status``, ``list``, ``check``, ``compare``, ``synval``, ``table``, ``pack`` and ``restore``;
the module's doc (and :mod:`cumodels.runpack`'s, for the last two) says what each does."""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from . import experiment as _experiment
from . import experiment_spec
from .experiment import (
    DATASETS,
    EXPERIMENTS_DIR,
    RESULTS,
    STATE_DIR,
    SYNTHETIC_VAL,
    TABLE_BEGIN,
    TABLE_END,
    EvalSet,
    ExperimentError,
    Runner,
    SchemaError,
    Source,
    config_name,
    eval_set_name,
    experiment_file,
    load_experiment,
    pack_path,
    partial_frames,
    portable_path,
    read_raw,
    read_results,
    results_table,
    runs_dir,
    write_table,
)


def describe(r: Runner) -> str:
    """What ``check NAME`` prints: the experiment, its sources of weights and data, its steps."""
    exp = r.exp
    out = [f"{exp.name}: {exp.description}", f"  config {config_name(exp, r.experiments)}, loss "
           f"{','.join(exp.losses)}, seed {exp.seed}; run dir {r.dir}"]
    for key in ("init", "rpn"):
        text = getattr(exp, key)
        if text is not None:
            src = Source.of(text)
            where = {"bundle": "a bundle", "git": "restored from the git history into ~/.cache/cu/models/",
                     "experiment": "the final weights of that experiment, fold by fold if it has folds (run it first)"}[src.kind]
            out.append(f"  {key} {text}: {where}")
    for text, root, ds in r.datasets():
        held = partial_frames(root, ds)
        state = (f"present, PARTIAL: {held} of {ds.synth.frames} frames" if held is not None and ds.synth
                 else "present") if root.is_dir() else (
            f"missing: made first by `cu {' '.join(ds.synth.argv(Path('cu'), root)[1:])}`" if ds.synth else "MISSING")
        out.append(f"  data {text} = {root} ({state})")
    for d in exp.data:
        out.append(f"  trains on {d.root}:{d.split}" + (f" (first {d.first})" if d.first else "")
                   + f" x{d.repeat} per epoch")
    out.append("  steps:")
    out += [f"    {step.name} after {','.join(step.after) or '-'}" for step in r.plan()]
    return "\n".join(out)


def run_folds(a: argparse.Namespace, runner: Runner, folds: int) -> None:
    """``run NAME --fold K`` for every fold, ``a.jobs`` child processes at a time (each fold's
    steps are locked and resumable, so a fold another process holds is waited for, not run twice).
    Raises when a fold fails, naming its log, after the others have finished."""
    glob = ["--experiments", str(a.experiments), "--results", str(a.results), "--runs", str(runner.dir.parent),
            "--state", str(a.state)]
    glob += [x for k in ("cu", "datasets") if getattr(a, k) for x in (f"--{k}", str(getattr(a, k)))]
    pending, running, failed = list(range(folds)), {}, []
    while pending or running:
        while pending and len(running) < a.jobs:
            k = pending.pop(0)
            log = runner.dir / f"fold{k}-run.out"
            cmd = [sys.executable, "-m", "cumodels.experiment", *glob, "run", a.name, "--fold", str(k)]
            with open(log, "a") as f:
                running[k] = (subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT), log)
            print(f"experiment {a.name}: fold {k} started ({log})", file=sys.stderr, flush=True)
        time.sleep(0.2)
        for k, (proc, log) in list(running.items()):
            if proc.poll() is not None:
                del running[k]
                print(f"experiment {a.name}: fold {k} " + ("done" if proc.returncode == 0 else
                      f"FAILED (exit {proc.returncode}; {log})"), file=sys.stderr, flush=True)
                if proc.returncode != 0:
                    failed.append(f"fold {k} (exit {proc.returncode}; {log})")
    if failed:
        raise RuntimeError("failed: " + ", ".join(failed))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cumodels.experiment", description=(_experiment.__doc__ or "").split("\n")[0])
    ap.add_argument("--experiments", type=Path, default=EXPERIMENTS_DIR, help="where NAME.json files are")
    ap.add_argument("--runs", type=Path, help="run directories' parent (default $CU_RUNS or ~/.cache/cu/runs)")
    ap.add_argument("--results", type=Path, default=RESULTS, help="the JSON-lines file results are appended to")
    ap.add_argument("--cu", type=Path, help="the cu binary (default $CU, or the release build)")
    ap.add_argument("--datasets", type=Path, help=f"the named datasets (default {portable_path(DATASETS)})")
    ap.add_argument("--state", type=Path, default=STATE_DIR,
                    help=f"where committed run packs NAME.tar.gz are (default {portable_path(STATE_DIR)})")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run (or resume) an experiment")
    r.add_argument("name")
    r.add_argument("--fold", type=int, help="only this fold's steps (e.g. one process per fold)")
    r.add_argument("--no-wait", action="store_true", help="return instead of waiting for steps another process holds")
    r.add_argument("--jobs", type=int, default=1, metavar="N",
                   help="a cross-validation's folds N at a time, one child process each (`run NAME --fold K`, "
                   "its output in RUN/foldK-run.out), then the pooled steps (default 1: one step at a time)")
    s = sub.add_parser("status", help="each step of an experiment: done, running or pending")
    s.add_argument("name")
    sub.add_parser("list", help="the experiments and how far each is")
    c = sub.add_parser("check", help="parse and validate an experiment, print its plan and commands")
    c.add_argument("name")
    p = sub.add_parser("compare", help="the paired drive bootstrap of two finished experiments (B - A)")
    p.add_argument("a")
    p.add_argument("name", metavar="b")
    v = sub.add_parser("synval", help="fold 0's bundle of a finished experiment on synthetic val (its AP and cu "
                       "detect's ms/scan, one result line; the table shows both as columns of its row)")
    v.add_argument("name")
    v.add_argument("--root", default=SYNTHETIC_VAL.root, help=f"the set's root (default {SYNTHETIC_VAL.root})")
    v.add_argument("--split", default=SYNTHETIC_VAL.split, help=f"its split (default {SYNTHETIC_VAL.split})")
    v.add_argument("--first", type=int, default=SYNTHETIC_VAL.first,
                   help=f"only the split's first N frames (default {SYNTHETIC_VAL.first})")
    k = sub.add_parser("pack", help="write a finished run's small state (weights, out-of-fold detections, records) "
                       "to STATE/NAME.tar.gz, to commit")
    k.add_argument("name")
    k.add_argument("--out", type=Path, help="another file to write (default STATE/NAME.tar.gz)")
    o = sub.add_parser("restore", help="put a packed run back into the missing run directory (run, realcal and an "
                       "experiment:NAME init do it by themselves)")
    o.add_argument("name")
    t = sub.add_parser("table", help="the results (--results) as a Markdown table")
    t.add_argument("--write", type=Path, metavar="FILE",
                   help=f"replace the table between {TABLE_BEGIN} and {TABLE_END} in FILE instead of printing it")
    a = ap.parse_args(argv)
    old = experiment_spec.DATASETS
    experiment_spec.DATASETS = a.datasets or old
    try:
        return _command(a, a.runs or runs_dir())
    finally:
        experiment_spec.DATASETS = old


def _command(a: argparse.Namespace, runs: Path) -> int:
    try:
        if a.cmd == "table":
            table = results_table(read_results(a.results))
            if a.write:
                write_table(a.write, table)
            else:
                sys.stdout.write(table)
            return 0
        if a.cmd == "list":
            files = sorted(list(a.experiments.glob("*.json")) + list(a.experiments.glob("*.toml")))
            width = max((len(p.stem) for p in files), default=0)
            for p in files:
                try:
                    exp = load_experiment(p.stem, a.experiments)
                except ExperimentError as e:
                    print(f"{p.stem:{width}s} INVALID: {e}")
                    continue
                r = Runner(exp, runs, a.results, a.cu, experiments=a.experiments, state=a.state)
                st = r.status() if (runs / exp.name).exists() else []
                n = len(r.plan())
                ndone = sum(1 for x in st if x[1] == "done")
                packed = " (packed: restore it)" if not st and pack_path(exp.name, a.state).is_file() else ""
                print(f"{p.stem:{width}s} {ndone:3d}/{n:<3d} steps{packed}  {exp.description}")
            return 0
        exp = load_experiment(a.name, a.experiments)
        runner = Runner(exp, runs, a.results, a.cu, experiments=a.experiments, state=a.state)
        if a.cmd == "pack":
            if not runner.dir.is_dir():
                raise RuntimeError(f"{runner.dir}: no run directory: run {exp.name} first")
            man = runner.pack(a.out)
            out = a.out or pack_path(exp.name, a.state)
            print(f"experiment {exp.name}: packed {man['files']} files ({man['bytes'] / 2**20:.1f} MB, "
                  f"{len(man['bundles'])} bundles to export again on restore) into {portable_path(out)}")
            return 0
        if a.cmd == "restore":
            if runner.dir.exists():
                raise RuntimeError(f"{runner.dir} exists: remove it to restore the pack instead")
            if not runner.restore_if_packed():
                raise RuntimeError(f"no pack of {exp.name}: {portable_path(pack_path(exp.name, a.state))} is missing")
            print(f"experiment {exp.name}: restored into {runner.dir}")
            return 0
        if a.cmd == "check":
            print(describe(runner))
            return 0
        if a.cmd == "status":
            print(f"{exp.name}: {exp.description}\nrun dir {runner.dir}")
            for name, state, detail in runner.status():
                print(f"  {name:28s} {state:8s} {detail}")
            return 0
        if a.cmd == "synval":
            e = SYNTHETIC_VAL if (a.root, a.split, a.first) == (SYNTHETIC_VAL.root, SYNTHETIC_VAL.split,
                                                                 SYNTHETIC_VAL.first) else EvalSet(a.root, a.split, a.first)
            runner.run_synval(e)
            print(f"experiment {exp.name}: {eval_set_name(e)} done; {runner.dir}", file=sys.stderr)
            return 0
        if a.cmd == "compare":  # B's frames, groups and bootstrap; RUN_B/compare-A.{json,out}
            if not (runner.dir / "steps" / "eval.json").exists():
                raise RuntimeError(f"{exp.name} has not finished: run it first")
            root, ids = runner.eval_set(None)
            got = runner.compare(a.a, root, ids, exp.cv.bootstrap if exp.cv else None)
            if "skipped" in got:
                raise RuntimeError(got["skipped"])
            sys.stdout.write((runner.dir / f"compare-{a.a}.out").read_text())
            return 0
        if a.jobs != 1 and (a.jobs < 1 or a.fold is not None or exp.cv is None):
            raise SchemaError(f"--jobs {a.jobs}: needs N >= 1, an experiment with cv folds and no --fold")
        runner.restore_if_packed()
        runner.start(read_raw(experiment_file(a.name, a.experiments)))
        if a.jobs != 1 and exp.cv is not None:
            run_folds(a, runner, exp.cv.folds)
        ok = runner.run(a.fold, wait=not a.no_wait)
        print(f"experiment {exp.name}: {'done' if ok else 'not finished (steps held by another run)'}; {runner.dir}",
              file=sys.stderr)
        return 0 if ok else 3
    except SchemaError as e:  # an experiment, dataset or config file that cannot run as written
        print(f"experiment: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # a step failed; its log is named
        print(f"experiment {getattr(a, 'name', a.cmd)}: {e}", file=sys.stderr)
        return 1
