# UnderwaterVLA. `make demo` and `make test` work on a fresh clone: they create .venv first, and
# `make test` also installs the Debian packages the tests use (see system-deps).
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_ARGS ?=
# Debian packages the tests use, as command:package pairs (a package is missing when its command is).
SYSTEM_DEPS ?= prometheus:prometheus promtool:prometheus docker-compose:docker-compose openssl:openssl \
	systemd-analyze:systemd ffmpeg:ffmpeg setpriv:util-linux ip:iproute2
APT_GET ?= apt-get

.PHONY: setup system-deps test test-loaded test-all test-slow test-faults test-fuzz lint demo bench bench-success clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	$(PY) -m services.sim.compiled || echo "make: the compiled physics step did not build; the reference path runs"
	$(PY) -m services.mpc.codegen || echo "make: the MPC's generated solver did not build; the CasADi plugin runs"
	$(PY) -m services.camera.render || echo "make: the renderer's kernels did not build; its numpy path runs"
	@touch $(STAMP)

setup: $(STAMP)

# Installs the missing SYSTEM_DEPS when it can (root with apt-get: `apt-get update` first, then only
# what is missing, so a second run costs nothing). Where it cannot, it stops before any test starts
# and prints the one command that installs them. python3-venv joins the list while .venv is not made
# and the interpreter has no ensurepip (Debian ships it apart).
system-deps:
	@missing=""; \
	for dep in $(SYSTEM_DEPS); do \
	  cmd=$${dep%%:*}; pkg=$${dep#*:}; \
	  command -v "$$cmd" >/dev/null 2>&1 || case " $$missing " in *" $$pkg "*) ;; *) missing="$$missing $$pkg";; esac; \
	done; \
	if [ ! -x $(PY) ] && ! $(PYTHON) -c 'import ensurepip' 2>/dev/null; then missing="$$missing python3-venv"; fi; \
	missing=$${missing# }; \
	[ -z "$$missing" ] && exit 0; \
	if [ "$$(id -u)" = 0 ] && command -v $(APT_GET) >/dev/null 2>&1; then \
	  echo "make: installing the Debian packages the tests use: $$missing"; \
	  export DEBIAN_FRONTEND=noninteractive; \
	  $(APT_GET) update -qq && $(APT_GET) install -y -qq --no-install-recommends $$missing >/dev/null || exit 1; \
	  for dep in $(SYSTEM_DEPS); do \
	    command -v "$${dep%%:*}" >/dev/null 2>&1 || { echo "make: $${dep#*:} is installed but $${dep%%:*} is not on PATH" >&2; exit 1; }; \
	  done; \
	else \
	  sudo=""; [ "$$(id -u)" = 0 ] || sudo="sudo "; \
	  echo "make: the tests need Debian packages that are not installed: $$missing" >&2; \
	  echo "make: install them, then run make test again:" >&2; \
	  echo "    $${sudo}apt-get update && $${sudo}apt-get install -y --no-install-recommends $$missing" >&2; \
	  exit 1; \
	fi

# The CI suite: unit, contract, integration (real router and processes), closed loop. The slowest
# 15 tests are listed at the end so that drift shows.
test: system-deps $(STAMP)
	$(PY) -m pytest -q -m "not slow" --durations=15 $(PYTEST_ARGS)

# `make test` three times in a row with 4 CPU-bound processes beside it (RUNS=, BUSY= to change).
test-loaded: system-deps $(STAMP)
	MAKE="$(MAKE)" bash tools/loaded_test.sh

# Longer suites (fault injection, long fuzzing, full benchmark parity) on top of `make test`.
test-slow: system-deps $(STAMP)
	$(PY) -m pytest -q -m slow $(PYTEST_ARGS)

# Fault injection on real missions: every fault of `uvla faults` (the quick ones are in `make test`).
test-faults: $(STAMP)
	$(PY) -m pytest -q tests/faults $(PYTEST_ARGS)

# Fuzzing at length (20x the examples of the CI budget).
test-fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=long UVLA_FUZZ_EXAMPLES=2000 $(PY) -m pytest -q tests/faults/test_fuzz_services.py tests/foundation/test_contracts.py $(PYTEST_ARGS)

test-all: system-deps $(STAMP)
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check shared services tests bench tools deploy docker
	$(VENV)/bin/ruff format --check shared services tests bench tools deploy docker
	$(VENV)/bin/mypy shared services
	$(VENV)/bin/vulture shared services tests bench tools --min-confidence 80
	$(PY) -m tools.service_readme --check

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
