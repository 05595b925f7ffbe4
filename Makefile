# Quickstart: `make demo` (the main job on the embedded simulator) and `make test` (lint + the test suite).
# Both create .venv and install everything the first time.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
PLUGINS := $(sort $(dir $(wildcard plugins/*/pyproject.toml)))
STAMP := $(VENV)/.installed
PYTEST_WORKERS ?= 2

.PHONY: demo test lint typecheck install gl-check bench clean

$(STAMP): pyproject.toml $(wildcard plugins/*/pyproject.toml)
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.14.1 torchvision==0.29.1
	$(PY) -m pip install -q -e '.[dev,highway,cluster,onnx,openvino]' $(foreach p,$(PLUGINS),-e $(p))
	touch $@

install: $(STAMP)

gl-check: $(STAMP)
	$(PY) -m mvfm.envs.procroom.gl

lint: $(STAMP)
	$(VENV)/bin/ruff check mvfm plugins tests pretrain

typecheck: $(STAMP)
	$(VENV)/bin/mypy

test: $(STAMP) gl-check lint typecheck
	$(VENV)/bin/pytest -n $(PYTEST_WORKERS) --dist loadfile -q tests $(wildcard plugins/*/tests)

demo: $(STAMP) gl-check
	$(VENV)/bin/mvfm demo --out outputs/demo

bench: $(STAMP) gl-check
	$(VENV)/bin/mvfm bench sim --out outputs/bench

clean:
	rm -rf outputs runs .pytest_cache .ruff_cache .mypy_cache
