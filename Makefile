# modarm_jax: every target installs what it needs into .venv (Python 3.11).
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-core
EXTRAS_STAMP := $(VENV)/.installed-bench
PYTEST_ARGS ?=
# test processes (pytest-xdist; one file per process at a time, so module fixtures compile once)
TEST_WORKERS ?= 2
XDIST := -n $(TEST_WORKERS) --dist loadfile
GRID ?= experiments/sweeps/paper.toml
SWEEP_ARGS ?=

.PHONY: demo test test-all test-perf lint format bench sweep install clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml constraints.txt | $(PY)
	$(PY) -m pip install --quiet -c constraints.txt -e ".[test,lint,plot,ray]"
	touch $@

$(EXTRAS_STAMP): $(STAMP)
	$(PY) -m pip install --quiet -c constraints.txt -e ".[test,lint,plot,bench]"
	touch $@

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/modarm library
	$(VENV)/bin/modarm search experiments/tasks/demo_tasks.json --method ddqn --budget 500 --seed 0 \
		--pictures --out out/demo
	$(VENV)/bin/modarm check out/demo/design.json experiments/tasks/demo_tasks.json \
		--json out/demo/check.json

test: $(STAMP)
	$(PY) -m pytest $(XDIST) $(PYTEST_ARGS)

test-all: $(STAMP)
	$(PY) -m pytest $(XDIST) --runslow --runperf $(PYTEST_ARGS)

test-perf: $(STAMP)
	$(PY) -m pytest --runperf -m perf $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check modarm_jax tests experiments library
	$(VENV)/bin/ruff format --check modarm_jax tests experiments library
	$(VENV)/bin/mypy

format: $(STAMP)
	$(VENV)/bin/ruff format modarm_jax tests experiments library
	$(VENV)/bin/ruff check --fix modarm_jax tests experiments library

bench: $(EXTRAS_STAMP)
	$(PY) experiments/bench_ik.py
	$(PY) experiments/bench_pybullet.py
	$(PY) experiments/bench_train.py

# hyperparameter sweep: make sweep [GRID=experiments/sweeps/tiny.toml] [SWEEP_ARGS="--backend ray"]
sweep: $(STAMP)
	$(VENV)/bin/modarm sweep $(GRID) $(SWEEP_ARGS)

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache .mypy_cache
