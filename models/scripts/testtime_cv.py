#!/usr/bin/env python3
"""Test-time variants of a cross-validation's fold bundles against Car AP on held-out drives,
with the weights fixed: what ``cu detect`` could drop to run faster, and what it costs.

* ``post<P>``: ``P`` RPN proposals scored by the RCNN (``nms.rpn.post``, 64 in every shipped
  bundle; model.json's three copies of the proposal NMS changed). The RCNN graph's time grows
  with its ROIs (``[R, 7]``, ``R`` = the proposals that survive NMS).
* ``sa0-<M>x<K>`` (``--rcnn-sa0 MxK,...``): the RCNN's first set abstraction with ``M`` centres
  per ROI and ``K`` neighbours per centre (32 x 16 in every shipped bundle), the same weights: the
  graphs exported again from the fold's weights (``RUN/foldK-export/src``) with that config. Its
  second and third layers run on ``R x M x K`` grouped rows, the RCNN graph's largest products.
* ``int8`` (``--int8``): the RCNN graph quantised by ONNX Runtime's dynamic quantisation
  (``quantize_dynamic``, int8 weights, MatMul -> MatMulInteger; model.json's sha256 and op list
  updated); it needs the ``quant`` extra (``.venv/bin/pip install -e 'models[quant]'``: ml_dtypes).

For each variant each fold bundle of a finished run (``RUN/foldK-export/bundle``) detects its
held-out frames (``RUN/splits/foldK-test.txt``) into one pooled directory, ``cu eval --bootstrap
N --groups RUN/splits/groups.tsv`` scores the pooled set, and ``cu eval --compare`` pairs it
against the bundles as they are (B - A: the variant minus them, drive bootstrap).

    models/scripts/testtime_cv.py ~/.cache/cu/runs/default-recipe-cv OUT [--posts 48,32,24,16] [--int8]
    models/scripts/testtime_cv.py ~/.cache/cu/runs/default-recipe-cv OUT --posts '' --rcnn-sa0 32x8,16x16
    models/scripts/testtime_cv.py --int8-bundle models/lite8k-roof5 OUT   # one bundle's int8 variant only

Writes OUT/<variant>/ (detections), OUT/<variant>.json (the evaluation), OUT/compare-<variant>.json,
OUT/bundle-<variant>-foldK/ and prints one line per variant. CU: the cu binary (default the
release build). Timings are not measured here (they need a quiet machine): ``cargo run --release
-p cu-infer --example bench -- ROOT SPLIT N BUNDLE`` on a variant bundle gives them.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path


def cu_binary() -> Path:
    cu = os.environ.get("CU")
    if cu:
        return Path(cu)
    target = os.environ.get("CARGO_TARGET_DIR", str(Path.home() / ".cache" / "cu" / "target"))
    return Path(target) / "release" / "cu"


def variant(src: Path, dst: Path, post: int) -> Path:
    """``src`` with ``post`` proposals after the RPN's NMS (ONNX files linked, model.json rewritten)."""
    dst.mkdir(parents=True, exist_ok=True)
    for f in src.glob("*.onnx"):
        link = dst / f.name
        if link.is_symlink() or link.exists():
            link.unlink()
        link.symlink_to(f.resolve())
    m = json.loads((src / "model.json").read_text())
    n = dict(m["nms"]["rpn"], post=post)
    m["config"]["rpn"]["nms_test"], m["rpn"]["nms_test"], m["nms"]["rpn"] = dict(n), dict(n), dict(n)
    (dst / "model.json").write_text(json.dumps(m, indent=1))
    return dst


def sa0_variant(src_run: Path, dst: Path, npoint: int, nsample: int) -> Path:
    """The fold's weights (``src_run``: config.json, rpn.pt, rcnn.pt) exported with the RCNN's first
    set abstraction at ``npoint`` centres and ``nsample`` neighbours."""
    if (dst / "model.json").is_file():
        return dst
    run_dir = dst.parent / (dst.name + "-src")
    run_dir.mkdir(parents=True, exist_ok=True)
    for f in src_run.iterdir():
        if f.name != "config.json":
            link = run_dir / f.name
            if link.is_symlink() or link.exists():
                link.unlink()
            link.symlink_to(f.resolve())
    cfg = json.loads((src_run / "config.json").read_text())
    cfg["rcnn"]["sa"][0] = dict(cfg["rcnn"]["sa"][0], npoint=npoint, nsample=nsample)
    (run_dir / "config.json").write_text(json.dumps(cfg, indent=1))
    python = Path(sys.executable)
    r = subprocess.run([str(python), "-m", "cumodels.export", str(run_dir), "--out", str(dst)],
                       cwd=Path(__file__).resolve().parents[1], capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"testtime_cv.py: the export of {run_dir} failed (exit {r.returncode}):\n{r.stderr[-2000:]}")
    return dst


def int8_variant(src: Path, dst: Path) -> Path:
    """``src`` with its RCNN graph dynamically quantised (int8 weights; the RPN linked)."""
    import hashlib

    import onnx

    try:
        from onnxruntime.quantization import QuantType, quantize_dynamic
    except ImportError as e:
        sys.exit(f"testtime_cv.py: --int8 needs onnxruntime.quantization ({e}): "
                 ".venv/bin/pip install -e 'models[quant]'")

    dst.mkdir(parents=True, exist_ok=True)
    link = dst / "rpn.onnx"
    if link.is_symlink() or link.exists():
        link.unlink()
    link.symlink_to((src / "rpn.onnx").resolve())
    quantize_dynamic(str(src / "rcnn.onnx"), str(dst / "rcnn.onnx"), weight_type=QuantType.QInt8)
    m = json.loads((src / "model.json").read_text())
    data = (dst / "rcnn.onnx").read_bytes()
    m["sha256"]["rcnn.onnx"] = hashlib.sha256(data).hexdigest()
    m["onnx"]["ops"]["rcnn"] = sorted({n.op_type for n in onnx.load_from_string(data).graph.node})
    (dst / "model.json").write_text(json.dumps(m, indent=1))
    return dst


