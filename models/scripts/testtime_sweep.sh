#!/usr/bin/env bash
# What the detector's two test-time settings do to Car AP and recall, with the weights fixed:
# the score threshold (the bundle's rcnn.score_thresh, 0.3 in every shipped bundle, then 0.1
# and 0) and the number of RPN proposals kept after NMS (the bundle's nms.rpn, post 64 of pre
# 1024 in every shipped bundle, then 128 of 2048 and 256 of 4096, each at the bundle's
# threshold; the variant bundles are the same ONNX files with model.json's three copies of the
# proposal NMS changed). The question: whether the
# real frames' misses are detections that the threshold or the proposal count cuts.
#
#   models/scripts/testtime_sweep.sh BUNDLE ROOT SPLIT OUT
#
# e.g. models/scripts/testtime_sweep.sh models/lite8k-roof5 ../shared/kitti-sample val /tmp/sweep
# ROOT: a KITTI object root (training/velodyne, label_2, calib); SPLIT: a name in ROOT/ImageSets
# or an id file. Writes OUT/<variant>/ (detections), OUT/<variant>.txt (`cu eval --diagnose`'s
# tables), OUT/<variant>.json (--json), OUT/<variant>.diag.json and OUT/<variant>.err (cu's
# messages); prints one line per variant. CU: the cu binary.
set -euo pipefail
usage="usage: testtime_sweep.sh BUNDLE ROOT SPLIT OUT"
bundle=$(realpath "${1:?$usage}")
root=${2:?$usage}
split=${3:?$usage}
out=${4:?$usage}
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
[ -x "$CU" ] || { echo "testtime_sweep.sh: no cu binary at $CU (make build, or set CU)" >&2; exit 2; }
[ -f "$bundle/model.json" ] || { echo "testtime_sweep.sh: no model.json in $bundle" >&2; exit 2; }
ids=$split
[ -f "$ids" ] || ids=$root/ImageSets/$split.txt
[ -f "$ids" ] || { echo "testtime_sweep.sh: no split $split (neither a file nor $root/ImageSets/$split.txt)" >&2; exit 2; }
mapfile -t scans < <(sed -e '/^[[:space:]]*$/d' -e "s|^|$root/training/velodyne/|" -e 's|$|.bin|' "$ids")
mkdir -p "$out"

variant() { # src dst pre post: the bundle with another proposal NMS (pre / post)
    rm -rf "$2"
    mkdir -p "$2"
    for f in "$1"/*.onnx; do ln -s "$f" "$2/"; done
    python3 - "$1/model.json" "$2/model.json" "$3" "$4" <<'PY'
import json, sys
m = json.load(open(sys.argv[1]))
n = dict(m["nms"]["rpn"], pre=int(sys.argv[3]), post=int(sys.argv[4]))
m["config"]["rpn"]["nms_test"], m["rpn"]["nms_test"], m["nms"]["rpn"] = dict(n), dict(n), dict(n)
json.dump(m, open(sys.argv[2], "w"), indent=1)
PY
}

run() { # name bundle threshold|-
    local d=$out/$1 t=()
    [ "$3" = - ] || t=(--score-threshold "$3")
    rm -rf "$d"
    "$CU" detect "${scans[@]}" --model "$2" --out "$d" "${t[@]}" --quiet >/dev/null 2>"$out/$1.err" ||
        { cat "$out/$1.err" >&2; exit 1; }
    "$CU" eval --data "$root" --split "$ids" --pred "$d" --classes Car --json "$out/$1.json" \
        --diagnose "$out/$1.diag.json" --quiet >"$out/$1.txt" 2>>"$out/$1.err" ||
        { cat "$out/$1.err" >&2; exit 1; }
    python3 - "$out/$1" "$1" <<'PY'
import json, sys
ap = json.load(open(sys.argv[1] + ".json"))["ap"]["Car"]
d = json.load(open(sys.argv[1] + ".diag.json"))[0]
r = d["recall"]
fp = len(d["false_positives"])  # one entry per false positive
print(f"{sys.argv[2]:>10}: Car R40 moderate 3D {ap['3d']['R40'][1]:.2f} BEV {ap['bev']['R40'][1]:.2f}   "
      f"recall of {r['gt']} GT BEV.5 {100 * r['bev_05']:.1f} % 3D.7 {100 * r['iou3d_07']:.1f} %   "
      f"{d['detections']} detections, {fp / d['frames']:.2f} false positives / frame")
PY
}

run bundle "$bundle" -
for t in 0.1 0; do run "score-$t" "$bundle" "$t"; done
for p in 128 256; do
    variant "$bundle" "$out/bundle-post$p" $((p * 16)) "$p"
    run "post-$p" "$out/bundle-post$p" -
done
