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
	@echo 'make test    build, lint, every test but the soak: 3 workers, then the serial ones (CI)'
	@echo 'make test-fast  the pure tests: no ROS graph, nothing slow (a quick loop)'
	@echo 'make soak    the long runs (marker slow: the ten-minute load test; CI)'
	@echo 'make bench   the benchmarks: writes BENCHMARKS.md and bench-out/benchmarks.json'
	@echo 'make clean   remove build/, install/, log/ (keeps .venv)'

build:
	@tools/bootstrap.sh

# Then the import contracts of .importlinter: the layers cli -> nodes -> ingest -> calibration,
# calibration a leaf, no cycles.
lint: build
	@$(ENV) python -m flake8 $(LINT_PATHS) && echo 'lint: flake8 + pep257 clean'
	@$(ENV) lint-imports --no-cache --no-logo .importlinter

# Every test but the serial and slow ones on three workers (test files whole, --dist loadfile,
# so that a module's or a class's fixture runs once; the ROS-graph files, collected first, get
# the workers first), then the serial ones alone: the load tests' rates and latency bounds and
# the stretches timed in wall seconds do not hold beside another session on two cores
# (measured: 3 of 60 service calls of the 1 kHz test over 100 ms with -n 2). Three workers on
# two cores, because the sessions wait on sim time and start-up: two kept 1.5 cores busy
# (661 s), three 1.9 (539 s), and every test passed with both (17 Dec 2026).
test: lint
	@$(ENV) python -m pytest -m 'not serial and not slow' -n 3 --dist loadfile $(NONE_SELECTED_OK)
	@$(ENV) python -m pytest -m 'serial and not slow' $(NONE_SELECTED_OK)

test-fast: build
	@$(ENV) python -m pytest -m 'not ros and not slow' $(NONE_SELECTED_OK)

# The ten-minute load tests first, alone in a fresh pytest process as in every soak run that
# passed, then the default-length sessions.
soak: build
	@$(ENV) python -m pytest -m 'slow and serial' $(NONE_SELECTED_OK)
	@$(ENV) python -m pytest -m 'slow and not serial' $(NONE_SELECTED_OK)

bench: build
	@$(ENV) python test/bench/run_benchmarks.py

clean:
	rm -rf build install log .bootstrap-build-stamp
