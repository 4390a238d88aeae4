#!/usr/bin/env bash
# The label-noise ablation: the four stage-2 losses under exact and under noisy
# (`cu synth --label-noise kitti`) train labels, on one shared RPN, 2 seeds for corner-l1 and
# corner-laplace; val labels exact. Scaled to this 2-core machine (FRAMES train frames, EPOCHS
# stage-2 epochs, VAL val frames: say so next to any table made with it).
# Defaults: 400 train frames, 3 epochs, 150 val frames (about 1.5 h on 2 shared cores).
#
#   models/scripts/noise_ablation.sh data     # the three datasets (exact train, noisy train, val)
#   models/scripts/noise_ablation.sh train    # the 4 stage-2 processes, in the background, resumable
#   models/scripts/noise_ablation.sh status   # where each process is (last log line)
#   models/scripts/noise_ablation.sh curve    # export + `cu eval` each saved epoch (EVAL_EPOCHS), JOBS at a time
#   models/scripts/noise_ablation.sh baseline # the initial weights (models/lite) on the same val frames
#   models/scripts/noise_ablation.sh table    # the ablation table and the per-epoch curves
#
# Environment: ROOT (default $HOME/.cache/cu/abl13), FRAMES (800 generated), TRAIN_FRAMES (400
# of them trained on), EPOCHS (3), VAL (300 generated), VAL_SPLIT (val150: its first 150 frames),
# EVAL_EPOCHS (default "1 2 3"), LR (the OneCycle peak; default: the config's, 2e-3), RPN (default models/lite/torch: the shipped model's RPN,
# shared by every run), INIT (default models/lite/torch: every stage-2 run starts from the
# shipped RCNN's weights, trained with corner-laplace; from scratch, 400 frames x 3 epochs reach
# only a few AP), CU (the cu binary), VPY (the venv's python). models/lite, the shipped model
# then, is no longer committed: its files are restored once from the git history
# (removed_bundle.sh) when RPN, INIT or the baseline needs them.
# Same RPN, batches, ROIs and initial weights: the losses of one process share them by
# construction (cumodels.train --loss a,b,...), and both conditions use the same frames, seed
# and order, so they differ only in the labels.
set -euo pipefail
here=$(cd "$(dirname "$0")/../.." && pwd)
ROOT=${ROOT:-$HOME/.cache/cu/abl13}
FRAMES=${FRAMES:-800}
EPOCHS=${EPOCHS:-3}
INIT=${INIT:-}
VAL_SPLIT=${VAL_SPLIT:-val150}
TRAIN_FRAMES=${TRAIN_FRAMES:-400}
VAL=${VAL:-300}
EVAL_EPOCHS=${EVAL_EPOCHS:-"1 2 3"}
RPN=${RPN:-}
LR=${LR:-}
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
VPY=${VPY:-$here/.venv/bin/python}
ALL=l1,corner-l1,laplace,corner-laplace
TWO=corner-l1,corner-laplace
# condition:seed:losses of each process
PROCS=("exact:1:$ALL" "noisy:1:$ALL" "exact:2:$TWO" "noisy:2:$TWO")

need_cu() { [ -x "$CU" ] || { echo "noise_ablation: no cu binary at $CU (make build, or set CU)" >&2; exit 2; }; }

case "${1:-}" in
data)
    need_cu
    mkdir -p "$ROOT"
    # The same scans twice (the seed decides them); only the labels differ.
    "$CU" synth -q --frames "$FRAMES" --seed 13 --val-fraction 0 --label-noise none --out "$ROOT/exact" --overwrite
    "$CU" synth -q --frames "$FRAMES" --seed 13 --val-fraction 0 --label-noise kitti --out "$ROOT/noisy" --overwrite
    "$CU" synth -q --frames "$VAL" --seed 2027 --val-fraction 1 --out "$ROOT/val" --overwrite
    head -n 150 "$ROOT/val/ImageSets/val.txt" >"$ROOT/val/ImageSets/val150.txt"
    ;;
train)
    if [ -z "$INIT" ] || [ -z "$RPN" ]; then
        lite=$("$here/models/scripts/removed_bundle.sh" lite)
        INIT=${INIT:-$lite/torch}
        RPN=${RPN:-$lite/torch}
    fi
    mkdir -p "$ROOT/runs"
    for p in "${PROCS[@]}"; do
        IFS=: read -r cond seed losses <<<"$p"
        out="$ROOT/runs/$cond-s$seed"
        mkdir -p "$out"
        (cd "$here/models" && OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 setsid nohup nice -n 19 \
            "$VPY" -m cumodels.train --data "$ROOT/$cond" --config lite --loss "$losses" --stage rcnn \
            --rpn "$RPN" --init "$INIT" --out "$out" --epochs "$EPOCHS" --max-frames "$TRAIN_FRAMES" --seed "$seed" --threads 1 --workers 1 ${LR:+--lr "$LR"} \
            --log-every 10 --ckpt-every 50 --resume --save-epochs --no-val \
            >>"$out/train.out" 2>&1 &)
        echo "started $cond seed $seed ($losses): $out (log $out/train.out)"
    done
    ;;
