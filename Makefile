# The workspace's commands. CI (.ci/run) runs `make test`, then `make soak`.
SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
ENV := set +u; . tools/env.sh; set -u;
LINT_PATHS := src test tools conftest.py
# pytest's exit status 5 is "no test selected": not a failure of a target whose markers
# happen to select none.
NONE_SELECTED_OK := || [[ $$? -eq 5 ]]

.PHONY: build lint test test-fast soak bench clean help

help:
	@echo 'make build   bootstrap .venv and colcon build (only what changed)'
	@echo 'make lint    flake8 at 99 columns with pep257 docstrings, as ament does; import contracts'
	@echo 'make test    build, lint, every test but the soak: 3 workers, the serial ones beside (CI)'
	@echo 'make test-fast  the pure tests: no ROS graph, nothing slow (a quick loop)'
	@echo 'make soak    the long runs (marker slow: the ten-minute load test; CI)'
	@echo 'make bench   the benchmarks: writes BENCHMARKS.md and bench-out/benchmarks.json'
	@echo 'make clean   remove build/, install/, log/ (keeps .venv)'

# The bootstrap byte-compiles src/ when it builds; this compiles what was edited since.
build:
	@tools/bootstrap.sh
	@.venv/bin/python -m compileall -q src/magcal_node/magcal_node src/helmholtz_sim/helmholtz_sim \
	  > /dev/null

# Then the import contracts of .importlinter: the layers cli -> nodes -> ingest -> calibration,
# calibration a leaf, no cycles.
lint: build
	@$(ENV) python -m flake8 $(LINT_PATHS) && echo 'lint: flake8 + pep257 clean'
	@$(ENV) lint-imports --no-cache --no-logo .importlinter

# The tests run with one BLAS thread per process: numpy's OpenBLAS otherwise starts a thread per
# core in each of them and spins it after each call, which on two cores busy with other
# processes doubled the CPU of a Monte Carlo test (17 against 6 CPU-s) and cut the pure tests'
# CPU by a quarter when set (17 Dec 2026). Every test passes both ways. And Python may write
# its caches (PYTHONDONTWRITEBYTECODE, set on this machine, kept every pytest process from
# caching the assertion rewrite of the test modules: 12 CPU-s of collection against 5).
TEST_ENV := $(ENV) export OPENBLAS_NUM_THREADS=1; unset PYTHONDONTWRITEBYTECODE;

# Every test but the serial ones on three workers, and the serial ones beside them at real-time
# priority (after them where this user may not set it)
# (tools/run_tests.sh says why).
test: lint
	@$(TEST_ENV) tools/run_tests.sh

test-fast: build
	@$(TEST_ENV) python -m pytest -m 'not ros and not slow and not linter' $(NONE_SELECTED_OK)

# The ten-minute load tests first, alone in a fresh pytest process as in every soak run that
# passed, then the default-length sessions.
soak: build
	@$(TEST_ENV) python -m pytest -m 'slow and serial' $(NONE_SELECTED_OK)
	@$(TEST_ENV) python -m pytest -m 'slow and not serial' $(NONE_SELECTED_OK)

bench: build
	@$(ENV) python test/bench/run_benchmarks.py

clean:
	rm -rf build install log .bootstrap-build-stamp
