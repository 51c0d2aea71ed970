# The workspace's commands. `make test` is what CI runs (.ci/run).
SHELL := /bin/bash
.SHELLFLAGS := -euo pipefail -c
ENV := set +u; . tools/env.sh; set -u;
LINT_PATHS := src test tools

.PHONY: build lint test bench clean help

help:
	@echo 'make build   bootstrap .venv and colcon build (only what changed)'
	@echo 'make lint    flake8 at 99 columns with pep257 docstrings, as ament does'
	@echo 'make test    build, lint, then every test of the workspace (what CI runs)'
	@echo 'make bench   the benchmarks: writes BENCHMARKS.md and bench-out/benchmarks.json'
	@echo 'make clean   remove build/, install/, log/ (keeps .venv)'

build:
	@tools/bootstrap.sh

lint: build
	@$(ENV) python -m flake8 $(LINT_PATHS) && echo 'lint: flake8 + pep257 clean'

test: lint
	@$(ENV) python -m pytest

bench: build
	@$(ENV) python test/bench/run_benchmarks.py

clean:
	rm -rf build install log .bootstrap-build-stamp