def run(argv: list[str], log: Path) -> None:
    with open(log, "a") as f:
        f.write("$ " + " ".join(argv) + "\n")
        f.flush()
        r = subprocess.run(argv, stdout=f, stderr=subprocess.STDOUT)
    if r.returncode != 0:
        sys.exit(f"testtime_cv.py: {argv[1]} failed (exit {r.returncode}); see {log}")


def main() -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("run", type=Path, help="a finished cross-validation run directory (cumodels.experiment)")
    ap.add_argument("out", type=Path)
    ap.add_argument("--int8-bundle", action="store_true",
                    help="RUN is a bundle: write its int8-RCNN variant to OUT (with its torch/ linked, for the bench) "
                    "and stop")
    ap.add_argument("--posts", default="48,32,24,16", help="proposal counts to try (comma-separated)")
    ap.add_argument("--rcnn-sa0", default="", help="the RCNN's first set abstraction, centres x neighbours "
                    "per ROI, to try (comma-separated MxK; the same weights)")
    ap.add_argument("--int8", action="store_true", help="also the int8 RCNN (ONNX Runtime dynamic quantisation)")
    ap.add_argument("--bootstrap", type=int, default=1000)
    a = ap.parse_args()
    if a.int8_bundle:
        int8_variant(a.run, a.out)
        if (a.run / "torch").is_dir() and not (a.out / "torch").exists():
            (a.out / "torch").symlink_to((a.run / "torch").resolve())
        print(f"wrote {a.out} (the RCNN of {a.run} quantised to int8)")
        return 0
    cu = cu_binary()
    if not cu.is_file():
        sys.exit(f"testtime_cv.py: no cu binary at {cu} (make build, or set CU)")
    exp = json.loads((a.run / "experiment.json").read_text())
    root = Path(exp["cv"]["root"])
    if not root.is_absolute():
        root = (Path(__file__).resolve().parents[2] / root).resolve()
    folds = int(exp["cv"]["folds"])
    splits = a.run / "splits"
    own = json.loads((a.run / "fold0-export" / "bundle" / "model.json").read_text())["nms"]["rpn"]["post"]
    a.out.mkdir(parents=True, exist_ok=True)
    log = a.out / "testtime_cv.log"
    base = f"post{own}"
    variants = [(f"post{p}", p) for p in [own] + [int(p) for p in a.posts.split(",") if p and int(p) != own]]
    sa0 = {}
    for v in [v for v in a.rcnn_sa0.split(",") if v]:
        try:
            m, k = (int(x) for x in v.lower().split("x"))
        except ValueError:
            sys.exit(f"testtime_cv.py: --rcnn-sa0 {v!r} is not MxK (two integers, e.g. 32x8)")
        if m < 1 or k < 1:
            sys.exit(f"testtime_cv.py: --rcnn-sa0 {v!r}: centres and neighbours must be >= 1")
        sa0[f"sa0-{m}x{k}"] = (m, k)
        variants.append((f"sa0-{m}x{k}", own))
    if a.int8:
        variants.append(("int8", own))
    common = ["--data", str(root), "--split", str(splits / "all.txt"), "--classes", "Car",
              "--bootstrap", str(a.bootstrap), "--groups", str(splits / "groups.tsv"), "-q"]
    for name, post in variants:
        det = a.out / name
        for k in range(folds):
            src, dst = a.run / f"fold{k}-export" / "bundle", a.out / f"bundle-{name}-fold{k}"
            if name == "int8":
                b = int8_variant(src, dst)
            elif name in sa0:
                b = sa0_variant(a.run / f"fold{k}-export" / "src", dst, *sa0[name])
            else:
                b = variant(src, dst, post)
            ids = (splits / f"fold{k}-test.txt").read_text().split()
            scans = [str(root / "training" / "velodyne" / f"{i}.bin") for i in ids]
            run([str(cu), "detect", *scans, "--model", str(b), "--out", str(det), "--jobs", "1", "-q"], log)
        run([str(cu), "eval", "--pred", str(det), "--json", str(a.out / f"{name}.json"), *common], log)
        rep = json.loads((a.out / f"{name}.json").read_text())
        car = rep["ap"]["Car"]
        iv = rep["interval"]["Car"]["3d"]["R40"][1]
        line = (f"{name:>8}: pooled Car 3D R40 mod {car['3d']['R40'][1]:.2f} [{iv[0]:.1f}, {iv[1]:.1f}], "
                f"BEV {car['bev']['R40'][1]:.2f}")
        if name != base:
            cmp = a.out / f"compare-{name}.json"
            run([str(cu), "eval", "--pred", str(a.out / base), "--compare", str(det), "--json", str(cmp), *common], log)
            d = json.loads(cmp.read_text())["difference"]["Car"]["3d"]["R40"][1]
            line += f"; minus {base}: {d['diff']:+.2f} [{d['interval'][0]:+.1f}, {d['interval'][1]:+.1f}]"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
