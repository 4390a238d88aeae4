# models/: the PyTorch side of cu (training, index-op reference, ONNX export).
# Included from the main Makefile.  Everything lives in the project-local virtual
# environment .venv at the repository root (ignored by git).
#
#   make venv          create .venv and install models/ (editable) with its test deps
#   make test-models   run the Python test suite (a few minutes on 2 cores)
#   make testvectors   regenerate models/testdata/index_ops.json (committed)
#   make random-lite   re-export the untrained bundle models/random-lite/ (committed)
PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python

.PHONY: venv test-models testvectors random-lite

# The stamp is rebuilt when pyproject.toml changes.
$(VENV)/.installed: models/pyproject.toml
	@test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --quiet --upgrade pip
	$(VPY) -m pip install --quiet -e 'models[dev]'
	@touch $@

venv: $(VENV)/.installed

test-models: venv
	OMP_NUM_THREADS=2 $(VPY) -m pytest models/tests -q

testvectors: venv
	$(VPY) -m cumodels.testvectors --out models/testdata/index_ops.json

random-lite: venv
	OMP_NUM_THREADS=2 $(VPY) -m cumodels.export --random --config lite --seed 0 --out models/random-lite
