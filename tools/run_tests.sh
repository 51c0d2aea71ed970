#!/usr/bin/env bash
# `make test` after the lint: every test but the soak (marker slow), in two groups.
#   1. Every test but the serial ones on three workers. Test files go whole to a worker
#      (--dist loadfile), so a module's or a class's session runs once; in collection order
#      (--no-loadscope-reorder), which puts the longest files first (conftest.py's
#      LONGEST_FIRST): in xdist's own order, by number of tests, the three-sensor load test
#      came last and one worker ran 50 s after the others had finished. Three workers on two
#      cores, because the sessions also wait on sim time and start-up; with four, a
#      `magcal calibrate` missed its topic's discovery (17 Dec 2026).
#   2. The serial ones (the 1 kHz load test's latency bound, a stretch timed in wall seconds):
#      beside the first group at real-time priority (round robin, chrt -r), where this user
#      may set it (root, or CAP_SYS_NICE), so that no other test's process delays theirs; and
#      where it may not, alone after the first group. At normal priority even the pure tests
#      in one nice-19 process beside them once pushed a 1 kHz service call to 168 ms, over
#      its bound of 100 ms; at real-time priority beside the whole first group its calls took
#      a median 1.5-1.9 ms, at most 7.3 ms, and every reading was counted (17 Dec 2026).
#      Measured side by side, alternating, on this 2-core machine: `make test` 294-306 s this
#      way (three runs), 341-397 s with the serial ones after (two runs). `make soak` runs its
#      ten-minute runs alone at normal priority, as a user's machine would.
# Both groups run even if one failed; the exit status is 1 if either failed.
# pytest's exit status 5 ("no test selected") is not a failure.
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

#: The round-robin priority of the serial tests (1..99; well below the kernel's own threads).
RT_PRIORITY=20
FIRST=(python -m pytest -m 'not serial and not slow and not linter' -n 3 --dist loadfile --no-loadscope-reorder)
SERIAL=(python -m pytest -m 'serial and not slow and not linter')

# The four-host netns test builds its hosts with iproute2's `ip`, as root: where this user is
# root and `ip` is absent, install it (Debian and Ubuntu); without it, as root, that test fails.
if [[ $(id -u) -eq 0 ]] && ! command -v ip > /dev/null && command -v apt-get > /dev/null; then
  echo 'run_tests: installing iproute2 for the netns test (apt-get)'
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iproute2 \
    || echo 'run_tests: iproute2 did not install: the netns test will fail' >&2
fi

status=0
note() {
  local rc=$1
  [[ $rc -eq 0 || $rc -eq 5 ]] || status=1
}

if chrt -r "$RT_PRIORITY" true 2> /dev/null; then
  log=$(mktemp -t magcal-serial-tests.XXXXXX)
  chrt -r "$RT_PRIORITY" "${SERIAL[@]}" > "$log" 2>&1 &
  serial=$!
  # A background job of a script ignores SIGINT: stop it with the script.
  trap 'kill "$serial" 2> /dev/null' EXIT
  "${FIRST[@]}"
  note $?
  wait "$serial"
  note $?
  trap - EXIT
  echo "--- the serial tests, run beside the above at real-time priority (chrt -r $RT_PRIORITY):"
  cat "$log"
  rm -f "$log"
else
  echo 'run_tests: no real-time priority for this user: the serial tests run after the others'
  "${FIRST[@]}"
  note $?
  "${SERIAL[@]}"
  note $?
fi
exit $status
