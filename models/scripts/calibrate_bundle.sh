#!/usr/bin/env bash
# The last step of an export: fits the bundle's post-hoc calibration with `cu calibrate` on a
# held-out calibration set the model never trained on, so that a retrained default ships
# calibrated (models/README.md, "Export, calibrate, evaluate").
#
#   models/scripts/calibrate_bundle.sh BUNDLE [OUT]
#
# BUNDLE: an exported bundle dir (model.json, rpn.onnx, rcnn.onnx). OUT: where the calibrated
# bundle goes (default: BUNDLE itself, whose model.json gains a `calibration` section).
# The calibration set is CALIB_ROOT (default $HOME/.cache/cu/data/synth-calib), generated when
# missing by `cu synth --frames 1000 --seed 77 --val-fraction 0` (seed 77: not the seed 2026 of
# the training data; every frame is in ImageSets/train.txt, the split fitted on, and val.txt is
# empty, so `cu calibrate`'s val refusal has nothing to refuse). Detections go to
# CALIB_DET (default OUT/../calib-det-<name>, removed afterwards unless KEEP_DET=1).
# METHOD: the map `cu detect` applies (default isotonic; or scaling). Set CU to the cu binary.
set -euo pipefail
bundle=${1:?usage: calibrate_bundle.sh BUNDLE [OUT]}
out=${2:-$bundle}
here=$(cd "$(dirname "$0")/../.." && pwd)
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
root=${CALIB_ROOT:-$HOME/.cache/cu/data/synth-calib}
frames=${CALIB_FRAMES:-1000}
seed=${CALIB_SEED:-77}
[ -x "$CU" ] || { echo "calibrate_bundle.sh: no cu binary at $CU (make build, or set CU)" >&2; exit 2; }
[ -f "$bundle/model.json" ] || { echo "calibrate_bundle.sh: no model.json in $bundle" >&2; exit 2; }
if [ ! -f "$root/ImageSets/train.txt" ]; then
    "$CU" synth --out "$root" --frames "$frames" --seed "$seed" --val-fraction 0 --quiet
fi
det=${CALIB_DET:-$(dirname "$out")/calib-det-$(basename "$out")}
cd "$here"
"$CU" calibrate --data "$root" --split train --model "$bundle" --out "$out" --det-cache "$det" \
    --method "${METHOD:-isotonic}" \
    --dataset "synth-calib: cu synth --frames $frames --seed $seed --val-fraction 0 (held out: not the training seed)" \
    --quiet
[ "${KEEP_DET:-0}" = 1 ] || rm -rf "$det"
