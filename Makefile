# frustal: `make demo` runs the main job end to end, `make test` runs the tests.
SHELL := /bin/bash
.SHELLFLAGS := -eo pipefail -c
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.frustal-installed
DEMO ?= out/demo
export OMP_NUM_THREADS ?= 2

.PHONY: setup demo test test-slow lint format bench clean

setup: $(STAMP)

# torch==2.13.0 first (the CPU build), then the project with a range it satisfies and the dev extra; the ray
# extra where it installs (the Ray executor's tests skip without it).
$(STAMP): pyproject.toml
	@bash .ci/ensure-libusb.sh
	@bash .ci/ensure-chromium.sh
	@test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q torch==2.13.0 2>&1 | sed "/^WARNING: Location/d"
	$(BIN)/python -m pip install -q -e '.[dev]' 2>&1 | sed "/^WARNING: Location/d"
	@$(BIN)/python -m pip install -q -e '.[ray]' 2>&1 | sed "/^WARNING: Location/d" || \
	  echo "frustal set-up: Ray did not install (pip install '.[ray]'); the Ray executor's tests will skip"
	$(BIN)/python -c "import torch, cv2, open3d, trimesh, numpy; print('frustal set-up ok: torch', torch.__version__, '| cv2', cv2.__version__, '| open3d', open3d.__version__)"
	@touch $(STAMP)

demo: setup
	$(BIN)/python -m frustal.demo --out $(DEMO)

test: setup
	$(BIN)/python -m pytest

test-slow: setup
	$(BIN)/python -m pytest -m slow

# the type check: mypy on the packages and with the settings of pyproject.toml's [tool.mypy]
lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m mypy

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

# onnxruntime and baal are the benchmarks' baselines only (the `bench` extra).
bench: setup
	$(BIN)/python -m pip install -q -e '.[bench]' 2>&1 | sed "/^WARNING: Location/d"
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache
