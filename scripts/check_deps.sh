#!/usr/bin/env bash
# Enforces the dependency direction of ARCHITECTURE.md: cu-core depends on no crate of the
# workspace and on neither ort, clap nor rerun; only cu-cli may depend on clap; only
# cu-infer may depend on ort; cu-eval depends on neither plotters nor rerun (rendering is
# cu-explain's).
set -euo pipefail
cd "$(dirname "$0")/.."
fail=0
tree() { cargo tree -q -p "$1" -e normal --prefix none --no-dedupe 2>/dev/null | awk '{print $1}' | sort -u; }
check() { # crate, forbidden-regex, why
  local bad
  bad=$(tree "$1" | grep -E "^($2)$" || true)
  if [ -n "$bad" ]; then
    echo "dependency check: $1 must not depend on: $(echo $bad) ($3)"; fail=1
  fi
}
check cu-core 'cu-sim|cu-infer|cu-eval|cu-cli|ort|clap|rerun' "cu-core is the base of the workspace"
for c in cu-sim cu-eval cu-explain; do
  if cargo metadata --no-deps --format-version 1 | grep -q "\"name\":\"$c\""; then
    check "$c" 'cu-cli|cu-infer|clap|ort' "library crates take no CLI or runtime"
  fi
done
check cu-eval 'plotters|rerun' "rendering belongs to cu-explain"
if [ $fail -ne 0 ]; then exit 1; fi
echo "dependency check: ok"
