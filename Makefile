# drivelab: the verbs users type. `make help` lists them.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
# CPU build by default (it lies on this machine's disk); GPU users: make setup TORCH="torch==2.13.0 --index-url ..."
TORCH ?= torch==2.13.0
SCALE ?= small
SWEEP ?= example
CKPT ?=
AGENT ?= checkpoint
ARGS ?=
PLUGINS := $(wildcard plugins/*/pyproject.toml)

.PHONY: help setup test test-slow test-all lint format train train-only collect evaluate plugins sweep bench clean clean-logs

help: ## list the targets
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  %-12s %s\n", $$1, $$2}'

setup: ## create .venv: torch (TORCH=...), drivelab and every plugins/* in editable mode, dev tools
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade pip
	$(PY) -m pip install $(TORCH)
	$(PY) -m pip install -e ".[dev]" $(foreach p,$(PLUGINS),-e $(dir $(p)))
	$(PY) -m drivelab.plugins

test: ## the default test suite (fast; no `slow` tests)
	$(PY) -m pytest

test-slow: ## only the slow tests (pip-installs a throw-away plugin, full sweeps)
	$(PY) -m pytest -m slow

test-all: ## every test
	$(PY) -m pytest -m "slow or not slow"

lint: ## ruff
	$(VENV)/bin/ruff check src plugins tests bench docs

format: ## ruff format + fixes
	$(VENV)/bin/ruff check --fix src plugins tests bench docs
	$(VENV)/bin/ruff format src plugins tests bench docs

train: ## the main job: collect expert data if absent, train, evaluate closed-loop (SCALE=, ARGS=)
	$(PY) -m drivelab.pipeline scale=$(SCALE) $(ARGS)

train-only: ## training alone on the data that exists (python -m drivelab.train)
	$(PY) -m drivelab.train scale=$(SCALE) $(ARGS)

collect: ## expert demonstrations into data/expert-$(SCALE) (resumes; ARGS="workers=N ...")
	$(PY) -m drivelab.collect scale=$(SCALE) $(ARGS)

evaluate: ## closed-loop suite: make evaluate CKPT=path/to.ckpt (or AGENT=expert|oracle|constant_velocity)
	$(PY) -m drivelab.evaluate agent=$(if $(CKPT),checkpoint,$(AGENT)) $(if $(CKPT),ckpt=$(CKPT),) scale=$(SCALE) $(ARGS)

plugins: ## table of installed plugins (group, name, distribution, version, doc)
	$(PY) -m drivelab.plugins

sweep: ## a multirun from sweeps/ in parallel jobs (SWEEP=example SCALE=... ARGS=...)
	$(PY) -m drivelab.train --config-dir sweeps --config-name $(SWEEP) scale=$(SCALE) $(ARGS)

bench: ## benchmarks in bench/: model + data medians, collection/eval throughput, agent cost
	$(PY) -m bench
	$(PY) -m bench.closed_loop

clean-logs: ## remove outputs/ (Hydra run and sweep folders, checkpoints, wandb)
	rm -rf outputs multirun

clean: clean-logs ## also remove the venv and build files
	rm -rf $(VENV) build dist src/*.egg-info plugins/*/src/*.egg-info .pytest_cache .ruff_cache
