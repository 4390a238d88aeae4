#!/usr/bin/env bash
# The cold start of the README's first-run table: `make demo`, then `make test`, in a fresh
# clone of this checkout's HEAD, with CARGO_HOME, CARGO_TARGET_DIR and XDG_CACHE_HOME empty and
# no pip cache (only the Rust toolchain, from rustup, is reused), timed. With the shared data
# beside this checkout (../shared), the clone gets it too and `make test` runs with
# CU_REQUIRE_SHARED=1.
#
#   scripts/cold_start.sh WORKDIR      # WORKDIR must not exist; about 12 GB, 25 min on 2 cores
#
# Prints each command's exit status and wall time, and the disk of the build, the venv and
# CARGO_HOME; the logs are WORKDIR/demo.log and WORKDIR/test.log.
set -uo pipefail
if [ $# -ne 1 ]; then
  echo "usage: scripts/cold_start.sh WORKDIR (a directory that does not exist yet)" >&2
  exit 2
fi
work=$1
if [ -e "$work" ]; then
  echo "cold_start.sh: $work exists: name a new directory" >&2
  exit 2
fi
repo=$(cd "$(dirname "$0")/.." && pwd)
mkdir -p "$work"/{cargo-home,target,xdg} && work=$(cd "$work" && pwd)
git clone -q "$repo" "$work/cu" || exit 2
shared=no
if [ -d "$repo/../shared" ]; then
  ln -s "$(cd "$repo/../shared" && pwd)" "$work/shared"
  shared=yes
fi
cd "$work/cu" || exit 2
export CARGO_HOME=$work/cargo-home CARGO_TARGET_DIR=$work/target XDG_CACHE_HOME=$work/xdg
export PIP_NO_CACHE_DIR=1 RUSTUP_HOME=${RUSTUP_HOME:-$HOME/.rustup}
export PATH=$HOME/.cargo/bin:$PATH  # the rustup proxies (CARGO_HOME is the empty one)
echo "cold start of $(git rev-parse --short HEAD) in $work (../shared: $shared)"
s=$(date +%s); make demo >"$work/demo.log" 2>&1; rc=$?; e=$(date +%s)
echo "make demo: exit $rc, $((e - s)) s; $(grep -o 'Finished `release` profile.* in .*' "$work/demo.log" | head -1)"
req=0; [ $shared = yes ] && req=1
s=$(date +%s); CU_REQUIRE_SHARED=$req make test >"$work/test.log" 2>&1; rc2=$?; e=$(date +%s)
echo "make test: exit $rc2, $((e - s)) s"
du -sh "$work/target" "$work/cu/.venv" "$work/cargo-home"
[ $rc -eq 0 ] && [ $rc2 -eq 0 ]
