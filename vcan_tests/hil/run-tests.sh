#!/bin/sh
# Runs the HIL commands listed in <results>/commands (one shell command a line), each under
# `timeout`, with its output in <results>/test-<n>.log and on stdout. Writes one status line a
# command to <results>/status, the summary line to <results>/summary, and exits non-zero when
# any command failed or timed out, or when there was nothing to run.
# Environment: CLAMPD_HIL_TEST_TIMEOUT (seconds per command, default 900), CLAMPD_HIL_PATH (label
# of the path the tests run on: "native" or "qemu").
# Commands run in CLAMPD_HIL_CWD (the directory scripts/hil.sh was called from: the same path in
# the guest), so relative paths in them work.
# Parallel guests (scripts/hil.sh, UML path): with CLAMPD_HIL_CLAIMS=<dir> set, a command runs only
# if this runner is the first to `mkdir <dir>/<n>` (atomic on the shared host root), so two guests
# take the commands from one list, each the next one not yet taken; the status and summary files
# are then status-<CLAMPD_HIL_GUEST> and summary-<CLAMPD_HIL_GUEST> (the host merges them).
# Usage: run-tests.sh <results-dir>
set -u
results=$1
claims=${CLAMPD_HIL_CLAIMS:-}
suffix=${CLAMPD_HIL_GUEST:+-$CLAMPD_HIL_GUEST}
cd "${CLAMPD_HIL_CWD:-/}" || exit 2
timeout_s=${CLAMPD_HIL_TEST_TIMEOUT:-900}
label=${CLAMPD_HIL_PATH:-unknown}
: > "$results/status$suffix"
passed=0
failed=0
timed_out=0
n=0
ran=0
start_all=$(date +%s)
while IFS= read -r cmd <&3; do
    [ -n "$cmd" ] || continue
    n=$((n + 1))
    if [ -n "$claims" ] && ! mkdir "$claims/$n" 2>/dev/null; then
        continue
    fi
    ran=$((ran + 1))
    log="$results/test-$n.log"
    echo "HIL: [$n] $cmd"
    start=$(date +%s)
    # The command's status goes through a file: a pipeline's status is tee's.
    { timeout --kill-after=10 "$timeout_s" sh -c "$cmd" </dev/null 2>&1; echo "$?" > "$results/rc-$n"; } | tee "$log"
    rc=$(cat "$results/rc-$n")
    secs=$(( $(date +%s) - start ))
    if [ "$rc" = 0 ]; then
        verdict=PASS
        passed=$((passed + 1))
    elif [ "$rc" = 124 ] || [ "$rc" = 137 ]; then
        verdict="TIMEOUT(${timeout_s}s)"
        timed_out=$((timed_out + 1))
    else
        verdict="FAIL(exit $rc)"
        failed=$((failed + 1))
    fi
    echo "HIL: [$n] $verdict in ${secs}s: $cmd" | tee -a "$results/status$suffix"
done 3< "$results/commands"
total_s=$(( $(date +%s) - start_all ))
summary="HIL summary ($label${CLAMPD_HIL_GUEST:+, guest $CLAMPD_HIL_GUEST}): $ran commands, $passed passed, $failed failed, $timed_out timed out, ${total_s}s"
echo "$summary" | tee "$results/summary$suffix"
if [ -n "$claims" ]; then
    # A guest that got no command (the other took them all) has not failed.
    [ "$passed" = "$ran" ]
else
    [ "$n" -gt 0 ] && [ "$passed" = "$n" ]
fi
