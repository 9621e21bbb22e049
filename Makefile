# UnderwaterVLA. `make demo` and `make test` work on a fresh clone: they create .venv first.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=

.PHONY: setup test test-all test-slow test-faults test-fuzz lint demo bench bench-success clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $(STAMP)

setup: $(STAMP)

# The CI suite: unit, contract, integration (real router and processes), closed loop.
test: $(STAMP)
	$(PY) -m pytest -q -m "not slow" $(PYTEST_ARGS)

# Longer suites (fault injection, long fuzzing, full benchmark parity) on top of `make test`.
test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow $(PYTEST_ARGS)

# Fault injection on real missions: every fault of `uvla faults` (the quick ones are in `make test`).
test-faults: $(STAMP)
	$(PY) -m pytest -q tests/faults $(PYTEST_ARGS)

# Fuzzing at length (20x the examples of the CI budget).
test-fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=long UVLA_FUZZ_EXAMPLES=2000 $(PY) -m pytest -q tests/faults/test_fuzz_services.py tests/foundation/test_contracts.py $(PYTEST_ARGS)

test-all: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check shared services tests bench
	$(VENV)/bin/mypy shared

demo: $(STAMP)
	$(VENV)/bin/uvla demo

bench: $(STAMP)
	$(PY) -m bench.run

# The short success table: >= 10 generated layouts a cell over every family x {0.5, 5, 10, 18} NTU x
# {DBM, perception oracle, map oracle}, SBM at 0.5/10 NTU, enhancement off at 5/10 NTU (about 1900
# episodes, about 3 hours on 2 cores: too long for `make bench`, which runs a one-layout smoke of it).
# Resumable: run it again to finish an interrupted table.
bench-success: $(STAMP)
	$(VENV)/bin/uvla bench success --episodes 10 --workers 2 --out bench/success_short

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache out reports
