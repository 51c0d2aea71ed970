#!/usr/bin/env bash
# `make test` after the lint: every test but the soak (marker slow), in two phases that keep
# both cores of a small machine busy.
#   1. The ROS-graph tests (marker ros) but the serial ones, on three workers. Test files go
#      whole to a worker (--dist loadfile), so a module's or a class's session runs once.
#      Three workers on two cores, because the sessions also wait on sim time and start-up.
#   2. The serial ones (the load tests' rates and latency bounds, the stretches timed in wall
#      seconds) at normal priority, and beside them, at the lowest priority (nice 19), the pure
#      tests (no ROS graph), on one process: they take the CPU the serial ones leave idle, and
#      a nice-19 process yields at once to the node that wakes up. One process, not two: with
#      one beside it the 1 kHz load test's service answered within 23 ms (p99; 27 ms at most),
#      with two 221 ms, over its bound of 100 ms (17 Dec 2026).
# Every phase runs even if one before it failed; the exit status is 1 if any failed.
# pytest's exit status 5 ("no test selected") is not a failure.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

status=0
note() {
  local rc=$1
  [[ $rc -eq 0 || $rc -eq 5 ]] || status=1
}

python -m pytest -m 'ros and not serial and not slow' -n 3 --dist loadfile
note $?

log=$(mktemp "${TMPDIR:-/tmp}/magcal-pure-tests.XXXXXX")
nice -n 19 python -m pytest -m 'not ros and not slow' > "$log" 2>&1 &
pure=$!
trap 'kill "$pure" 2> /dev/null; rm -f "$log"' EXIT
python -m pytest -m 'serial and not slow'
note $?
wait "$pure"
rc=$?
echo '--- the pure tests (beside the serial ones, at nice 19):'
cat "$log"
note $rc
exit $status
