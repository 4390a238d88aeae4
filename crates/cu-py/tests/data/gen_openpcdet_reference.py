#!/usr/bin/env python3
"""Regenerates openpcdet_reference.json: what OpenPCDet's own evaluator returns on the
committed 200-frame devkit fixture (crates/cu-eval/tests/data/eval_fixture), for
test_openpcdet_dropin.py.

    .venv/bin/python crates/cu-py/tests/data/gen_openpcdet_reference.py \
        --kitti-eval DIR --numba-python PY

DIR and PY as for scripts/bench_cu_kitti.py: a copy of OpenPCDet's
pcdet/datasets/kitti/kitti_object_eval_python (fetched for this only, never committed) and
the python of a throwaway venv with numba and numpy. Without a CUDA driver its rotated IoU
runs through the bench's CPU port (scripts/bench_cu_kitti.py: its own device functions,
float32, compiled with numba.njit); `--f64` runs them in float64 instead (on this fixture
both give the same file, which is the one committed).

Each case calls its `get_official_eval_result(gt_annos, dt_annos, classes, PR_detail_dict)`
on OpenPCDet-layout annos read from the fixture (float64, dimensions l h w), with the GT's
lower-case `dontcare` names written `DontCare` (OpenPCDet matches that name
case-sensitively, the devkit does not) and, per case, some detection alphas set to -10.
The file holds, per case, the result string, the ret_dict (in its order) and the
PR_detail_dict arrays' shapes; their values (flat, C order) for the cases "ids" (whose first
three classes are those of "names" and "order") and "second_alpha_invalid" only. Floats are
written by repr, so they read back exactly.
"""

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[3]
FIXTURE = REPO / "crates" / "cu-eval" / "tests" / "data" / "eval_fixture"

#: name -> (classes, which detection alphas become -10: None, "first" (the first frame with
#: detections, its first one: OpenPCDet then computes no AOS) or "second" (the second one of
#: every frame: OpenPCDet still computes AOS, using -10 as an angle)).
CASES = {
    "names": (["Car", "Pedestrian", "Cyclist"], None),
    "ids": ([0, 1, 2, 3, 4, 5], None),
    "order": (["Cyclist", 0, "Cyclist"], None),
    "first_alpha_invalid": (["Car", "Pedestrian", "Cyclist"], "first"),
    "second_alpha_invalid": (["Car", "Pedestrian", "Cyclist"], "second"),
}

WORKER = r'''
import json, sys
import numpy as np
parent, root, cases, out = sys.argv[1], sys.argv[2], json.loads(sys.argv[3]), sys.argv[4]
sys.path.insert(0, parent)
from kitti_object_eval_python import eval as kitti_eval
sys.path.insert(0, sys.argv[5])
from openpcdet_cases import annos_for
FULL_PR = ("ids", "second_alpha_invalid")
res = {}
for name, (classes, alpha) in cases.items():
    gt, dt = annos_for(root, alpha)
    pr = {}
    text, ret = kitti_eval.get_official_eval_result(gt, dt, classes, pr)
    res[name] = {"classes": classes, "alpha": alpha, "text": text,
                 "ret": [[k, float(v)] for k, v in ret.items()],
                 "ret_types": sorted({type(v).__name__ for v in ret.values()}),
                 "pr": {k: [list(pr[k].shape), pr[k].reshape(-1).tolist() if name in FULL_PR else None]
                        for k in pr}}
json.dump(res, open(out, "w"), separators=(",", ":"))
'''


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--kitti-eval", required=True, type=Path)
    ap.add_argument("--numba-python", required=True)
    ap.add_argument("--f64", action="store_true")
    ap.add_argument("--out", type=Path, default=HERE / "openpcdet_reference.json")
    a = ap.parse_args()
    sys.path.insert(0, str(REPO / "scripts"))
    from bench_cu_kitti import cpu_port

    with tempfile.TemporaryDirectory(prefix="cu-openpcdet-ref-") as tmp:
        tmp = Path(tmp)
        parent = cpu_port(a.kitti_eval, tmp, f64=a.f64)
        worker = tmp / "worker.py"
        worker.write_text(WORKER)
        subprocess.run([a.numba_python, str(worker), str(parent), str(FIXTURE), json.dumps(CASES),
                        str(a.out), str(HERE)], check=True)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
