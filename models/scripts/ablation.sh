#!/usr/bin/env bash
# Exports each stage-2 run, detects the val split with `cu` (ONNX Runtime) and prints the
# ablation table of models/README.md (Car 3D AP, R11 and R40, easy/moderate/hard).
#
#   models/scripts/ablation.sh RUNS_ROOT DATA_ROOT [LOSS...]
#
# RUNS_ROOT/<loss>/ are the run dirs of `python -m cumodels.train --stage rcnn --loss
# l1,corner-l1,laplace,corner-laplace --out RUNS_ROOT` (each with rpn.pt and rcnn.pt). Writes
# RUNS_ROOT/<loss>/bundle/ (the exported model), RUNS_ROOT/<loss>/val-cu/ (cu detect output:
# KITTI results and JSON sidecars) and RUNS_ROOT/<loss>/eval.json. Set CU to the cu binary
# (default: the release build under CARGO_TARGET_DIR) and VPY to the venv's python.
set -euo pipefail
runs=${1:?usage: ablation.sh RUNS_ROOT DATA_ROOT [LOSS...]}
data=${2:?usage: ablation.sh RUNS_ROOT DATA_ROOT [LOSS...]}
shift 2
losses=("$@")
[ ${#losses[@]} -gt 0 ] || losses=(l1 corner-l1 laplace corner-laplace)
here=$(cd "$(dirname "$0")/../.." && pwd)
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
VPY=${VPY:-$here/.venv/bin/python}
[ -x "$CU" ] || { echo "ablation.sh: no cu binary at $CU (make build, or set CU)" >&2; exit 2; }
for loss in "${losses[@]}"; do
    run="$runs/$loss"
    [ -f "$run/rcnn.pt" ] || { echo "ablation.sh: $run/rcnn.pt missing (train it first)" >&2; exit 2; }
    if [ ! -f "$run/bundle/model.json" ] || [ "$run/rcnn.pt" -nt "$run/bundle/model.json" ]; then
        (cd "$here/models" && OMP_NUM_THREADS=2 "$VPY" -m cumodels.export "$run" --out "$run/bundle") >&2
    fi
    start=$(date +%s.%N)
    "$CU" eval --data "$data" --split val --model "$run/bundle" --det-cache "$run/val-cu" \
        --classes Car --json "$run/eval.json" --quiet > "$run/eval.txt"
    end=$(date +%s.%N)
    echo "$loss: detect + eval $(echo "$end - $start" | bc) s" >&2
done
"$VPY" - "$runs" "${losses[@]}" <<'PY'
import json, sys
from pathlib import Path
runs, losses = Path(sys.argv[1]), sys.argv[2:]
print("| stage-2 loss | 3D R11 easy | moderate | hard | 3D R40 easy | moderate | hard |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for loss in losses:
    rep = json.loads((runs / loss / "eval.json").read_text())
    car = rep["ap"]["Car"]["3d"]
    cells = [f"{car[r][d]:.2f}" for r in ("R11", "R40") for d in range(3)]
    print(f"| {loss} | " + " | ".join(cells) + " |")
PY
