# The two commands a new user runs (see README.md):
#   make demo   set up and run cu on the embedded default data
#   make test   set up and pass every test, formatting, lint and dependency check
#
# Builds go to a target directory outside the clone so CI runs can reuse them.
CARGO_TARGET_DIR ?= $(HOME)/.cache/cu/target
export CARGO_TARGET_DIR
CU := $(CARGO_TARGET_DIR)/release/cu
DEMO := demo-out
# The real KITTI sample with velodyne scans, beside the clone (a fresh clone has none). The
# tests that need it are #[ignore]d with reason "needs ../shared/kitti-sample" and named
# shared_sample_*; `make test` runs them when the sample is there, and says how many it skipped
# when it is not. CU_REQUIRE_SHARED=1 (set by .ci/run) makes a missing sample an error.
CU_KITTI_SAMPLE ?= $(abspath ../shared/kitti-sample)
export CU_KITTI_SAMPLE
SHARED_TESTS := shared_sample_
# What `cargo test` covers in `make test-rust` (e.g. CARGO_TEST="-p cu-core" to try one crate).
CARGO_TEST ?= --workspace
# The tests build in the release profile: they reuse every dependency `make demo`'s release
# build compiled (or leave them for it), instead of compiling the same crates again
# unoptimised. TEST_PROFILE= (empty) runs them unoptimised, with debug assertions.
TEST_PROFILE ?= --release

.PHONY: all setup build test test-rust test-scripts shared-check lint demo bench-eval bench-iou clean-demo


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
	cargo clippy $(TEST_PROFILE) --workspace --all-targets --locked -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc $(TEST_PROFILE) --workspace --no-deps --locked
	scripts/check_deps.sh
	scripts/check_features.sh

test: shared-check lint test-scripts test-models test-py test-rust

shared-check:
	@if [ "$(CU_REQUIRE_SHARED)" = 1 ] && [ ! -d "$(CU_KITTI_SAMPLE)/training/velodyne" ]; then \
	    echo "make test: CU_REQUIRE_SHARED=1 but the KITTI sample is missing: $(CU_KITTI_SAMPLE)"; exit 2; fi

# The shell scripts' own tests (seconds): check_deps.sh, venv.sh, the order of `make demo`.
test-scripts:
	scripts/test_scripts.sh

test-rust: setup shared-check
	cargo build $(TEST_PROFILE) --locked -p cu-cli
	cargo test $(TEST_PROFILE) $(CARGO_TEST) --locked
	@if [ -d "$(CU_KITTI_SAMPLE)/training/velodyne" ]; then \
	    echo "== the tests that need $(CU_KITTI_SAMPLE)"; \
	    cargo test $(TEST_PROFILE) $(CARGO_TEST) --locked -- --ignored $(SHARED_TESTS); \
	else \
	    n=$$(cargo test $(TEST_PROFILE) $(CARGO_TEST) --locked -q -- --list --ignored 2>/dev/null | grep -c '$(SHARED_TESTS).*: test$$'); \
	    echo "make test: SKIPPED $$n tests that need $(CU_KITTI_SAMPLE) (not there; CU_REQUIRE_SHARED=1 makes that an error)"; \
	fi

# The venv step comes first (GNU make builds prerequisites left to right): a Python that
# cannot make a virtual environment is reported before the long release build.
demo: venv-runtime build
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
