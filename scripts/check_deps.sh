#!/usr/bin/env bash
# Enforces the dependency direction of ARCHITECTURE.md: cu-core depends on no crate of the
# workspace and on neither ort, clap nor rerun; only cu-args (the flags) and cu-cli may depend
# on clap; cu-args depends on no crate of the workspace but the two whose types its flags
# parse into (cu-core, cu-sim); only cu-infer may depend on ort; cu-eval depends on neither
# plotters nor rerun (rendering is cu-explain's); cu-cli is thin: it depends directly on
# neither rayon, ort, plotters nor rerun (its loops, runtime and rendering live in the
# libraries). A failing `cargo tree` fails the check (it never passes unseen;
# scripts/test_scripts.sh runs it with a broken cargo).
set -euo pipefail
cd "$(dirname "$0")/.."
fail=0
err=$(mktemp)
trap 'rm -f "$err"' EXIT
check() { # crate, forbidden-regex, why[, extra cargo tree flags]
  local deps bad
  if ! deps=$(cargo tree -q --locked -p "$1" -e normal --prefix none --no-dedupe ${4:-} 2>"$err"); then
    echo "dependency check: \`cargo tree -p $1\` failed:"
    sed 's/^/  /' "$err"
    fail=1
    return
  fi
  if [ -z "$deps" ]; then
    echo "dependency check: \`cargo tree -p $1\` printed nothing"
    fail=1
    return
  fi
  bad=$(printf '%s\n' "$deps" | awk '{print $1}' | sort -u | grep -E "^($2)$" || true)
  if [ -n "$bad" ]; then
    echo "dependency check: $1 must not depend on: $(echo $bad) ($3)"
    fail=1
  fi
}
check cu-core 'cu-sim|cu-infer|cu-eval|cu-cli|ort|clap|rerun' "cu-core is the base of the workspace"
check cu-infer 'cu-sim|cu-eval|cu-cli|clap|rerun' "cu-infer is a library: no CLI, no viewer"
for c in cu-sim cu-eval cu-explain; do
  check "$c" 'cu-cli|cu-infer|clap|ort' "library crates take no CLI or runtime"
done
check cu-eval 'plotters|rerun' "rendering belongs to cu-explain"
check cu-args 'cu-infer|cu-eval|cu-explain|cu-cli|ort|rerun' "cu-args is declarations: the flags and their help text, no behaviour"
check cu-cli 'rayon|ort|plotters|rerun' "cu-cli is argument parsing and printing; loops, runtime and rendering are the libraries'" "--depth 1"
if [ $fail -ne 0 ]; then exit 1; fi
echo "dependency check: ok"
