# hoflon — reproduction, tests and benchmarks. `make help` lists the targets.
# Targets that need the environment create it themselves: on a fresh clone `make test` alone works.

PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
HOFLON := $(VENV)/bin/hoflon
STAMP  := $(VENV)/.hoflon-installed
STORE  ?= artifacts
SMOKE_STORE ?= .smoke-store
LINT_PATHS := hoflon_cli tests benchmarks examples

.DEFAULT_GOAL := help
.PHONY: help setup test lint format typecheck smoke reproduce bench clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first, as the CPU wheel on this disk; a bare `torch` would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

setup: $(STAMP)  ## create .venv: torch==2.13.0 (CPU), then hoflon with its dev extra

lint: setup  ## ruff lint + format check
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)

format: setup  ## apply ruff's fixes and formatting
	$(VENV)/bin/ruff check --fix $(LINT_PATHS)
	$(VENV)/bin/ruff format $(LINT_PATHS)

typecheck: setup  ## mypy on the package
	$(VENV)/bin/mypy hoflon_cli

test: setup lint  ## lint, then the test suite
	$(PY) -m pytest

smoke: setup  ## the whole pipeline at toy scale (used by CI)
	@echo "make smoke: the end-to-end pipeline is not available in this version yet (see the open issues)" >&2; exit 2

reproduce: setup  ## both plants at the paper's scale, ending with both reports
	@echo "make reproduce: the end-to-end pipeline is not available in this version yet (see the open issues)" >&2; exit 2

bench: setup  ## run every benchmark in benchmarks/ (each prints JSON)
	@set -e; for b in benchmarks/bench_*.py; do echo "== $$b" >&2; $(PY) $$b; done

clean:  ## remove the virtualenv, caches and the smoke store (never the artifact store)
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache $(SMOKE_STORE) build dist *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
