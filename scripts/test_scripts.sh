#!/usr/bin/env bash
# Tests of the shell side of `make` (run by `make test`, a few seconds, no network):
#   - scripts/check_deps.sh fails when `cargo tree` fails, and catches clap in cu-infer;
#   - scripts/check_features.sh fails when `cargo tree` fails, and names a crate that make
#     test's build would compile with more features than make demo's;
#   - scripts/need_space.sh stops an install on a filesystem without the space, and make venv
#     runs it before pip installs models[dev];
#   - scripts/venv.sh names the package to install where `python3 -m venv` cannot work
#     (Debian without python3-venv), and leaves no half-made environment;
#   - `make demo` sets up its venv (ONNX Runtime only) before the release build, and the two
#     venv stamps let `make demo` and `make test` run in either order;
#   - scripts/cold_start.sh refuses a missing or existing WORKDIR before any work.
set -euo pipefail
cd "$(dirname "$0")/.."
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
failures=0
pass() { echo "ok: $1"; }
fail() { echo "FAILED: $1"; failures=$((failures + 1)); }
expect() { # name, command...: the command must succeed
  local name=$1; shift
  if "$@"; then pass "$name"; else fail "$name"; fi
}

# --- check_deps.sh with a cargo whose `tree` fails ---
mkdir -p "$tmp/broken" "$tmp/clap"
cat > "$tmp/broken/cargo" <<'SH'
#!/bin/sh
echo "error: package ID specification \`$4\` did not match any packages" >&2
exit 101
SH
cat > "$tmp/clap/cargo" <<'SH'
#!/bin/sh
case " $* " in
  *" cu-infer "*) printf 'cu-infer v0.1.0\ncu-core v0.1.0\nort v2.0.0-rc.15\nclap v4.6.10\n' ;;
  *) printf 'serde v1.0.230\n' ;;
esac
SH
chmod +x "$tmp/broken/cargo" "$tmp/clap/cargo"
set +e
out=$(PATH="$tmp/broken:$PATH" scripts/check_deps.sh 2>&1); rc=$?
set -e
expect "check_deps.sh fails when cargo tree fails (rc $rc)" test "$rc" -ne 0
expect "check_deps.sh says cargo tree failed and why" \
  grep -q 'cargo tree -p cu-core` failed' <<<"$out"
expect "check_deps.sh shows cargo's error" grep -q 'did not match any packages' <<<"$out"
expect "check_deps.sh does not print ok then" bash -c '! grep -q "dependency check: ok" <<<"$0"' "$out"
set +e
out=$(PATH="$tmp/clap:$PATH" scripts/check_deps.sh 2>&1); rc=$?
set -e
expect "check_deps.sh fails when cu-infer pulls in clap (rc $rc)" test "$rc" -eq 1
expect "check_deps.sh names clap in cu-infer" \
  grep -q 'cu-infer must not depend on: clap' <<<"$out"

# --- check_features.sh with a failing cargo tree, and with a crate whose features differ ---
mkdir -p "$tmp/feat"
cat > "$tmp/feat/cargo" <<'SH'
#!/bin/sh
case " $* " in
  *" --workspace "*) printf 'serde v1.0.230|alloc,default,std\nclap v4.6.10|std (*)\n' ;;
  *) printf 'cu-cli v0.1.0 (/x)|\nserde v1.0.230|default,std\nclap v4.6.10|std\n' ;;
esac
SH
chmod +x "$tmp/feat/cargo"
set +e
out=$(PATH="$tmp/broken:$PATH" scripts/check_features.sh 2>&1); rc=$?
set -e
expect "check_features.sh fails when cargo tree fails (rc $rc)" test "$rc" -ne 0
expect "check_features.sh says cargo tree failed" grep -q 'cargo tree -p cu-cli failed' <<<"$out"
set +e
out=$(PATH="$tmp/feat:$PATH" scripts/check_features.sh 2>&1); rc=$?
set -e
expect "check_features.sh fails on a feature make test adds (rc $rc)" test "$rc" -eq 1
expect "check_features.sh names the crate and the feature" grep -q 'serde v1.0.230: alloc$' <<<"$out"
expect "check_features.sh does not name a crate whose features agree" \
  bash -c '! grep -q "clap" <<<"$0"' "$out"

# --- need_space.sh: a full disk stops the install before it starts ---
set +e
out=$(scripts/need_space.sh "$tmp/not/yet/venv" 999999999 "installing models[dev]" 2>&1); rc=$?
set -e
expect "need_space.sh refuses when the filesystem lacks the space (rc $rc)" test "$rc" -eq 2
expect "need_space.sh names what needs it and both sizes" \
  bash -c 'grep -q "installing models\[dev\] needs about 999999999 MiB free" <<<"$0" && grep -q "has [0-9]* MiB" <<<"$0"' "$out"
