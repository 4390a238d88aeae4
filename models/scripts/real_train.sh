#!/usr/bin/env bash
# Training for real scans, in two steps that both start from weights, never from
# scratch (2 CPU cores):
#   A. realistic simulation only: models/lite (4096 points) fine-tuned on `cu synth --layouts`
#      frames (KITTI's own object lists, today's sensor model) mixed with ordinary `cu synth`
#      frames (so the procedural synthetic val is kept);
#   B. + real frames: A fine-tuned on a mix of both simulated sets and the 100 real train frames
#      of ../shared/kitti-real-train, with GT-box sampling from those real frames, object and beam
#      dropout (then the config's flip, rotation and scaling).
# A samples 4096 points per frame (configs/lite.json), B 8192 (configs/lite8k.json, the default's
# point budget; the weights' shapes do not depend on it). Each stage trains the RPN first
# (RUNS/{a,b}-rpn), then the corner-laplace RCNN on that frozen RPN (RUNS/{a,b}: a complete
# bundle source, rpn.pt copied in).
#
#   models/scripts/real_train.sh data     # the two simulated sets (SIM: the seed-2026 set of the targets; LAY)
#   models/scripts/real_train.sh train    # A then B, in the foreground (resumable: run it again)
#   models/scripts/real_train.sh train-c  # C: models/lite8k's RCNN fine-tuned on procedural + real frames
#   models/scripts/real_train.sh train-d  # D: B's recipe from models/lite8k, augmentation on the real frames only
#   models/scripts/real_train.sh swap-d   # RUNS/dx/bundle: D's RPN + models/lite8k's RCNN
#   models/scripts/real_train.sh export   # bundles RUNS/{a,b,c,d}/bundle
#   models/scripts/real_train.sh eval     # real_eval.sh of models/lite, models/lite8k, A, B, C and D into RUNS/eval-*
#
# models/lite and models/lite8k (models/lite's weights at 8192 points) are no longer committed:
# their files are restored once from the git history (removed_bundle.sh).
#
# Environment: SIM (default $HOME/.cache/cu/data/synth-kitti), LAY ($HOME/.cache/cu/data/synth-layouts),
# RUNS ($HOME/.cache/cu/runs/real11), REAL_TRAIN (../shared/kitti-real-train), LABELS
# (../shared/kitti-train-labels), CU, VPY. The frame counts, epochs and learning rates are below;
# every one of them is in each run's meta.json too (its `command`).
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
SIM=${SIM:-$HOME/.cache/cu/data/synth-kitti}
LAY=${LAY:-$HOME/.cache/cu/data/synth-layouts}
RUNS=${RUNS:-$HOME/.cache/cu/runs/real11}
REAL_TRAIN=${REAL_TRAIN:-$here/../shared/kitti-real-train}
LABELS=${LABELS:-$here/../shared/kitti-train-labels}
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
VPY=${VPY:-$here/.venv/bin/python}
LAY_FRAMES=${LAY_FRAMES:-2000}
# `cu synth --val-fraction` that splits 7481 frames into exactly the 3DOP sizes, 3712 train / 3769
# val (cumodels.config.SYNTH_VAL_FRACTION_3DOP; tests/test_experiment.py checks they agree).
VAL_FRACTION_3DOP=0.50387
# B trains at this point budget (lite8k: 8192 points, the same layers, so A's weights load).
CONFIG_B=${CONFIG_B:-lite8k}

# B, C and D's real-scan augmentation (REALAUG).
. "$here/models/scripts/realaug.sh"

removed() { # NAME: models/NAME, no longer committed, restored from the git history
    "$here/models/scripts/removed_bundle.sh" "$1"
}

need_cu() { [ -x "$CU" ] || { echo "real_train: no cu binary at $CU (make build, or set CU)" >&2; exit 2; }; }

# The first N ids of a split, as a split file of the root (ImageSets/NAME.txt).
subsplit() { # root split n name
    head -n "$3" "$1/ImageSets/$2.txt" >"$1/ImageSets/$4.txt"
}

train() { # out config stage init lr epochs [extra args...]
    local out=$1 config=$2 stage=$3 init=$4 lr=$5 epochs=$6
    shift 6
    mkdir -p "$out"
    (cd "$here/models" && OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 "$VPY" -m cumodels.train \
        --config "$config" --loss corner-laplace --stage "$stage" --out "$out" --init "$init" \
        --lr "$lr" --epochs "$epochs" --threads 1 --workers 1 --log-every 10 --ckpt-every 100 \
        --resume --no-val --seed 11 "$@" >>"$out/train.out" 2>&1)
}

