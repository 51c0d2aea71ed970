#!/usr/bin/env bash
# `make test` after the lint: every test but the soak (marker slow), in two phases.
#   1. Every test but the serial ones on three workers. Test files go whole to a worker
#      (--dist loadfile), so a module's or a class's session runs once; in collection order
#      (--no-loadscope-reorder), which puts the longest files first (conftest.py's
#      LONGEST_FIRST): in xdist's own order, by number of tests, the three-sensor load test
#      came last and one worker ran 50 s after the others had finished. Three workers on two
#      cores, because the sessions also wait on sim time and start-up; with four, a
#      `magcal calibrate` missed its topic's discovery (17 Dec 2026).
#   2. The serial ones alone (the load tests' rates and latency bounds, the stretches timed in
#      wall seconds). Not even a nice-19 process beside them: with the pure tests in one such
#      process the 1 kHz load test's service answered within 27 ms in one run, and in the
#      next (a fresh clone) one call took 168 ms, over its bound of 100 ms (17 Dec 2026).
# Both phases run even if the first failed; the exit status is 1 if either failed.
# pytest's exit status 5 ("no test selected") is not a failure.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

status=0
note() {
  local rc=$1
  [[ $rc -eq 0 || $rc -eq 5 ]] || status=1
}

python -m pytest -m 'not serial and not slow' -n 3 --dist loadfile --no-loadscope-reorder
note $?
python -m pytest -m 'serial and not slow'
note $?
exit $status
