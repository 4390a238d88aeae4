#!/usr/bin/env bash
# Feature unification between `make demo` and `make test`: every crate of cu's release build
# (`cargo build --release -p cu-cli`) must have the features it gets in the workspace build with
# dev-dependencies (`cargo test --release --workspace`), or `make test` compiles it, and all that
# depends on it, a second time. crates/cu-cli/Cargo.toml lists the features to add; this prints
# what differs and fails until the list is complete. A failing `cargo tree` fails the check.
set -euo pipefail
cd "$(dirname "$0")/.."
demo=$(mktemp)
test=$(mktemp)
trap 'rm -f "$demo" "$test"' EXIT
cargo tree -q --locked -p cu-cli -e normal,build -f '{p}|{f}' --prefix none >"$demo" ||
  { echo "feature check: cargo tree -p cu-cli failed"; exit 1; }
cargo tree -q --locked --workspace -e normal,build,dev -f '{p}|{f}' --prefix none >"$test" ||
  { echo "feature check: cargo tree --workspace failed"; exit 1; }
python3 - "$demo" "$test" <<'PY'
import sys

def feats(path):
    out = {}
    for line in open(path):
        pkg, _, f = line.strip().replace(" (*)", "").replace(" (proc-macro)", "").partition("|")
        if pkg:
            out.setdefault(pkg, set()).update(x for x in f.split(",") if x)
    return out

demo, test = feats(sys.argv[1]), feats(sys.argv[2])
if not demo or not test:
    sys.exit("feature check: cargo tree printed nothing")
bad = {p: sorted(test[p] - demo[p]) for p in sorted(demo) if p in test and test[p] - demo[p]}
if bad:
    print("feature check: these crates of make demo's build get more features in make test's, which")
    print("then builds them again (add the features to crates/cu-cli/Cargo.toml's unification list):")
    for p, f in bad.items():
        print(f"  {p}: {', '.join(f)}")
    sys.exit(1)
print(f"feature check: ok ({len(demo)} crates of make demo's build, the same features in make test's)")
PY
