#!/usr/bin/env bash
# A longer stage-2 schedule at the embedded default's point budget, with and without
# the real train frames. Both runs fine-tune models/lite's RCNN at 8192 points
# (configs/lite8k.json: models/lite8k, the embedded default before E, is exactly these weights) on
# models/lite's frozen RPN (shared by both runs), corner-laplace, OneCycle to lr 5e-4, 4 epochs,
# keeping the weights after every epoch (RUN/epochs/rcnn-eN.pt). E is models/lite8k-long (the
# embedded default before G2), F2 was models/lite8k-longreal (models/README.md, "Committed
# bundles"). models/lite, models/lite8k and models/lite8k-longreal are no longer committed:
# E, F and F2 start from models/lite's weights, G2 and RR2 from F2's (the former
# models/lite8k-longreal), both restored once from the git history (removed_bundle.sh);
# models/lite's RPN is models/lite8k-long/torch/rpn.pt, byte for byte (every run here but R and
# OR froze it, and those two start from it).
#   E: every procedural train frame of the targets' seed-2026 set (3712 frames, 928 batches of 4
#      per epoch): today's simulator, which models/lite was not trained on (it was trained before
#      the simulator's received-power sensor model);
#   F: the same frames + the 100 real train frames of ../shared/kitti-real-train 5 times per epoch,
#      the real-scan GT sampling and dropouts on the real frames only (--aug-sets 1);
#   F2: F without the GT sampling and the dropouts (only the config's flip, rotation and scaling,
#      as every run has): F's epoch 1 made twice E's background false positives on the real val
#      frames, like every real-frame fine-tune before it; F2 tells the augmentation from the
#      real frames themselves. (F was stopped after its epoch 1 for F2's core.)
#   E+: E continued: a second OneCycle from E's final weights, lr 2e-4 (LR_PLUS), 2 epochs
#      (EPOCHS_PLUS), the same frames and RPN; whether the longer schedule keeps gaining.
#   G: E+ with the ROI-size input of the box regression (configs/lite8k-roisize.json, loaded
#      from E's weights with zero weights for the new inputs): the same frames, order, seed,
#      lr and epochs as E+, so that E+ is its control;
#   G2: G's schedule from F2's final weights with F2's frames (+ the real train frames x5).
#   H: E+'s schedule (from E, lr 2e-4, 2 epochs, lite8k) with the real train frames of 18 of
#      their 20 drives mixed in 7 times per epoch (models/splits/kitti-real-train-fit.txt, 72
#      frames); the other 2 drives (models/splits/kitti-real-train-heldout.txt: 28 frames, 98
#      cars) are a real held-out set on which H, E+ (its control) and E are compared.
#   R: stage 1 fine-tuned at 8192 points on today's simulator: models/lite's RPN (trained at
#      4096 points on the simulator before its sensor model) 4 epochs on the 3712 train frames,
#      lr 5e-4; `export r N` pairs its epoch-N RPN with E's RCNN (models/lite8k-long).
#   RR: E+'s schedule (from E's RCNN, lr 2e-4, 2 epochs, simulation only) on R's final RPN, so
#      that E+ is its control: the RCNN adapted to R's proposals.
#   RR2: G2 exactly (from F2, lite8k-roisize, the real frames x5) on R's final RPN, so that G2 is
#      its control: R's proposals with an RCNN that sees real frames.
#   O: can this RCNN fit real cars at all? E's RCNN (models/lite8k-long) on the
#      72 real fit frames only (kitti-real-train-fit.txt, 10 times per epoch, 180 batches), 3
#      epochs, lr 5e-4, models/lite's RPN: its fit frames against the 28 held-out ones.
#   OR: the same question for stage 1: models/lite's RPN on those 72 real frames only (x10, 3
#      epochs, lr 5e-4); `export or N` pairs its epoch-N RPN with E's RCNN, so that E is its
#      control on the fit and the held-out frames.
#   OM: O at half the real share: E's RCNN on the first 720 procedural train frames + the 72 fit
#      frames x10 (1440 frames, 360 batches per epoch), 2 epochs, lr 5e-4, models/lite's RPN:
#      what half the batches real costs on synthetic val and gains on the held-out drives.
# The two processes take one core each; run both in the background:
#
#   models/scripts/long_train.sh e &   models/scripts/long_train.sh f2 &   (or f)
#   models/scripts/long_train.sh eplus               # after e
#   models/scripts/long_train.sh g &   models/scripts/long_train.sh g2 &   # after e and f2
#   models/scripts/long_train.sh h &   models/scripts/long_train.sh r &   # then rr and rr2, after r
#   models/scripts/long_train.sh o &   models/scripts/long_train.sh or &  # then om
#   models/scripts/long_train.sh export RUN EPOCH   # RUN/bundle-eEPOCH from RUN/epochs/rcnn-eEPOCH.pt (r, or: rpn-eEPOCH.pt + E's RCNN)
#
# Resumable: the same command continues from RUN/ckpt_rcnn.pt. Environment: SIM (default
# $HOME/.cache/cu/data/synth-kitti), RUNS ($HOME/.cache/cu/runs/long13), REAL_TRAIN
# (../shared/kitti-real-train), EPOCHS (4), LR (5e-4), VPY.
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
SIM=${SIM:-$HOME/.cache/cu/data/synth-kitti}
RUNS=${RUNS:-$HOME/.cache/cu/runs/long13}
REAL_TRAIN=${REAL_TRAIN:-$here/../shared/kitti-real-train}
EPOCHS=${EPOCHS:-4}
LR=${LR:-5e-4}
VPY=${VPY:-$here/.venv/bin/python}
INIT= # set per run below
RPN=$here/models/lite8k-long/torch/rpn.pt # models/lite's RPN, the same bytes
FIT=$here/models/splits/kitti-real-train-fit.txt # the 72 real frames of 18 drives (H, O, OR, OM)
CONFIG=lite8k

