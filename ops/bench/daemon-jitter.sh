#!/usr/bin/env bash
# Wake lateness of the whole daemon (npidd on dxl-sim, release builds, a run started with
# --run-on-start, one joint at 1 Mbps) against cyclictest (Debian rt-tests) and the
# tokio::time::interval loop of benches/jitter.rs (and its bare RT loop), at the same
# SCHED_FIFO priority and interval, at 24 Hz and 1 kHz. Also: is 1 kHz sustained (overruns,
# skipped periods, cycle and bus time vs the period), and state publish -> subscriber latency.
#
# The loops run one after the other, never at the same time, alternating (cyclictest, npidd,
# bare rt, tokio) ALTERNATIONS times per rate; the tables show medians over the alternations and
# the ratio of each p99 to cyclictest's p99. npidd's lateness is the wake_lateness_ns of every
# state sample (benches/daemon_probe.rs, a subscriber); the daemon's own Timing stream is shown
# beside it as a cross-check. On this noisy VM only ratios mean anything; never gate CI on these
# numbers. Not a test.
#
# Environment (defaults in brackets):
#   ALTERNATIONS [3]   alternations per rate
#   SECONDS_1K   [10]  measured seconds per run at 1 kHz
#   SECONDS_24   [10]  measured seconds per run at 24 Hz (240 wakes)
#   WARMUP       [2]   seconds of the daemon's run not measured (after it reports `running`)
#   RATES        ["1000 24"]  loop rates in Hz
#   MODES        ["npidd rt tokio"]  what runs beside cyclictest (rt = the bare loop of jitter.rs)
#   PRIORITY     [80]  SCHED_FIFO priority for all
#   CPU          []    pin all to this CPU (empty: no pinning)
#   SIM_PRIO     []    run dxl-sim at SCHED_FIFO SIM_PRIO (empty: normal priority)
#   PACE         [1]   dxl-sim delays replies by their wire time at 1 Mbps (0: as fast as the PTY)
#   POLL_US      [100] the probe's polling interval (adds up to this to the publish latency)
#   HIST_MAX_US  [100000]  cyclictest histogram range; later wakes count as overflows (at max)
#   OUT          [target dir/daemon-jitter-<timestamp>]  raw outputs and daemon logs
#   CARGO_TARGET_DIR   as usual
set -euo pipefail
cd "$(dirname "$0")/../.."

ALTERNATIONS="${ALTERNATIONS:-3}"
SECONDS_1K="${SECONDS_1K:-10}"
SECONDS_24="${SECONDS_24:-10}"
WARMUP="${WARMUP:-2}"
RATES="${RATES:-1000 24}"
MODES="${MODES:-npidd rt tokio}"
PRIORITY="${PRIORITY:-80}"
CPU="${CPU:-}"
POLL_US="${POLL_US:-100}"
HIST_MAX_US="${HIST_MAX_US:-100000}"
TARGET="${CARGO_TARGET_DIR:-$PWD/target}"
OUT="${OUT:-$TARGET/daemon-jitter-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$OUT"

. ops/bench/lib.sh
need_cyclictest
build_daemon
echo "# building the bench binaries (release)" >&2
JITTER="$(bench_bin jitter)"
PROBE="$(bench_bin daemon_probe)"

{ context; echo "# alternations $ALTERNATIONS; dxl-sim pace=${PACE:-1}; probe poll ${POLL_US} us"; } | tee "$OUT/context.txt" >&2

trap 'kill "${NPIDD_PID:-}" "${SIM_PID:-}" 2>/dev/null || true' EXIT

# run_npidd RATE INTERVAL SECONDS TAG -> the probe's RESULT line plus npidd_exit=
run_npidd() {
    local rate="$1" interval="$2" secs="$3" tag="$4" dir="$OUT/$4" line rc
    start_daemon "$rate" "bench-$$-$tag" "$dir"
    line=$("$PROBE" --prefix "bench-$$-$tag" --interval-us "$interval" --seconds "$secs" \
        --warmup "$WARMUP" --poll-us "$POLL_US" 2>>"$dir/probe.log" | grep '^RESULT' || true)
    stop_daemon
    grep -h 'real-time:' "$dir/npidd.log" >>"$OUT/warnings.txt" || true
    [ -n "$line" ] || { echo "npidd run $tag gave no result; see $dir" >&2; line="RESULT mode=npidd-failed"; }
    echo "$line npidd_exit=$NPIDD_RC"
}

: >"$OUT/results.txt"
for rate in $RATES; do
    interval=$(( (1000000 + rate / 2) / rate ))
    if [ "$rate" -ge 100 ]; then secs="$SECONDS_1K"; else secs="$SECONDS_24"; fi
    loops=$(awk -v s="$secs" -v i="$interval" 'BEGIN { n = int(s * 1e6 / i + 0.5); print (n < 1 ? 1 : n) }')
    for alt in $(seq 1 "$ALTERNATIONS"); do
        echo "# ${rate} Hz (interval ${interval} us, ${loops} wakes), alternation $alt/$ALTERNATIONS" >&2
        line=$(run_cyclictest "$interval" "$loops" "$OUT/cyclictest-$rate-$alt.hist")
        echo "rate=$rate alt=$alt $line" | tee -a "$OUT/results.txt" >&2
        for mode in $MODES; do
            if [ "$mode" = npidd ]; then
                line=$(run_npidd "$rate" "$interval" "$secs" "npidd-$rate-$alt")
            else
                line=$("$JITTER" --mode "$mode" --interval-us "$interval" --seconds "$secs" \
                    --priority "$PRIORITY" "${cpu_ours[@]}" 2>>"$OUT/warnings.txt" | grep '^RESULT')
            fi
            echo "rate=$rate alt=$alt $line" | tee -a "$OUT/results.txt" >&2
        done
    done
done

if [ -s "$OUT/warnings.txt" ]; then
    echo "WARNINGS (RT settings refused):" >&2
    sort -u "$OUT/warnings.txt" >&2
fi

{
    python3 ops/bench/summarise.py lateness "$OUT/results.txt" cyclictest=cyclictest npidd="npidd (daemon)" \
        rt="bare rt loop" tokio="tokio interval"
    python3 ops/bench/summarise.py daemon "$OUT/results.txt"
} | tee "$OUT/summary.txt"
echo "# raw results: $OUT" >&2
