"""Uncertainty calibration fitted on real frames, measured out-of-fold:
``python -m cumodels.realcal NAME [--method isotonic|scaling] [--bootstrap N] [--final BUNDLE --out DIR]``.

``NAME`` is a finished cross-validated experiment (``python -m cumodels.experiment run NAME``):
its folds' bundles and its pooled out-of-fold sidecars of every real frame (``RUN/oof``). A
missing run directory is restored from its committed pack (``models/state/NAME.tar.gz``,
:mod:`cumodels.runpack`) first.

Measured without leaking (nested by fold): for each fold ``k``, ``cu calibrate`` fits fold ``k``'s
bundle on the out-of-fold sidecars of the *other* folds' frames (written by the other folds'
bundles: ``--det-bundles``, cross-fitting), and ``cu detect`` runs the calibrated bundle on fold
``k``'s own frames. So no frame's calibrated values come from maps that saw it, or from a network
that saw it. The pooled calibrated sidecars (``RUN/realcal-METHOD/oof``) are then scored by
``cu explain --bootstrap N --groups`` (the drives): ECE, mean z^2 and coverage per box parameter
and corner axis, raw against calibrated, and the paper's three claims with intervals.

``--fit in-sample`` fits fold ``k``'s maps on its own detections of its training frames instead:
what a bundle calibrated on the frames it was trained on gets, measured on held-out drives.

With ``--final BUNDLE --out DIR``: the maps of ``BUNDLE`` (the recipe retrained on every frame)
are fitted on all the out-of-fold sidecars (``--det-bundles`` every fold's bundle) and written
to ``DIR``: what the shipped bundle applies. ``--unmapped auto`` (the default) leaves unmapped
(``cu calibrate --unmapped``) each quantity whose maps scored no better than no map on the held-out
drives (calibrated ECE >= raw ECE in the nested table): a choice made on that table, so its
"calibrated" figures for the quantities left unmapped are their raw ones. ``--unmapped none``
maps every quantity; a comma-separated list names them.

Each step is skipped when its output exists (rerun to resume); ``--force`` redoes them.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from .experiment import ExperimentError, Runner, load_experiment, need_cu, run_logged, runs_dir
from .provenance import portable_path


def _calibrate(r: Runner, model: Path, split: Path, det: Path, det_bundles: list[Path], out: Path,
               method: str, log: Path, unmapped: list[str] | None = None) -> None:
    root = r.eval_set()[0]
    argv = [str(r.cu), "calibrate", "--data", str(root), "--split", str(split), "--model", str(model),
            "--det", str(det), "--out", str(out), "--method", method, "--dataset", r.exp.cv.root, "-q"]
    others = [b for b in det_bundles if b.resolve() != model.resolve()]
    if others:
        argv += ["--det-bundles", ",".join(str(b) for b in others)]
    if unmapped:
        argv += ["--unmapped", ",".join(unmapped)]
    run_logged(argv, log)


def nested(r: Runner, method: str, bootstrap: int, force: bool, fit: str = "out-of-fold") -> Path:
    """The nested out-of-fold calibration of experiment ``r``; returns its explain directory.

    ``fit="in-sample"`` fits fold ``k``'s maps instead on fold ``k``'s own detections of the
    frames it trained on (what calibrating a bundle on its own training frames gives), still
    scored on its held-out frames: the cost of fitting in-sample."""
    exp = r.exp
    if exp.cv is None:
        raise ExperimentError(f"{exp.name}: no cv, so no out-of-fold sidecars to calibrate on")
    if not r.record("eval"):
        raise ExperimentError(f"{exp.name} has not finished: python -m cumodels.experiment run {exp.name}")
    need_cu(r.cu)
    work = r.dir / (f"realcal-{method}" if fit == "out-of-fold" else f"realcal-{method}-{fit}")
    oof = work / "oof"
    if force and work.exists():
        shutil.rmtree(work)
    oof.mkdir(parents=True, exist_ok=True)
    folds = range(exp.cv.folds)
    bundles = [r.bundle(k) for k in folds]
    root = r.eval_set()[0]
    for k in folds:
        cal = work / f"fold{k}-bundle"
        if not (cal / "model.json").exists() and fit == "in-sample":
            own = work / f"fold{k}-own"  # fold k's bundle on the frames it trained on
            train_ids = r.fold_split(k, "train").read_text().split()
            if not all((own / f"{i}.json").exists() for i in train_ids):
                print(f"realcal {exp.name}: fold {k}: detect its {len(train_ids)} training frames", file=sys.stderr)
                run_logged([str(r.cu), "detect", *[str(root / "training" / "velodyne" / f"{i}.bin") for i in train_ids],
                            "--model", str(bundles[k]), "--out", str(own), "--jobs", str(max(1, exp.train.threads)),
                            "-q"], work / f"fold{k}-own-detect.out")
            print(f"realcal {exp.name}: fold {k}: fit on its own training frames (in-sample)", file=sys.stderr)
            _calibrate(r, bundles[k], r.fold_split(k, "train"), own, [], cal, method, work / f"fold{k}-calibrate.out")
        if not (cal / "model.json").exists():
            print(f"realcal {exp.name}: fold {k}: fit on the other folds' out-of-fold sidecars", file=sys.stderr)
            _calibrate(r, bundles[k], r.fold_split(k, "train"), r.pooled, bundles, cal, method,
                       work / f"fold{k}-calibrate.out")
        test = r.fold_split(k, "test")
        ids = test.read_text().split()
        if all((oof / f"{i}.json").exists() for i in ids):
            continue
        print(f"realcal {exp.name}: fold {k}: detect its {len(ids)} frames with the calibrated bundle", file=sys.stderr)
        scans = [str(root / "training" / "velodyne" / f"{i}.bin") for i in ids]
        run_logged([str(r.cu), "detect", *scans, "--model", str(cal), "--out", str(oof),
                    "--jobs", str(max(1, exp.train.threads)), "-q"], work / f"fold{k}-detect.out")
    out = work / "explain"
    argv = [str(r.cu), "explain", "--data", str(root), "--split", str(r.dir / "splits" / "all.txt"),
            "--det", str(oof), "--out", str(out), "--classes", ",".join(exp.classes), "-q"]
    if bootstrap:
        argv += ["--bootstrap", str(bootstrap), "--groups", str(r.dir / "splits" / "groups.tsv")]
    run_logged(argv, work / "explain.out")
    return out


def _first_threshold(summary: dict) -> tuple[dict | None, list[tuple[str, dict | None, dict | None]]]:
    """The recalibrated report's first matching threshold (3D IoU 0.5) and its rows: (name, raw,
    calibrated) per box parameter (raw: the correlation-aware recovery before the map), then per
    corner axis; ``(None, [])`` without a report."""
    levels = (summary.get("recalibrated") or {}).get("thresholds") or []
    if not levels:
        return None, []
    al = levels[0]["all"]
    rows = [(q["name"], q.get("recovered") or q.get("raw"), q.get("calibrated"))
            for q in al.get("params", []) + al.get("corner_axes", [])]
    return levels[0], rows


def table(summary: dict) -> str:
    """Raw against calibrated at the first matching threshold (3D IoU 0.5): ECE / mean z^2 /
    90 % coverage per box parameter (raw: the correlation-aware recovery before the map) and
    per corner axis."""
    lv, quantities = _first_threshold(summary)
    if lv is None:
        return "(no recalibrated report in summary.json)\n"
    al = lv["all"]
    rows = [f"matched at 3D IoU >= {lv['min_iou']}: {al['n_boxes']} boxes ({al['n_calibrated']} calibrated); "
            "ECE / mean z² / 90 % coverage", "", "| quantity | raw | calibrated |", "|---|---|---|"]

    def cell(s: dict | None) -> str:
        if not s:
            return "-"
        return f"{s['ece']:.3f} / {s['mean_z2']:.2f} / {s['coverage_50_90_95'][1]:.2f}"

    rows += [f"| {name} | {cell(raw)} | {cell(cal)} |" for name, raw, cal in quantities]
    ci = summary.get("recalibrated_interval")
    if ci:
        b = ci["bootstrap"]

        def iv(v: dict, digits: int = 3) -> str:
            if v.get("value") is None:
                return "-"
            lo, hi = v["interval"]
            return f"{v['value']:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"

        rows += ["", f"with 95 % intervals ({b['resamples']} resamples of {b['units']} {b['unit']}s; an ECE's "
                 "resamples lie mostly above it, as ECE >= 0 gains from noise):", "",
                 "| quantity | raw ECE | calibrated ECE | calibrated - raw ECE (paired) | calibrated mean z² | "
                 "calibrated 90 % coverage |", "|---|---|---|---|---|---|"]
        rows += [f"| {q['name']} | {iv(q['raw_ece'])} | {iv(q['calibrated_ece'])} | "
                 f"{iv(q.get('ece_change') or {})} | "
                 f"{iv(q['calibrated_mean_z2'], 2)} | {iv(q['calibrated_coverage_90'], 2)} |"
                 for q in ci["quantities"]]
    return "\n".join(rows) + "\n"


def no_better_than_raw(summary: dict) -> list[str]:
    """The quantities (``cu calibrate --unmapped`` names) whose calibrated ECE at the first
    matching threshold is no lower than their raw ECE, in the order of :func:`table`."""
    return [name.replace(" ", "-") for name, raw, cal in _first_threshold(summary)[1]
            if raw and cal and cal["ece"] >= raw["ece"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m cumodels.realcal", description=__doc__.split("\n")[0])
    ap.add_argument("name", help="a finished cross-validated experiment (models/experiments/NAME.json)")
    ap.add_argument("--method", default="isotonic", choices=["isotonic", "scaling"])
    ap.add_argument("--bootstrap", type=int, default=1000, help="cu explain --bootstrap N (0: none)")
    ap.add_argument("--final", type=Path, help="the recipe retrained on every frame: fit its maps on all folds")
    ap.add_argument("--out", type=Path, help="with --final: where the calibrated bundle is written")
    ap.add_argument("--unmapped", default="auto", metavar="auto|none|Q,...",
                    help="with --final: the quantities left unmapped (default auto: those whose maps scored no "
                    "better than no map on the held-out drives)")
    ap.add_argument("--runs", type=Path, help="run directories' parent (default $CU_RUNS or ~/.cache/cu/runs)")
    ap.add_argument("--cu", type=Path, help="the cu binary (default $CU, or the release build)")
    ap.add_argument("--fit", default="out-of-fold", choices=["out-of-fold", "in-sample"],
                    help="fit fold k's maps on the other folds' out-of-fold sidecars (default), or on fold k's "
                    "own detections of its training frames (the in-sample fit a bundle gets on its training "
                    "frames); scored on fold k's held-out frames either way")
    ap.add_argument("--force", action="store_true", help="redo every step")
    a = ap.parse_args(argv)
    if (a.final is None) != (a.out is None):
        ap.error("--final and --out go together")
    try:
        r = Runner(load_experiment(a.name), a.runs or runs_dir(), cu=a.cu)
        r.restore_if_packed()  # a committed pack (models/state/NAME.tar.gz) where the run is missing
        out = nested(r, a.method, a.bootstrap, a.force, a.fit)
        summary = json.loads((out / "summary.json").read_text())
        sys.stdout.write(f"calibration of {a.name} ({a.method}, maps fitted {a.fit}), scored on held-out "
                         f"drives: {portable_path(out)}\n")
        sys.stdout.write(table(summary))
        if a.final is not None:
            assert r.exp.cv is not None
            bundles = [r.bundle(k) for k in range(r.exp.cv.folds)]
            unmapped = {"auto": no_better_than_raw(summary), "none": []}.get(
                a.unmapped, [q for q in a.unmapped.split(",") if q])
            _calibrate(r, a.final, r.dir / "splits" / "all.txt", r.pooled, bundles, a.out, a.method,
                       r.dir / f"realcal-{a.method}" / "final-calibrate.out", unmapped)
            sys.stdout.write(f"calibrated {a.final} on every out-of-fold sidecar: {a.out}"
                             f" (unmapped: {', '.join(unmapped) or 'none'})\n")
    except (ExperimentError, RuntimeError) as e:
        print(f"cumodels.realcal: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