status)
    for p in "${PROCS[@]}"; do
        IFS=: read -r cond seed losses <<<"$p"
        out="$ROOT/runs/$cond-s$seed"
        first=${losses%%,*}
        log="$out/$first/log.jsonl"
        [ -f "$log" ] || log="$out/log.jsonl"
        echo "$cond-s$seed: $(tail -n 1 "$log" 2>/dev/null || echo 'no log yet')"
    done
    ;;
curve)
    # Each (run, epoch) not evaluated yet, the last epoch first, JOBS (default 2) at a time.
    need_cu
    eval_one() { # run dir, epoch
        local run=$1 e=$2 d="$1/e$2"
        mkdir -p "$d"
        for f in config.json meta.json rpn.pt; do ln -sf "../$f" "$d/$f"; done
        ln -sf "../epochs/rcnn-e$e.pt" "$d/rcnn.pt"
        (cd "$here/models" && OMP_NUM_THREADS=1 nice -n 10 "$VPY" -m cumodels.export "$d" --out "$d/bundle") >/dev/null
        nice -n 10 "$CU" eval --data "$ROOT/val" --split "$VAL_SPLIT" --model "$d/bundle" --det-cache "$d/val-cu" \
            --classes Car --json "$d/eval.json.part" --quiet >"$d/eval.txt" 2>"$d/eval.err"
        mv "$d/eval.json.part" "$d/eval.json"
        echo "${run#"$ROOT/runs/"} epoch $e: $d/eval.txt" >&2
    }
    export -f eval_one
    export here VPY CU ROOT VAL_SPLIT
    for e in $(printf '%s\n' $EVAL_EPOCHS | sort -rn); do
        for p in "${PROCS[@]}"; do
            IFS=: read -r cond seed losses <<<"$p"
            for loss in ${losses//,/ }; do
                run="$ROOT/runs/$cond-s$seed/$loss"
                w="$run/epochs/rcnn-e$e.pt"
                [ -f "$w" ] || continue
                [ -f "$run/e$e/eval.json" ] && [ "$run/e$e/eval.json" -nt "$w" ] && continue
                echo "$run $e"
            done
        done
    done | xargs -r -P "${JOBS:-2}" -n 2 bash -c 'eval_one "$0" "$1"'
    ;;
baseline)
    # The initial weights (the shipped models/lite) on the same val frames: epoch 0 of every run.
    need_cu
    lite=$("$here/models/scripts/removed_bundle.sh" lite)
    "$CU" eval --data "$ROOT/val" --split "$VAL_SPLIT" --det-cache "$ROOT/init-val-cu" --model "$lite" \
        --classes Car --json "$ROOT/init-eval.json" --quiet
    ;;
table)
    "$VPY" - "$ROOT" "$EVAL_EPOCHS" "${PROCS[@]}" <<'PY'
import json, statistics, sys
from pathlib import Path
root, epochs, procs = Path(sys.argv[1]), [int(e) for e in sys.argv[2].split()], sys.argv[3:]
def ap(cond, seed, loss, e):
    p = root / "runs" / f"{cond}-s{seed}" / loss / f"e{e}" / "eval.json"
    if not p.exists():
        return None
    return json.loads(p.read_text())["ap"]["Car"]["3d"]["R40"][1]
rows = []
for p in procs:
    cond, seed, losses = p.split(":")
    for loss in losses.split(","):
        rows.append((cond, int(seed), loss))
init = root / "init-eval.json"
init_ap = json.loads(init.read_text())["ap"]["Car"]["3d"]["R40"][1] if init.exists() else None
print("Car 3D R40 moderate on the val set, per saved epoch; epoch 0 = the initial weights")
print("(models/lite, `noise_ablation.sh baseline`); - : not there yet\n")
print("| labels | seed | stage-2 loss | epoch 0 | " + " | ".join(f"epoch {e}" for e in epochs) + " |")
print("| --- | --- | --- | --- | " + " | ".join("---" for _ in epochs) + " |")
for cond, seed, loss in sorted(rows):
    cells = [init_ap] + [ap(cond, seed, loss, e) for e in epochs]
    print(f"| {cond} | {seed} | {loss} | " + " | ".join("-" if c is None else f"{c:.2f}" for c in cells) + " |")
last = epochs[-1]
print(f"\nAt epoch {last}, mean over seeds (spread = max - min):\n")
print("| stage-2 loss | exact labels | noisy labels | noisy - exact |")
print("| --- | --- | --- | --- |")
for loss in ["l1", "corner-l1", "laplace", "corner-laplace"]:
    cols = []
    for cond in ("exact", "noisy"):
        v = [a for s in (1, 2) if (a := ap(cond, s, loss, last)) is not None]
        cols.append(v)
    def fmt(v):
        if not v:
            return "-"
        m = statistics.mean(v)
        return f"{m:.2f}" + (f" (spread {max(v) - min(v):.2f}, {len(v)} seeds)" if len(v) > 1 else " (1 seed)")
    diff = f"{statistics.mean(cols[1]) - statistics.mean(cols[0]):+.2f}" if cols[0] and cols[1] else "-"
    print(f"| {loss} | {fmt(cols[0])} | {fmt(cols[1])} | {diff} |")
PY
    ;;
*)
    sed -n '2,20p' "$0" >&2
    exit 2
    ;;
esac
