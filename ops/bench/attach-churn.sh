#!/usr/bin/env bash
# Does attach/detach churn move the cycle? npidd at 1 kHz on dxl-sim (release builds, a run
# started with --run-on-start), its wake-lateness p99 measured by benches/daemon_probe.rs with
# and without benches/attach_churn.rs beside it (a process that, CHURN_HZ times a second,
# creates a node, subscribes to the joint's state, the events and the timing, receives once and
# drops them all). Runs alternate (without, with) ALTERNATIONS times, each on a fresh daemon;
# the table shows medians and the relative change of p99 (goal: < 10%). Not a test; never gate
# CI on these numbers.
#
# Environment (defaults in brackets):
#   ALTERNATIONS [3]    pairs of runs
#   RUN_SECONDS  [10]   measured seconds per run
#   WARMUP       [2]    seconds of the run not measured
#   RATE         [1000] loop rate in Hz
#   CHURN_HZ     [20]   attach/detach cycles per second
#   FRESH_NODE   [1]    a new iceoryx2 node per attach (0: one node, only the ports churn)
#   PRIORITY, CPU, PACE, SIM_PRIO, POLL_US, OUT, CARGO_TARGET_DIR as in daemon-jitter.sh
set -euo pipefail
cd "$(dirname "$0")/../.."

ALTERNATIONS="${ALTERNATIONS:-3}"
SECONDS_RUN="${RUN_SECONDS:-10}"
WARMUP="${WARMUP:-2}"
RATE="${RATE:-1000}"
CHURN_HZ="${CHURN_HZ:-20}"
FRESH_NODE="${FRESH_NODE:-1}"
PRIORITY="${PRIORITY:-80}"
CPU="${CPU:-}"
POLL_US="${POLL_US:-100}"
HIST_MAX_US="${HIST_MAX_US:-100000}"
TARGET="${CARGO_TARGET_DIR:-$PWD/target}"
OUT="${OUT:-$TARGET/attach-churn-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$OUT"

. ops/bench/lib.sh
build_daemon
echo "# building the bench binaries (release)" >&2
PROBE="$(bench_bin daemon_probe)"
CHURN="$(bench_bin attach_churn)"
{ echo "# kernel $(uname -r); $(nproc) CPUs; priority $PRIORITY; cpu ${CPU:-any}; rate $RATE Hz; churn $CHURN_HZ Hz fresh_node=$FRESH_NODE"; } | tee "$OUT/context.txt" >&2

trap 'kill "${NPIDD_PID:-}" "${SIM_PID:-}" "${CHURN_PID:-}" 2>/dev/null || true' EXIT
interval=$(( (1000000 + RATE / 2) / RATE ))

: >"$OUT/results.txt"
for alt in $(seq 1 "$ALTERNATIONS"); do
    for churn in 0 1; do
        tag="churn$churn-$alt"; dir="$OUT/$tag"; prefix="bench-$$-$tag"
        echo "# $RATE Hz, churn=$churn, alternation $alt/$ALTERNATIONS" >&2
        start_daemon "$RATE" "$prefix" "$dir"
        CHURN_PID=""
        if [ "$churn" = 1 ]; then
            # It waits for the daemon's services, then churns through the warm-up and the whole
            # measured window; stopped with SIGTERM, it prints its counts.
            "$CHURN" --prefix "$prefix" --seconds 3600 --rate-hz "$CHURN_HZ" \
                --fresh-node "$FRESH_NODE" >"$dir/churn.out" 2>"$dir/churn.log" &
            CHURN_PID=$!
        fi
        line=$("$PROBE" --prefix "$prefix" --interval-us "$interval" --seconds "$SECONDS_RUN" \
            --warmup "$WARMUP" --poll-us "$POLL_US" 2>>"$dir/probe.log" | grep '^RESULT' || echo "RESULT mode=npidd-failed")
        extra=""
        if [ -n "$CHURN_PID" ]; then
            kill -TERM "$CHURN_PID" 2>/dev/null || true
            wait "$CHURN_PID" 2>/dev/null || true
            extra=$(sed -n 's/^RESULT mode=churn //p' "$dir/churn.out")
        fi
        stop_daemon
        echo "churn=$churn alt=$alt $line npidd_exit=$NPIDD_RC $extra" | tee -a "$OUT/results.txt" >&2
    done
done
python3 ops/bench/summarise.py churn "$OUT/results.txt" | tee "$OUT/summary.txt"
echo "# raw results: $OUT" >&2
