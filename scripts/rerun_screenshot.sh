#!/usr/bin/env bash
# A screenshot of the `cu explain` recording as a user opens it, in the real rerun viewer
# (not part of `make test`: it needs the network once, Xvfb and Mesa's software Vulkan driver).
#
#   scripts/rerun_screenshot.sh [OUT.png]
#
# 1. installs rerun-sdk==0.36.3 (the SDK version cu logs with) from PyPI into a throwaway venv,
#    $HOME/.cache/cu/rerun-venv (RERUN_VENV overrides), unless it is there already;
# 2. runs `cu explain` (CU, default $CARGO_TARGET_DIR/release/cu; detecting first with the
#    embedded model, or reading DET, a directory of `cu detect` sidecars, when set) on the
#    first FRAMES (default 6) frames of the real val split of DATA
#    (default ../shared/kitti-sample, which has image_2), writing $WORK/demo.rrd;
# 3. opens it with `rerun FILE --screenshot-to OUT --window-size 1600x1000` under xvfb-run
#    (default OUT: $WORK/shot.png; WORK defaults to a fresh directory under /tmp);
# 4. with SMALL=FILE.jpg, also writes a 1200x750 JPEG copy (quality 80, about 110 kB) with
#    the venv's Pillow (docs/results/rerun_explain.jpg was made so).
#
# Needs: apt-get install xvfb xauth mesa-vulkan-drivers (Debian), python3 -m venv, and ONNX
# Runtime for cu detect (.venv, see the README). Look at the PNG: the 3D scene should fill most
# of the window. Exit 2 on a missing tool, 1 if no screenshot was written.
set -euo pipefail
cd "$(dirname "$0")/.."
RERUN_VERSION=0.36.3
VENV=${RERUN_VENV:-$HOME/.cache/cu/rerun-venv}
CU=${CU:-${CARGO_TARGET_DIR:-$HOME/.cache/cu/target}/release/cu}
DATA=${DATA:-../shared/kitti-sample}
# The viewer opens on the last frame: with the default 6 that is 000008 of the real sample,
# 6 cars, all detected.
FRAMES=${FRAMES:-6}
WORK=${WORK:-$(mktemp -d /tmp/cu-rerun-shot.XXXXXX)}
OUT=${1:-$WORK/shot.png}

need() { command -v "$1" >/dev/null || { echo "rerun_screenshot: $1 not found ($2)" >&2; exit 2; }; }
need xvfb-run "apt-get install xvfb xauth mesa-vulkan-drivers"
need python3 "install Python 3 with venv"
[ -x "$CU" ] || { echo "rerun_screenshot: no cu at $CU (make build, or set CU)" >&2; exit 2; }
[ -f "$DATA/ImageSets/val.txt" ] || { echo "rerun_screenshot: no $DATA/ImageSets/val.txt" >&2; exit 2; }

if ! "$VENV/bin/rerun" --version 2>/dev/null | grep -q " $RERUN_VERSION "; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q "rerun-sdk==$RERUN_VERSION"
fi
"$VENV/bin/rerun" analytics disable >/dev/null 2>&1 || true

mkdir -p "$WORK"
head -n "$FRAMES" "$DATA/ImageSets/val.txt" > "$WORK/split.txt"
if [ -n "${DET:-}" ]; then det=(--det "$DET"); else det=(--det-cache "$WORK/det"); fi
"$CU" explain -q --data "$DATA" --split "$WORK/split.txt" "${det[@]}" \
  --out "$WORK/explain" --rrd "$WORK/demo.rrd"

rm -f "$OUT"
# The viewer may exit non-zero after saving the screenshot (0.36.3 panics on shutdown under
# Xvfb: "Failed to take store hub"); the PNG is what counts.
XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-$WORK} WGPU_BACKEND=vulkan timeout 600 \
  xvfb-run -a -s "-screen 0 1600x1000x24" \
  "$VENV/bin/rerun" "$WORK/demo.rrd" --screenshot-to "$OUT" --window-size 1600x1000 \
  > "$WORK/rerun.log" 2>&1 || true
if [ ! -s "$OUT" ]; then
  echo "rerun_screenshot: no screenshot written; the viewer's log: $WORK/rerun.log" >&2
  tail -n 20 "$WORK/rerun.log" >&2
  exit 1
fi
if [ -n "${SMALL:-}" ]; then
  "$VENV/bin/python" -c 'import sys; from PIL import Image
Image.open(sys.argv[1]).convert("RGB").resize((1200, 750), Image.LANCZOS).save(sys.argv[2], quality=80, optimize=True)' \
    "$OUT" "$SMALL"
  echo "rerun_screenshot: $SMALL (1200x750)"
fi
echo "rerun_screenshot: $OUT (recording $WORK/demo.rrd)"