train() { # out [extra args...]; STAGE=rpn trains stage 1 from INIT's RPN instead
    local out=$1 stage=(--stage rcnn --rpn "$RPN")
    shift
    [ "${STAGE:-rcnn}" = rcnn ] || stage=(--stage rpn)
    mkdir -p "$out"
    (cd "$here/models" && OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 "$VPY" -m cumodels.train \
        --config "$CONFIG" --loss corner-laplace "${stage[@]}" --init "$INIT" \
        --out "$out" --data "$SIM" --train-split train --lr "$LR" --epochs "$EPOCHS" --save-epochs \
        --threads 1 --workers 1 --log-every 10 --ckpt-every 100 --resume --no-val --seed 13 \
        "$@" >>"$out/train.out" 2>&1)
}

plus() { # out [extra args...]: E+'s schedule, a second OneCycle (LR_PLUS, EPOCHS_PLUS)
    LR=${LR_PLUS:-2e-4} EPOCHS=${EPOCHS_PLUS:-2} train "$@"
}

real_only() { # out [extra args...]: O's and OR's schedule, the 72 real fit frames x10, 3 epochs
    SIM=$REAL_TRAIN EPOCHS=3 train "$@" --train-split "$FIT" --data-repeat 10
}

need_r() {
    [ -f "$RUNS/r/rpn.pt" ] || {
        echo "long_train: R has not finished (no $RUNS/r/rpn.pt)" >&2
        exit 2
    }
}

removed() { # NAME: the torch/ weights of models/NAME, no longer committed (from the git history)
    local d
    d=$("$here/models/scripts/removed_bundle.sh" "$1") || return
    echo "$d/torch"
}

need_real() {
    [ -f "$REAL_TRAIN/ImageSets/train.txt" ] || {
        echo "long_train: no real train frames at $REAL_TRAIN (set REAL_TRAIN)" >&2
        exit 2
    }
}

case "${1:-}" in
e)
    INIT=$(removed lite)
    train "$RUNS/e"
    ;;
f)
    need_real
    . "$here/models/scripts/realaug.sh"
    INIT=$(removed lite)
    train "$RUNS/f" --mix "$REAL_TRAIN:train:5" --aug-sets 1 "${REALAUG[@]}"
    ;;
f2)
    need_real
    INIT=$(removed lite)
    train "$RUNS/f2" --mix "$REAL_TRAIN:train:5"
    ;;
eplus)
    [ -f "$RUNS/e/rcnn.pt" ] || {
        echo "long_train: E has not finished (no $RUNS/e/rcnn.pt)" >&2
        exit 2
    }
    INIT=$RUNS/e plus "$RUNS/eplus"
    ;;
g)
    INIT=$here/models/lite8k-long/torch CONFIG=lite8k-roisize plus "$RUNS/g"
    ;;
g2)
    need_real
    f2=$(removed lite8k-longreal)
    INIT=$f2 CONFIG=lite8k-roisize plus "$RUNS/g2" --mix "$REAL_TRAIN:train:5"
    ;;
h)
    need_real
    INIT=$here/models/lite8k-long/torch plus "$RUNS/h" --mix "$REAL_TRAIN:$FIT:7"
    ;;
rr)
    need_r
    INIT=$here/models/lite8k-long/torch RPN=$RUNS/r/rpn.pt plus "$RUNS/rr"
    ;;
rr2)
    need_real
    need_r
    f2=$(removed lite8k-longreal)
    INIT=$f2 RPN=$RUNS/r/rpn.pt CONFIG=lite8k-roisize plus "$RUNS/rr2" \
        --mix "$REAL_TRAIN:train:5"
    ;;
r)
    INIT=$here/models/lite8k-long/torch STAGE=rpn train "$RUNS/r" # stage 1 reads only rpn.pt: models/lite's
    ;;
o)
    need_real
    INIT=$here/models/lite8k-long/torch real_only "$RUNS/o"
    ;;
om)
    need_real
    mkdir -p "$RUNS/om"
    head -n 720 "$SIM/ImageSets/train.txt" >"$RUNS/om/sim-train720.txt" # (--max-frames would cut the mix)
    INIT=$here/models/lite8k-long/torch EPOCHS=2 train "$RUNS/om" --train-split "$RUNS/om/sim-train720.txt" \
        --mix "$REAL_TRAIN:$FIT:10"
    ;;
or)
    need_real
    INIT=$here/models/lite8k-long/torch STAGE=rpn real_only "$RUNS/or" # models/lite's RPN, as R
    ;;
export)
    run=$RUNS/${2:?run: e, eplus, f, f2, g, g2, h, r, rr, rr2, o, om or or}
    ep=${3:?epoch}
    b=$run/bundle-e$ep
    src=$run/src-e$ep
    mkdir -p "$src"
    if [ -f "$run/epochs/rpn-e$ep.pt" ]; then # R, OR: its RPN, E's RCNN
        cp "$run/epochs/rpn-e$ep.pt" "$src/rpn.pt"
        cp "$here/models/lite8k-long/torch/rcnn.pt" "$run/config.json" "$run/meta.json" "$src/"
    else
        cp "$run/epochs/rcnn-e$ep.pt" "$src/rcnn.pt"
        cp "$run/rpn.pt" "$run/config.json" "$run/meta.json" "$src/"
    fi
    (cd "$here/models" && OMP_NUM_THREADS=2 "$VPY" -m cumodels.export "$src" --out "$b")
    echo "$b"
    ;;
*)
    sed -n '2,/^set -euo/{/^#/p}' "$0" >&2
    exit 2
    ;;
esac
