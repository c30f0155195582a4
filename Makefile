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
.PHONY: help setup test lint format typecheck smoke reproduce reproduce-poly reproduce-paper reproduce-plant reproduce-grades tune-grades stress bench robustness clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F':.*## ' '{printf "  %-10s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	# torch first, as the CPU wheel on this disk; a bare `torch` would pull a multi-GB CUDA build.
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e '.[dev,distributed,live]'
	@touch $(STAMP)

setup: $(STAMP)  ## create .venv: torch==2.13.0 (CPU), then hoflon with its dev, distributed and live extras

lint: setup  ## ruff lint + format check + the architecture's import contracts (pyproject.toml)
	$(VENV)/bin/ruff check $(LINT_PATHS)
	$(VENV)/bin/ruff format --check $(LINT_PATHS)
	$(VENV)/bin/lint-imports --no-cache

format: setup  ## apply ruff's fixes and formatting
	$(VENV)/bin/ruff check --fix $(LINT_PATHS)
	$(VENV)/bin/ruff format $(LINT_PATHS)

typecheck: setup  ## mypy on the package
	$(VENV)/bin/mypy hoflon_cli

test: setup lint  ## lint, then the test suite
	$(PY) -m pytest

# The pipeline for one plant: $(1) plant, $(2) store, $(3) runs, $(4) episodes, $(5) extra training flags,
# $(6) jobs, $(7) non-empty: also the oracle that ignores the plant's safety limits.
define pipeline
	$(HOFLON) --store $(2) generate-data --plant $(1) --runs $(3) --seed 0 --jobs $(6)
	$(HOFLON) --store $(2) train-critic --plant $(1) --seed 0 $(5)
	$(HOFLON) --store $(2) train-aae --plant $(1) --seed 0 $(5)
	$(HOFLON) --store $(2) train-iql --plant $(1) --seed 0 $(5)
	$(HOFLON) --store $(2) control --plant $(1) --policy pi --episodes $(4) --seed 0 --jobs $(6)
	$(HOFLON) --store $(2) control --plant $(1) --policy iql --episodes $(4) --seed 0 --jobs $(6)
	$(HOFLON) --store $(2) control --plant $(1) --policy hoflon --episodes $(4) --seed 0 --jobs $(6) $(5)
	$(HOFLON) --store $(2) control --plant $(1) --policy oracle --episodes $(4) --seed 0 --jobs $(6) $(5)
	$(if $(7),$(HOFLON) --store $(2) control --plant $(1) --policy oracle-unconstrained --episodes $(4) --seed 0 --jobs $(6) $(5))
	$(HOFLON) --store $(2) report --plant $(1)
endef

smoke: setup  ## the whole pipeline at toy scale in a throw-away store (used by CI)
	rm -rf $(SMOKE_STORE)
	$(call pipeline,poly,$(SMOKE_STORE),6,2,--profile small,1)
	$(call pipeline,paper,$(SMOKE_STORE),6,2,--profile small,1)
	$(HOFLON) --store $(SMOKE_STORE) store verify

reproduce: setup  ## both plants at the paper's scale (100 runs, 100 episodes), side by side, ending with both reports
	@start=$$(date +%s); \
	$(MAKE) --no-print-directory -j2 --output-sync=target reproduce-poly reproduce-paper && \
	echo "make reproduce: done in $$(( $$(date +%s) - start )) s" >&2 && \
	$(HOFLON) --store $(STORE) store list --kind report

# One plant's pipeline; the two plants are independent and run side by side (their training steps
# use one core each). `make reproduce-plant PLANT=poly` runs one alone.
reproduce-poly reproduce-paper: reproduce-%: setup
	$(call pipeline,$*,$(STORE),100,100,,2,unconstrained)

reproduce-plant: setup
	$(call pipeline,$(PLANT),$(STORE),100,100,,2,unconstrained)

# The grade study (docs/method.md §3.6, §5.5): 10 logged runs of each of 34 paper-machine grade
# changes (8 of the 42 held out by the seed) train one critic, AAE and IQL policy relative to
# the target, for every change, and HOFLON's weights chosen by `make tune-grades` (--profile
# grades: hoflon_cli/configs/paper.toml); then 20 evaluation episodes of every change for HOFLON, IQL and the PI and 3 for
# the oracle (its spread is small and an episode costs ≈ 10 s). Beside it, the A -> D
# specialist: 100 A -> D runs, its critic and AAE, 20 episodes. Models train two at a time.
GRADE_EPISODES ?= 20
GRADE_ORACLE_EPISODES ?= 3
GRADE_TRIALS ?= 16
reproduce-grades: setup  ## the grade study: one controller for all 42 paper-machine grade changes (8 never logged)
	@start=$$(date +%s); set -e; H="$(HOFLON) --store $(STORE)"; \
	$$H generate-data --plant paper --transitions all --runs-per-transition 10 --hold-out 8 --seed 0 --jobs 2 --tag grades; \
	$$H generate-data --plant paper --runs 100 --seed 0 --jobs 2 --tag grades-specialist; \
	( $$H train-aae --plant paper --dataset grades --seed 0 --profile grades && \
	  $$H train-aae --plant paper --dataset grades-specialist --seed 0 ) & aae=$$!; \
	$$H train-critic --plant paper --dataset grades --seed 0 --profile grades; \
	$$H train-iql --plant paper --dataset grades --seed 0 --profile grades; \
	$$H train-critic --plant paper --dataset grades-specialist --seed 0; \
	wait $$aae; \
	$$H control --plant paper --artifact grades --transitions all --policy hoflon --profile grades --episodes $(GRADE_EPISODES) --seed 0 --jobs 2; \
	for policy in iql pi; do \
	  $$H control --plant paper --artifact grades --transitions all --policy $$policy --episodes $(GRADE_EPISODES) --seed 0 --jobs 2; \
	done; \
	$$H control --plant paper --artifact grades --transitions all --policy oracle --episodes $(GRADE_ORACLE_EPISODES) --seed 0 --jobs 2; \
	$$H control --plant paper --artifact grades-specialist --policy hoflon --episodes $(GRADE_EPISODES) --seed 0 --jobs 2; \
	$$H report --plant paper; \
	echo "make reproduce-grades: done in $$(( $$(date +%s) - start )) s" >&2

tune-grades: setup  ## after `make reproduce-grades`: redo the choice of its HOFLON weights (≈ 20 min)
	$(HOFLON) --store $(STORE) tune --plant paper --artifact grades --transitions logged --space hoflon_cli/configs/tune/paper-grades.toml --episodes 1 --trials $(GRADE_TRIALS) --seed 0 --jobs 2 --write-config grades-tuned.toml

stress: setup  ## after `make reproduce`: every strategy on drifted, faulty plants (medium, hard), then the reports
	$(PY) benchmarks/bench_stress.py --store $(STORE) --plants paper --levels medium hard --supervised
	$(PY) benchmarks/bench_stress.py --store $(STORE) --plants poly --levels medium hard --supervised --oracle-episodes 10
	$(HOFLON) --store $(STORE) report --plant paper
	$(HOFLON) --store $(STORE) report --plant poly

bench: setup  ## run every benchmark in benchmarks/ (each prints JSON; the data-scaling sweep alone takes ≈ 35 min)
	@set -e; for b in benchmarks/bench_*.py; do echo "== $$b" >&2; $(PY) $$b; done

robustness: setup  ## every command against every bad input, through the console script (≈ 6 min)
	$(PY) benchmarks/robustness_matrix.py --jobs 2

clean:  ## remove the virtualenv, caches and the smoke store (never the artifact store)
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache $(SMOKE_STORE) build dist *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