expect "need_space.sh passes with the space there" scripts/need_space.sh "$tmp/not/yet/venv" 1 "x"
set +e
scripts/need_space.sh "$tmp" lots "x" 2>/dev/null; rc=$?
set -e
expect "need_space.sh refuses a size that is not a number (rc $rc)" test "$rc" -eq 2
expect "make venv checks the space before pip installs models[dev]" \
  bash -c 'make -n venv VENV="$0/v0" | grep -q "need_space.sh"' "$tmp"

# --- venv.sh with a Python whose venv module is missing (Debian without python3-venv) ---
cat > "$tmp/python3.11" <<'SH'
#!/bin/sh
# What Debian's python3 does without python3-venv: a half-made environment, no pip.
if [ "$1" = -m ] && [ "$2" = venv ]; then
  mkdir -p "$3/bin" && printf '#!/bin/sh\nexit 1\n' > "$3/bin/python" && chmod +x "$3/bin/python"
  echo "home = /usr/bin" > "$3/pyvenv.cfg"
  echo "The virtual environment was not created successfully because ensurepip is not"
  echo "available.  On Debian/Ubuntu systems, you need to install the python3-venv package"
  exit 1
fi
if [ "$1" = -c ]; then echo 3.11; exit 0; fi
exit 1
SH
chmod +x "$tmp/python3.11"
set +e
out=$(PYTHON="$tmp/python3.11" scripts/venv.sh "$tmp/venv" 2>&1); rc=$?
set -e
expect "venv.sh fails without a venv module (rc $rc)" test "$rc" -eq 2
expect "venv.sh names the package to install" grep -q 'apt-get install python3.11-venv' <<<"$out"
expect "venv.sh leaves no half-made environment" test ! -e "$tmp/venv"
# With the venv stamps in place of a real one: make's plan, no network, nothing run.
set +e
out=$(make -n demo VENV="$tmp/venv" PYTHON="$tmp/python3.11" 2>&1); rc=$?
set -e
venv_line=$(grep -n "scripts/venv.sh" <<<"$out" | head -1 | cut -d: -f1 || true)
build_line=$(grep -n "cargo build --release" <<<"$out" | head -1 | cut -d: -f1 || true)
expect "make demo sets up its venv before the release build (lines ${venv_line:-none} < ${build_line:-none})" \
  test -n "$venv_line" -a -n "$build_line" -a "${venv_line:-0}" -lt "${build_line:-0}"
expect "make demo installs onnxruntime, not models[dev]" \
  bash -c 'grep -q "pip install --quiet onnxruntime==" <<<"$0" && ! grep -q "models\[dev\]" <<<"$0"' "$out"
# test, then demo: the full install does not stand in for the demo's stamp...
mkdir -p "$tmp/v1" && touch "$tmp/v1/.installed"
expect "after make test, make demo still checks its runtime" \
  bash -c 'make -n demo VENV="$0" | grep -q "pip install --quiet onnxruntime=="' "$tmp/v1"
# ...and demo, then test: the demo's install does not stand in for models[dev].
mkdir -p "$tmp/v2" && touch "$tmp/v2/.runtime-installed"
expect "after make demo, make test still installs models[dev]" \
  bash -c 'make -n venv VENV="$0" | grep -q "pip install --quiet -e .models\[dev\]."' "$tmp/v2"
expect "after make demo, make demo installs nothing more" \
  bash -c '! make -n venv-runtime VENV="$0" | grep -q "pip install"' "$tmp/v2"

# --- cold_start.sh refuses before any work: no argument, or a directory that exists ---
expect "cold_start.sh without WORKDIR prints its usage and exits 2" \
  bash -c 'out=$(scripts/cold_start.sh 2>&1); [ $? -eq 2 ] && grep -q "usage: scripts/cold_start.sh WORKDIR" <<<"$out"'
mkdir -p "$tmp/cold-exists"
expect "cold_start.sh refuses an existing WORKDIR and leaves it empty" \
  bash -c 'out=$(scripts/cold_start.sh "$0" 2>&1); [ $? -eq 2 ] && grep -q "exists" <<<"$out" && [ -z "$(ls -A "$0")" ]' "$tmp/cold-exists"

if [ "$failures" -ne 0 ]; then
  echo "test_scripts.sh: $failures failed"
  exit 1
fi
echo "test_scripts.sh: all passed"
