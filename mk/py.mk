# crates/cu-py: the Python package `cu_kitti` (cu-eval through PyO3, built by maturin).
# Included from the main Makefile, after mk/models.mk (it uses its .venv).
#
#   make wheel     build the abi3 wheel into .venv/cu-wheels and install it in .venv
#   make test-py   run crates/cu-py/tests (cu_kitti against `cu eval --json` on the fixtures,
#                  cu_kitti.Detector and ray_detect against `cu detect`)
#   make bench-py  cu_kitti vs kitti-object-eval-python on a 3769-frame split (not in `make test`)
MATURIN := $(VENV)/bin/maturin
# The wheel goes into this checkout's venv, not the shared target dir: two checkouts building at
# once must not remove or install each other's wheel. maturin itself stages the library in
# $(CARGO_TARGET_DIR)/maturin, shared too, so its builds take a lock on the target dir (flock,
# util-linux; without flock they run unlocked, as one checkout at a time needs no lock).
WHEEL_DIR := $(VENV)/cu-wheels
MATURIN_LOCK := $(if $(shell command -v flock 2>/dev/null),flock $(CARGO_TARGET_DIR)/.maturin.lock,)

.PHONY: wheel test-py bench-py

# maturin comes from PyPI into the project venv (a build tool only; the wheel needs no network).
$(MATURIN): | venv
	$(VPY) -m pip install --quiet 'maturin>=1.9,<2'

wheel: $(MATURIN)
	rm -f $(WHEEL_DIR)/cu_kitti-*.whl
	mkdir -p $(CARGO_TARGET_DIR)
	$(MATURIN_LOCK) $(MATURIN) build --release --locked --quiet -m crates/cu-py/Cargo.toml --out $(WHEEL_DIR)
	$(VPY) -m pip install --quiet --no-deps --no-index --force-reinstall $(WHEEL_DIR)/cu_kitti-*.whl

# The wheel's dependencies with its extras `ray` and `test` (onnxruntime, ray[data], pytest)
# from PyPI, once per change of pyproject.toml: `make wheel` installs the wheel itself offline
# (--no-deps), and pip then only adds what the venv lacks.
PY_DEPS := $(VENV)/.cu-kitti-deps-installed
$(PY_DEPS): crates/cu-py/pyproject.toml | wheel
	$(VPY) -m pip install --quiet "$$(ls $(WHEEL_DIR)/cu_kitti-*.whl)[ray,test]"
	@touch $@

# models/ validation evaluates with cu_kitti (cumodels.train), so its tests need the wheel.
test-models: wheel

test-py: wheel $(PY_DEPS)
	cargo build $(TEST_PROFILE) --locked -p cu-cli
	CU=$(CARGO_TARGET_DIR)/$(if $(TEST_PROFILE),release,debug)/cu $(VPY) -m pytest crates/cu-py/tests -q -rs

bench-py: wheel
	$(VPY) scripts/bench_cu_kitti.py