case "${1:-}" in
data)
    need_cu
    [ -f "$SIM/ImageSets/val.txt" ] ||
        "$CU" synth -q --out "$SIM" --frames 7481 --seed 2026 --val-fraction "$VAL_FRACTION_3DOP"
    [ -f "$LAY/ImageSets/train.txt" ] ||
        "$CU" synth -q --out "$LAY" --frames "$LAY_FRAMES" --seed 31 --val-fraction 0 --layouts "$LABELS"
    subsplit "$SIM" train 1000 train1000
    subsplit "$SIM" train 500 train500
    subsplit "$LAY" train 1000 train1000
    subsplit "$LAY" train 500 train500
    ;;
train)
    # A: 2000 layout frames + 1000 procedural frames per epoch (750 batches of 4); RPN 2 epochs,
    # RCNN 1 (to fit a few hours of 2 cores).
    A=(--data "$LAY" --train-split train --mix "$SIM:train1000:1")
    lite=$(removed lite)/torch
    train "$RUNS/a-rpn" lite rpn "$lite" 5e-4 2 "${A[@]}"
    train "$RUNS/a" lite rcnn "$lite" 5e-4 1 --rpn "$RUNS/a-rpn" "${A[@]}"
    # B: 1000 layout + 500 procedural + the 100 real frames 5 times (2000 frames, 500 batches);
    # RPN 1 epoch, RCNN 1.
    B=(--data "$LAY" --train-split train1000 --mix "$SIM:train500:1" --mix "$REAL_TRAIN:train:5"
        "${REALAUG[@]}")
    train "$RUNS/b-rpn" "$CONFIG_B" rpn "$RUNS/a" 3e-4 1 "${B[@]}"
    train "$RUNS/b" "$CONFIG_B" rcnn "$RUNS/a" 3e-4 1 --rpn "$RUNS/b-rpn" "${B[@]}"
    ;;
train-c)
    # C: the RCNN of models/lite8k (models/lite's weights at 8192 points) fine-tuned on its own
    # frozen RPN, gently (lr 1e-4, 1 epoch), on 1000 procedural frames + the 100 real frames 4
    # times (350 batches), with the same augmentation as B: keeps the procedural set in view.
    lite=$(removed lite)/torch
    train "$RUNS/c" lite8k rcnn "$lite" 1e-4 1 --rpn "$lite/rpn.pt" \
        --data "$SIM" --train-split train1000 --mix "$REAL_TRAIN:train:4" "${REALAUG[@]}"
    ;;
train-d)
    # D: models/lite's weights at 8192 points in both stages (the embedded default's starting
    # point), RPN then RCNN, 1 epoch each at lr 2e-4, on 1000 procedural + 500 layout frames + the
    # 100 real frames 5 times (2000 frames, 500 batches). The GT sampling and the dropouts go to
    # the real frames only (--aug-sets 2): on simulated frames they cost synthetic val AP.
    D=(--data "$SIM" --train-split train1000 --mix "$LAY:train500:1" --mix "$REAL_TRAIN:train:5" --aug-sets 2
        "${REALAUG[@]}")
    lite=$(removed lite)/torch
    train "$RUNS/d-rpn" lite8k rpn "$lite" 2e-4 1 "${D[@]}"
    train "$RUNS/d" lite8k rcnn "$lite" 2e-4 1 --rpn "$RUNS/d-rpn" "${D[@]}"
    ;;
swap-d)
    # The part swap of D: D's RPN with models/lite8k's RCNN (models/lite/torch at 8192 points),
    # as RUNS/dx/bundle; which stage's fine-tune costs the synthetic val AP.
    mkdir -p "$RUNS/dx"
    lite=$(removed lite)/torch
    cp "$RUNS/d-rpn/rpn.pt" "$lite/rcnn.pt" "$RUNS/d/config.json" "$RUNS/d/meta.json" "$RUNS/dx/"
    (cd "$here/models" && OMP_NUM_THREADS=2 "$VPY" -m cumodels.export "$RUNS/dx" --out "$RUNS/dx/bundle")
    ;;
export)
    for s in a b c d; do
        [ -f "$RUNS/$s/rcnn.pt" ] || continue
        (cd "$here/models" && OMP_NUM_THREADS=2 "$VPY" -m cumodels.export "$RUNS/$s" --out "$RUNS/$s/bundle")
    done
    ;;
eval)
    need_cu
    lite=$(removed lite)
    lite8k=$(removed lite8k)
    for nb in "lite:$lite" "lite8k:$lite8k" "a:$RUNS/a/bundle" "b:$RUNS/b/bundle" "c:$RUNS/c/bundle" "d:$RUNS/d/bundle"; do
        [ -f "${nb#*:}/model.json" ] || continue
        echo "== ${nb#*:}"
        CU=$CU VPY=$VPY "$here/models/scripts/real_eval.sh" "${nb#*:}" "$SIM" "$RUNS/eval-${nb%%:*}"
    done
    ;;
*)
    sed -n '2,/^set -euo/{/^#/p}' "$0" >&2
    exit 2
    ;;
esac
