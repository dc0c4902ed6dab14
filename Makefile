# The two commands of the README do all set-up on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: dry-run test test-fast test-under-load dry-run-under-load fuzz lint typecheck bench pi-budget clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

dry-run: $(STAMP)
	$(BIN)/pipebotd --dry-run

# Three workers on two cores: the whole-mission tests wait on real time (each uses about a
# third of a core), so a third worker overlaps them. They are collected first, longest first
# (tests/conftest.py), and handed out one test at a time (--maxschedchunk 1): xdist's default
# first hands each worker a run of consecutive tests, which gave one worker all of them.
WORKERS ?= 3
PYTEST_XDIST = -n $(WORKERS) --maxschedchunk 1

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/mypy
	$(BIN)/python -m pytest $(PYTEST_XDIST) -q

# The pure tier: no emulator on a pty or UDP, no daemon (tests marked hil are left out).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m "not hil"

# The whole suite while two CPU-bound processes compete for the cores.
test-under-load: $(STAMP)
	tools/under_load.sh -n 2 $(BIN)/python -m pytest $(PYTEST_XDIST) -q

# N paper dry-runs in a row (make dry-run-under-load N=5) under the same load.
N ?= 5
dry-run-under-load: $(STAMP)
	tools/under_load.sh -n 2 tools/dry_runs.sh $(N)

fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -n 2 -q $(shell grep -l "from hypothesis" tests/*.py)

# lint-imports: the layer contracts in pyproject.toml ([tool.importlinter]).
lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports

typecheck: $(STAMP)
	$(BIN)/mypy

# pi_budget is a sweep of many dry-runs (make pi-budget); _*.py are shared modules.
bench: $(STAMP)
	for b in tools/bench/[!_]*.py; do [ $$b = tools/bench/pi_budget.py ] || $(BIN)/python $$b || exit 1; done

pi-budget: $(STAMP)
	$(BIN)/python tools/bench/pi_budget.py

clean:
	rm -rf $(VENV) build *.egg-info
