# DTTD platform. `make help` lists the targets. The first target that needs Python creates
# .venv and installs the project into it, so a fresh clone needs no separate install step.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-stamp
ARGS   ?=

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "Installing the project into $(VENV) (first run only; a few minutes)..."
	$(PY) -m pip install --quiet --upgrade pip 2>&1 | grep -v "^WARNING: Location" || true
	$(PY) -m pip install --quiet torch==2.13.0 2>&1 | grep -v "^WARNING: Location" || true
	$(PY) -m pip install --quiet -e '.[dev]' 2>&1 | grep -v "^WARNING: Location" || true
	$(PY) -c "import dttd, torch, lightning, hydra" || { echo "install failed"; exit 1; }
	@touch $@

.PHONY: help
help: ## List the targets
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  \033[36m%-14s\033[0m %s\n", $$1, $$2}'

.PHONY: install
install: $(STAMP) ## Create .venv and install the project (done automatically by the other targets)

.PHONY: train
train: $(STAMP) ## Main job: generate synthetic data if missing, train the default variant on CPU, evaluate it (ARGS="..." for Hydra overrides)
	$(PY) src/train.py $(ARGS)

.PHONY: test
test: $(STAMP) ## The house rules (ruff, format, mypy), then the default test suite (slow tests excluded)
	$(MAKE) --no-print-directory lint typecheck
	$(PY) -m pytest $(ARGS)

.PHONY: test-slow
test-slow: $(STAMP) ## Run only the slow tests
	$(PY) -m pytest -m slow $(ARGS)

.PHONY: lint
lint: $(STAMP) ## ruff check and format check, the import layers (import-linter, [tool.importlinter])
	$(PY) -m ruff check src tests benchmarks notebooks tools
	$(PY) -m ruff format --check src tests benchmarks notebooks tools
	$(VENV)/bin/lint-imports

.PHONY: typecheck
typecheck: $(STAMP) ## mypy over src/ (basic mode, [tool.mypy] in pyproject.toml): zero errors
	$(PY) -m mypy

.PHONY: format
format: $(STAMP) ## Apply ruff fixes and formatting
	$(PY) -m ruff check --fix src tests benchmarks notebooks tools
	$(PY) -m ruff format src tests benchmarks notebooks tools

SCALE ?= cpu
.PHONY: ablation
ablation: $(STAMP) ## Run every sweep in sweeps/ (SCALE=cpu: 66 jobs, 3 seeds, 2 at a time; SCALE=smoke: one seed, a quick look; `python -m dttd.reports estimate` says how long; SCALE=paper: GPU, add ARGS="-o data.root=... --launcher slurm_gpu"), reusing finished jobs, then write reports/$(SCALE)/
	$(PY) -m dttd.reports run --scale $(SCALE) $(ARGS)

.PHONY: ablation-tables
ablation-tables: $(STAMP) ## Rebuild reports/$(SCALE)/ (tables, claims, figures) and the snapshot docs/results/$(SCALE)/ from existing sweep outputs without running anything
	$(PY) -m dttd.reports tables --scale $(SCALE) $(ARGS)
	$(PY) -m dttd.reports snapshot --scale $(SCALE) $(ARGS)

.PHONY: bench
bench: $(STAMP) ## Run every benchmark in benchmarks/ and print one table
	$(PY) benchmarks/run_all.py $(ARGS)

.PHONY: clean
clean: ## Remove caches and build artefacts (keeps .venv, data and outputs)
	rm -rf .pytest_cache .ruff_cache src/*.egg-info build dist
	find . -name __pycache__ -type d -prune -exec rm -rf {} +

.PHONY: distclean
distclean: clean ## Also remove .venv, generated data and outputs
	rm -rf $(VENV) data outputs multirun
