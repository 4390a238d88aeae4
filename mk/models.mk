# models/: the PyTorch side of cu (training, index-op reference, ONNX export).
# Included from the main Makefile.  Everything lives in the project-local virtual
# environment .venv at the repository root (ignored by git).
#
#   make venv          create .venv and install models/ (editable) with its test deps
#   make venv-runtime  create .venv and install only ONNX Runtime (what `make demo` needs)
#   make test-models   run the Python test suite (models/README.md gives its time)
#   make testvectors   regenerate models/testdata/index_ops.json (committed)
#   make random-lite   re-export the untrained test bundle of cu-infer
#                      (crates/cu-infer/tests/data/random-lite/, committed; unfused graphs,
#                      the training modules as they are, so the parity test covers both kinds)
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python

# The ONNX Runtime that cu-infer loads, as models/pyproject.toml pins it.
ORT_VERSION := $(shell sed -n 's/^ *"onnxruntime==\([^"]*\)".*/\1/p' models/pyproject.toml)

.PHONY: venv venv-runtime test-models testvectors random-lite

# Each stamp is rebuilt when pyproject.toml changes. scripts/venv.sh creates the environment
# (or says which package the system lacks for it).
$(VENV)/.installed: models/pyproject.toml
	@PYTHON=$(PYTHON) scripts/venv.sh $(VENV)
	@ls -d $(VENV)/lib/python*/site-packages/torch >/dev/null 2>&1 || \
	  scripts/need_space.sh $(VENV) 8000 "installing models[dev] (torch and its nvidia packages)"
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e 'models[dev]'
	@touch $@

# `make demo` needs only libonnxruntime.so (the onnxruntime wheel and its dependencies, about
# 40 MB), not torch; its own stamp, so that a later `make venv` still installs models[dev].
$(VENV)/.runtime-installed: models/pyproject.toml
	@test -n "$(ORT_VERSION)" || { echo "no onnxruntime==VERSION in models/pyproject.toml"; exit 2; }
	@PYTHON=$(PYTHON) scripts/venv.sh $(VENV)
	$(VPY) -m pip install --quiet onnxruntime==$(ORT_VERSION)
	@touch $@

venv: $(VENV)/.installed

venv-runtime: $(VENV)/.runtime-installed

test-models: venv
	OMP_NUM_THREADS=2 $(VPY) -m pytest models/tests -q

testvectors: venv
	$(VPY) -m cumodels.testvectors --out models/testdata/index_ops.json

random-lite: venv
	OMP_NUM_THREADS=2 $(VPY) -m cumodels.export --random --no-fuse --config lite --seed 0 --out crates/cu-infer/tests/data/random-lite
