#!/usr/bin/env bash
# Exports a run (or takes a bundle) and measures it: Car AP on the 15 real
# KITTI val frames (../shared/kitti-sample) and on the synthetic val split, with `cu eval`
# (detection through `cu detect`), plus the per-GT diagnosis when `cu eval` has `--diagnose`.
#
#   models/scripts/real_eval.sh RUN_OR_BUNDLE SYNTH_ROOT [OUT]
#
# RUN_OR_BUNDLE: a run dir (rpn.pt, rcnn.pt, config.json, meta.json: exported to OUT/bundle) or
# a bundle dir (model.json). SYNTH_ROOT: a `cu synth` root with ImageSets/val.txt, or "-" to
# skip it. Writes OUT/{real,synth}/ (detections), OUT/{real,synth}.json (cu eval --json) and
# prints one line per set. Set CU to the cu binary and VPY to the venv's python.
#
# REAL_TRAIN=DIR (e.g. ../shared/kitti-real-train) also measures DIR's train split (OUT/realtrain*):
# 100 real frames, 388 cars, where a bundle trained on simulation only has never seen them; the 15
# val frames cap Car R40 at 22.5 / 50 / 55 ((n - 1) / 40 with n = 10 / 21 / 23 GT: fewer GT than the
# devkit's 40 recall points), 100 frames do not (perfect boxes score 100 there).
# Not a held-out figure for a bundle trained on those frames (the default, lite8k-longreal, ...).
set -euo pipefail
src=${1:?usage: real_eval.sh RUN_OR_BUNDLE SYNTH_ROOT [OUT]}
synth=${2:?usage: real_eval.sh RUN_OR_BUNDLE SYNTH_ROOT [OUT]}
out=${3:-$src/real-eval}
here=$(cd "$(dirname "$0")/../.." && pwd)
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
VPY=${VPY:-$here/.venv/bin/python}
real=${REAL:-$here/../shared/kitti-sample}
[ -x "$CU" ] || { echo "real_eval.sh: no cu binary at $CU (make build, or set CU)" >&2; exit 2; }
[ -d "$real" ] || { echo "real_eval.sh: no real frames at $real (set REAL)" >&2; exit 2; }
mkdir -p "$out"
if [ -f "$src/model.json" ]; then
    bundle=$src
else
    bundle=$out/bundle
    if [ ! -f "$bundle/model.json" ] || [ "$src/rcnn.pt" -nt "$bundle/model.json" ]; then
        (cd "$here/models" && OMP_NUM_THREADS=2 "$VPY" -m cumodels.export "$src" --out "$bundle") >&2
    fi
fi
diag() { if "$CU" eval --help | grep -q -- --diagnose; then echo --diagnose "$1"; fi; }
run() { # name root [split]
    rm -rf "${out:?}/$1"
    # shellcheck disable=SC2046
    "$CU" eval --data "$2" --split "${3:-val}" --model "$bundle" --det-cache "$out/$1" --classes Car \
        --json "$out/$1.json" $(diag "$out/$1-diagnose.json") --quiet > "$out/$1.txt"
    "$VPY" - "$out/$1.json" "$1" <<'PY'
import json, sys
r = json.load(open(sys.argv[1]))["ap"]["Car"]
f = lambda m: " / ".join(f"{v:.2f}" for v in r[m]["R40"])
print(f"{sys.argv[2]}: Car 3D R40 {f('3d')}   BEV R40 {f('bev')}")
PY
}
run real "$real"
[ "$synth" = "-" ] || run synth "$synth"
[ -z "${REAL_TRAIN:-}" ] || run realtrain "$REAL_TRAIN" train
