# The two commands a new user runs (see README.md):
#   make demo   set up and run cu on the embedded default data
#   make test   set up and pass every test, formatting, lint and dependency check
#
# Builds go to a target directory outside the clone so CI runs can reuse them.
CARGO_TARGET_DIR ?= $(HOME)/.cache/cu/target
export CARGO_TARGET_DIR
CU := $(CARGO_TARGET_DIR)/release/cu
DEMO := demo-out

.PHONY: all setup build test lint demo bench-eval bench-iou clean-demo


all: build

setup:
	@command -v cargo >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs), then rerun"; exit 2; }
	@# rust-toolchain.toml pins 1.95.0. Where rustup lacks that name but its stable toolchain
	@# is 1.95.0, link it (no download); otherwise let rustup install it on first use.
	@if ! rustup toolchain list | grep -q '^1.95.0'; then \
	    if rustc +stable --version 2>/dev/null | grep -q '^rustc 1.95.0'; then \
	        rustup toolchain link 1.95.0 "$$(rustc +stable --print sysroot)"; \
	    else rustup toolchain install 1.95.0 --profile minimal -c rustfmt -c clippy; fi; \
	fi
	@cargo fmt --version >/dev/null 2>&1 && cargo clippy --version >/dev/null 2>&1 || rustup component add rustfmt clippy

build: setup
	cargo build --release --locked -p cu-cli

lint: setup
	cargo fmt --all --check
	cargo clippy --workspace --all-targets --locked -- -D warnings
	scripts/check_deps.sh

test: lint test-models test-py
	cargo build --locked -p cu-cli
	cargo test --workspace --locked

demo: build
	@rm -rf $(DEMO) && mkdir -p $(DEMO)
	@echo "== cu synth: 40 synthetic KITTI-layout frames (the embedded default data)"
	$(CU) synth --out $(DEMO)/synth --frames 40 --seed 1
	@echo "== cu check: every file of the synthetic val split parses"
	$(CU) check --data $(DEMO)/synth --split val
	@echo "== cu eval: detect the val split with the embedded model, then KITTI AP"
	$(CU) eval --data $(DEMO)/synth --split val --det-cache $(DEMO)/detections \
	    --classes Car --json $(DEMO)/eval.json
	@echo "== cu explain: the uncertainty analysis of those detections"
	$(CU) explain --data $(DEMO)/synth --split val --det $(DEMO)/detections \
	    --out $(DEMO)/explain --rrd $(DEMO)/explain/demo.rrd
	@echo "demo: wrote $(DEMO)/detections (KITTI results + JSON sidecars), $(DEMO)/eval.json,"
	@echo "      $(DEMO)/explain/summary.md (figures beside it) and $(DEMO)/explain/demo.rrd (rerun)"

# Speed of `cu eval` on a KITTI-val-sized split; set KITTI_DEVKIT to compare with the devkit.
bench-eval: build
	CU=$(CU) scripts/bench_eval.sh

bench-iou: setup
	cargo bench -p cu-core --bench iou

clean-demo:
	rm -rf $(DEMO)

# models/ (the PyTorch side): venv, test-models, testvectors, random-lite.
include mk/models.mk
# crates/cu-py (the cu_kitti Python package): wheel, test-py, bench-py.
include mk/py.mk
