#!/usr/bin/env python3
"""Bench cu_kitti against kitti-object-eval-python on a KITTI-val-sized split, in one run.

    .venv/bin/python scripts/bench_cu_kitti.py --kitti-eval DIR --numba-python PY [--frames 3769]

DIR is a copy of kitti-object-eval-python (e.g. OpenPCDet's
pcdet/datasets/kitti/kitti_object_eval_python, fetched for the bench only; this script never
fetches or commits it) and PY the python of a throwaway venv that has numba and numpy
(`python3 -m venv /tmp/numba-venv && /tmp/numba-venv/bin/pip install numba`). cu_kitti must be
installed in the python running this script (`make wheel`).

Data: crates/cu-eval/tests/data/gen_eval_fixture.py --frames 3769 --seed 3769, the split of
`make bench-eval`. Both evaluators get the same annotation dicts (OpenPCDet's layout, read from
those files, float64); the read is not timed; cu_kitti's conversion of the dicts is.

kitti-object-eval-python computes BEV/3D overlaps with a numba CUDA kernel. Without a CUDA
driver it cannot even be imported (rotate_iou.py compiles its typed device functions at import:
CudaSupportError); the script records that error. Its only CPU path without edits is numba's CUDA
simulator (NUMBA_ENABLE_CUDASIM=1): the script times it on the first --sim-frames frames. For the
full split it runs the same code with its CUDA kernel replaced, at run time in a scratch copy,
by a CPU loop over the same device functions compiled with numba.njit (same signatures, same
float32 local arrays, so numba types the arithmetic as on the GPU; everything else of the
package runs unmodified). AP differences between the two evaluators are printed per ret_dict
key (R40) and for the R11 lines of the result string.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GEN = REPO / "crates" / "cu-eval" / "tests" / "data" / "gen_eval_fixture.py"
CLASSES = ["Car", "Pedestrian", "Cyclist"]

# Shared by both sides: OpenPCDet's kitti_common.get_label_anno layout (dimensions l h w).
READER = r'''
import numpy as np
def read_anno(path, with_score):
    try:
        rows = [l.split() for l in open(path).read().splitlines() if l.strip()]
    except FileNotFoundError:
        rows = []
    num = lambda a, b: np.array([[float(x) for x in r[a:b]] for r in rows], dtype=np.float64).reshape(-1, b - a)
    a = {"name": np.array([r[0] for r in rows]), "truncated": num(1, 2).reshape(-1),
         "occluded": np.array([int(r[2]) for r in rows], dtype=np.int64), "alpha": num(3, 4).reshape(-1),
         "bbox": num(4, 8), "dimensions": num(8, 11)[:, [2, 0, 1]], "location": num(11, 14),
         "rotation_y": num(14, 15).reshape(-1)}
    a["score"] = num(15, 16).reshape(-1) if with_score else np.zeros(len(rows))
    return a
def read_split(root, n=None):
    ids = open(f"{root}/ImageSets/val.txt").read().split()[:n]
    return ([read_anno(f"{root}/training/label_2/{i}.txt", False) for i in ids],
            [read_anno(f"{root}/pred/{i}.txt", True) for i in ids])
'''

# Runs in the numba venv: argv = package parent dir, data root, frames (or -1), mode, out json.
WORKER = READER + r'''
import json, sys, time, traceback
parent, root, n, mode, out = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
sys.path.insert(0, parent)
res = {"mode": mode}
try:
    t = time.perf_counter()
    from kitti_object_eval_python import eval as kitti_eval
    res["import_s"] = time.perf_counter() - t
except Exception as e:
    res["error"] = "".join(traceback.format_exception_only(type(e), e)).strip()
    json.dump(res, open(out, "w")); sys.exit(0)
gt, dt = read_split(root, None if n < 0 else n)
res["frames"] = len(gt)
if mode == "cpu-port":
    # numba compiles on first use: a cold call on 20 frames, then the timed warm call.
    t = time.perf_counter(); kitti_eval.get_official_eval_result(gt[:20], dt[:20], ["Car", "Pedestrian", "Cyclist"])
    res["warmup_s"] = time.perf_counter() - t
t = time.perf_counter()
text, ret = kitti_eval.get_official_eval_result(gt, dt, ["Car", "Pedestrian", "Cyclist"])
res["seconds"] = time.perf_counter() - t
res["text"], res["ret"] = text, {k: float(v) for k, v in ret.items()}
json.dump(res, open(out, "w"))
'''

HOST = r'''

@numba.njit(parallel=True)
def _rotate_iou_cpu_loop(boxes, query_boxes, iou, criterion):
    # The kernel's pairing: iou[n, k] = devRotateIoUEval(query_boxes[k], boxes[n]).
    for n in numba.prange(boxes.shape[0]):
        for k in range(query_boxes.shape[0]):
            iou[n, k] = devRotateIoUEval(query_boxes[k], boxes[n], criterion)


def rotate_iou_gpu_eval(boxes, query_boxes, criterion=-1, device_id=0):
    boxes = boxes.astype(np.float32)
    query_boxes = query_boxes.astype(np.float32)
    iou = np.zeros((boxes.shape[0], query_boxes.shape[0]), dtype=np.float32)
    if boxes.shape[0] and query_boxes.shape[0]:
        _rotate_iou_cpu_loop(boxes, query_boxes, iou, np.int32(criterion))
    return iou.astype(boxes.dtype)
'''


def cpu_port(pkg: Path, dest: Path, f64: bool = False) -> Path:
    """A scratch copy of the package whose rotate_iou.py runs its device functions on the CPU
    (with `f64`, in float64 throughout: the same code without float32 rounding)."""
    out = dest / "kitti_object_eval_python"
    shutil.copytree(pkg, out)
    src = (pkg / "rotate_iou.py").read_text()
    src, n_dev = re.subn(r"@cuda\.jit\(\s*('[^']*'),\s*device=True,\s*inline=True\)", r"@numba.njit(\1)", src)
    src, n_kernel = re.subn(r"@cuda\.jit\('[^']*',\s*fastmath=False\)\n", "", src)
    src, n_local = re.subn(r"cuda\.local\.array\(([^)]*?\)),\s*dtype=numba\.float32\)", r"np.empty(\1, dtype=np.float32)", src)
    if not (n_dev >= 10 and n_kernel == 1 and n_local >= 8):
        raise SystemExit(f"rotate_iou.py is not the expected kitti-object-eval-python file "
                         f"({n_dev} device functions, {n_kernel} kernel, {n_local} local arrays)")
    src += HOST
    if f64:
        src = src.replace("float32", "float64")
    (out / "rotate_iou.py").write_text(src)
    return dest


def run_worker(py: str, parent: Path, root: Path, frames: int, mode: str, tmp: Path, env_extra=None) -> dict:
    import os
    script = tmp / "worker.py"
    script.write_text(WORKER)
    out = tmp / f"{mode}.json"
    env = dict(os.environ, **(env_extra or {}))
    subprocess.run([py, str(script), str(parent), str(root), str(frames), mode, str(out)], check=True, env=env)
    return json.loads(out.read_text())


def r11_of(text: str) -> dict:
    """R11 values of the official block of a result string: {(class, metric): [e, m, h]}."""
    out, cls, in_r11 = {}, None, False
    for line in text.splitlines():
        m = re.match(r"(\w+) AP(_R40)?@", line)
        if m:
            cls, in_r11 = m.group(1), m.group(2) is None
            continue
        m = re.match(r"(bbox|bev|3d|aos)\s+AP:(.*)", line)
        if m and in_r11 and (cls, m.group(1)) not in out:
            out[(cls, m.group(1))] = [float(v) for v in m.group(2).split(",")]
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kitti-eval", required=True, type=Path, help="a kitti_object_eval_python directory")
    ap.add_argument("--numba-python", required=True, help="python of a venv with numba")
    ap.add_argument("--frames", type=int, default=3769)
    ap.add_argument("--seed", type=int, default=3769)
    ap.add_argument("--runs", type=int, default=5, help="timed runs of cu_kitti (median)")
    ap.add_argument("--sim-frames", type=int, default=20, help="frames for the CUDA-simulator run (0: skip)")
    ap.add_argument("--keep", action="store_true")
    a = ap.parse_args()
    import cu_kitti

    tmp = Path(tempfile.mkdtemp(prefix="cu-bench-kitti-"))
    try:
        root = tmp / "kitti"
        subprocess.run([sys.executable, str(GEN), "--out", str(root), "--frames", str(a.frames),
                        "--seed", str(a.seed)], check=True, capture_output=True)
        ns = {}
        exec(READER, ns)
        gt, dt = ns["read_split"](str(root))
        n_gt, n_dt = sum(len(x["name"]) for x in gt), sum(len(x["name"]) for x in dt)
        print(f"split: {len(gt)} frames, {n_gt} GT lines, {n_dt} detections "
              f"(gen_eval_fixture.py --frames {a.frames} --seed {a.seed})")

        times = []
        for _ in range(a.runs):
            t = time.perf_counter()
            text, ret = cu_kitti.get_official_eval_result(gt, dt, CLASSES)
            times.append(time.perf_counter() - t)
        cu_s = statistics.median(times)
        t = time.perf_counter()
        cu_kitti.evaluate(root, root / "pred", split="val")
        files_s = time.perf_counter() - t
        print(f"cu_kitti.get_official_eval_result (annos, conversion included): {cu_s:.3f} s "
              f"(median of {a.runs}); cu_kitti.evaluate (files): {files_s:.3f} s")

        plain = run_worker(a.numba_python, a.kitti_eval.parent, root, a.frames, "as-shipped", tmp)
        why = " ".join(l.strip() for l in plain.get("error", "imported").splitlines() if l.strip())[:160]
        print(f"kitti-object-eval-python as shipped, import without a CUDA driver: {why}")
        if "error" not in plain:
            print("  (it imported: this machine has a CUDA driver)")

        if a.sim_frames:
            sim = run_worker(a.numba_python, a.kitti_eval.parent, root, a.sim_frames, "cuda-simulator", tmp,
                             {"NUMBA_ENABLE_CUDASIM": "1"})
            t = time.perf_counter()
            cu_kitti.get_official_eval_result(gt[:a.sim_frames], dt[:a.sim_frames], CLASSES)
            cu_sim = time.perf_counter() - t
            print(f"CUDA simulator (NUMBA_ENABLE_CUDASIM=1), first {sim['frames']} frames: "
                  f"{sim['seconds']:.1f} s (numba compilation included); cu_kitti on them {cu_sim:.4f} s")

        port = run_worker(a.numba_python, cpu_port(a.kitti_eval, tmp / "port"), root, a.frames, "cpu-port", tmp)
        print(f"kitti-object-eval-python, CUDA kernel on the CPU (numba.njit, parallel), {port['frames']} frames: "
              f"{port['seconds']:.2f} s warm (first call on 20 frames, compiling: {port['warmup_s']:.1f} s)")
        print(f"speed-up of cu_kitti: {port['seconds'] / cu_s:.0f}x warm, "
              f"{(port['seconds'] + port['warmup_s']) / cu_s:.0f}x counting its compilation")

        port64 = run_worker(a.numba_python, cpu_port(a.kitti_eval, tmp / "port64", f64=True), root, a.frames,
                            "cpu-port-f64", tmp)
        print(f"the same with its rotated IoU in float64: {port64['seconds']:.2f} s warm")

        def compare(title, x_ret, y_ret, x_text, y_text):
            diffs = sorted(((abs(x_ret[k] - v), k, x_ret[k], v) for k, v in y_ret.items()), reverse=True)
            n_diff = sum(d[0] > 0 for d in diffs)
            print(f"{title}: R40 (ret_dict, {len(diffs)} keys): {n_diff} differ"
                  + (f", largest {diffs[0][0]:.4f} points" if n_diff else ""))
            for d, k, x, y in diffs[:n_diff]:
                print(f"  {k:28s} {x:9.4f} {y:9.4f} {x - y:+.4f}")
            x11, y11 = r11_of(x_text), r11_of(y_text)
            d11 = sorted(((abs(p - q), k, i, p, q) for k in y11 for i, (p, q) in enumerate(zip(x11[k], y11[k]))),
                         reverse=True)
            n11 = sum(d[0] > 0 for d in d11)
            print(f"  R11 (result string, {len(d11)} values): {n11} differ"
                  + ("".join(f"\n  {k[0]} {k[1]} {['easy', 'moderate', 'hard'][i]}: {p:.4f} vs {q:.4f}"
                             for _, k, i, p, q in d11[:min(n11, 4)])))

        compare("float32 IoU effect (float64 port - as shipped, float32)", port64["ret"], port["ret"],
                port64["text"], port["text"])
        compare("cu_kitti - kitti-object-eval-python (float32, as shipped)", ret, port["ret"], text, port["text"])
        compare("cu_kitti - kitti-object-eval-python with float64 IoU (its other differences from the devkit)",
                ret, port64["ret"], text, port64["text"])
    finally:
        if a.keep:
            print(f"kept: {tmp}")
        else:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
