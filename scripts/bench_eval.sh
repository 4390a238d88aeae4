#!/usr/bin/env bash
# Bench `cu eval` on a KITTI-val-sized generated split (3769 frames, ~27k GT, ~27k detections),
# optionally against the official KITTI C++ devkit on the same data.
#
# Usage (from anywhere):
#   scripts/bench_eval.sh
#   CU=/path/to/cu KITTI_DEVKIT=/path/to/evaluate_object scripts/bench_eval.sh
#
# Environment:
#   CU            cu binary (default: <repo>/target/release/cu; build it with `cargo build --release`)
#   KITTI_DEVKIT  optional: an evaluate_object binary you built yourself from the official
#                 devkit_object cpp/evaluate_object.cpp (this script never fetches or builds it).
#                 The official program evaluates frames 000000 .. N_TESTIMAGES-1 and reads
#                     ./data/object/label_2/NNNNNN.txt      (ground truth)
#                     ./results/<name>/data/NNNNNN.txt      (detections, every file must exist)
#                 relative to its working directory.  The script satisfies that with a scratch
#                 directory of symlinks to the generated split and runs `$KITTI_DEVKIT bench` there.
#                 N_TESTIMAGES must equal FRAMES: in the official source edit
#                     const int32_t N_TESTIMAGES = 7518;   ->   ... = 3769;
#                 before compiling (g++ -O3 -DNDEBUG -o evaluate_object evaluate_object.cpp, needs
#                 libboost-dev).  A build patched to read the count from $KITTI_N_TESTIMAGES and to
#                 skip gnuplot when $KITTI_NO_PLOT is set works too; both variables are exported.
#                 An unpatched build calls gnuplot/ps2pdf/pdfcrop after each curve; when those are
#                 not installed the calls just fail, costing a few ms each.
#   FRAMES        number of frames to generate (default 3769, the KITTI val split size)
#   SEED          generator seed (default 3769)
#   RUNS          timed runs of cu eval (default 5); the devkit is timed DEVKIT_RUNS times (default 1)
#   KEEP=1        keep the scratch directory (its path is printed)
#
# Output lines:
#   cu eval: 0.31 s (median of 5)
#   devkit: 18.2 s
#   speed-up: 58x
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/.." && pwd)"
gen="$repo/crates/cu-eval/tests/data/gen_eval_fixture.py"
CU="${CU:-$repo/target/release/cu}"
FRAMES="${FRAMES:-3769}"
SEED="${SEED:-3769}"
RUNS="${RUNS:-5}"
DEVKIT_RUNS="${DEVKIT_RUNS:-1}"

if [[ ! -x "$CU" ]]; then
    echo "error: cu binary not found at $CU (set CU=... or run: cargo build --release)" >&2
    exit 1
fi

tmp="$(mktemp -d "${TMPDIR:-/tmp}/cu-bench-eval.XXXXXX")"
cleanup() { if [[ "${KEEP:-0}" == 1 ]]; then echo "kept: $tmp"; else rm -rf "$tmp"; fi; }
trap cleanup EXIT

data="$tmp/kitti"
echo "generating $FRAMES frames (seed $SEED) into $data ..."
python3 "$gen" --out "$data" --frames "$FRAMES" --seed "$SEED"
echo "  $(cat "$data"/training/label_2/*.txt | wc -l) GT lines, $(cat "$data"/pred/*.txt | wc -l) detection lines"

now() { date +%s.%N; }
median() { sort -g | awk '{a[NR]=$1} END {if (NR%2) print a[(NR+1)/2]; else print (a[NR/2]+a[NR/2+1])/2}'; }

cu_cmd=("$CU" eval --data "$data" --split val --pred "$data/pred" --json "$tmp/out.json")
echo "cu command: ${cu_cmd[*]}"
"${cu_cmd[@]}" >/dev/null  # warm-up (page cache) and a check that it runs at all

if command -v hyperfine >/dev/null 2>&1; then
    printf -v quoted '%q ' "${cu_cmd[@]}"
    hyperfine --runs "$RUNS" --warmup 0 --export-json "$tmp/hf.json" "$quoted >/dev/null" >&2
    cu_s="$(python3 -c 'import json,sys; print("%.3f" % json.load(open(sys.argv[1]))["results"][0]["median"])' "$tmp/hf.json")"
else
    : >"$tmp/times"
    for ((i = 0; i < RUNS; i++)); do
        t0="$(now)"
        "${cu_cmd[@]}" >/dev/null
        t1="$(now)"
        awk -v a="$t0" -v b="$t1" 'BEGIN {printf "%.4f\n", b - a}' >>"$tmp/times"
    done
    cu_s="$(median <"$tmp/times")"
    cu_s="$(awk -v x="$cu_s" 'BEGIN {printf "%.3f", x}')"
fi
echo "cu eval: $cu_s s (median of $RUNS)"

if [[ -n "${KITTI_DEVKIT:-}" ]]; then
    devkit="$(readlink -f "$KITTI_DEVKIT")"
    [[ -x "$devkit" ]] || { echo "error: KITTI_DEVKIT=$KITTI_DEVKIT is not executable" >&2; exit 1; }
    work="$tmp/devkit"
    mkdir -p "$work/data/object" "$work/results/bench"
    ln -s "$data/training/label_2" "$work/data/object/label_2"
    ln -s "$data/pred" "$work/results/bench/data"
    : >"$tmp/dtimes"
    for ((i = 0; i < DEVKIT_RUNS; i++)); do
        rm -rf "$work/results/bench/plot" "$work"/results/bench/stats_*.txt
        t0="$(now)"
        (cd "$work" && KITTI_N_TESTIMAGES="$FRAMES" KITTI_NO_PLOT=1 "$devkit" bench) >"$tmp/devkit.log" 2>&1 || true
        t1="$(now)"
        if grep -q -e "ERROR" -e "error occured" "$tmp/devkit.log" || [[ ! -e "$work/results/bench/plot/car_detection.txt" ]]; then
            echo "error: the devkit failed (is N_TESTIMAGES = $FRAMES in the build?); its output:" >&2
            tail -n 20 "$tmp/devkit.log" >&2
            exit 1
        fi
        awk -v a="$t0" -v b="$t1" 'BEGIN {printf "%.4f\n", b - a}' >>"$tmp/dtimes"
    done
    dk_s="$(median <"$tmp/dtimes")"
    dk_s="$(awk -v x="$dk_s" 'BEGIN {printf "%.1f", x}')"
    if [[ "$DEVKIT_RUNS" == 1 ]]; then echo "devkit: $dk_s s"; else echo "devkit: $dk_s s (median of $DEVKIT_RUNS)"; fi
    awk -v d="$dk_s" -v c="$cu_s" 'BEGIN { if (c > 0) printf "speed-up: %.0fx\n", d / c; else print "speed-up: n/a" }'
fi
