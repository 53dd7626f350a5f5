#!/usr/bin/env bash
# Wake-lateness benchmark of npidd's RT loop against cyclictest (Debian rt-tests) and a
# tokio::time::interval loop, at the same SCHED_FIFO priority and interval, at 1 kHz and 24 Hz.
#
# The three run one after the other, never at the same time, alternating (cyclictest, ours,
# tokio) ALTERNATIONS times per rate; the table shows medians over the alternations and the ratio
# of each tool's p99 to cyclictest's p99 (ARCHITECTURE.md §4: on this noisy VM only ratios mean
# anything; never gate CI on these numbers). Not a test.
#
# Environment (defaults in brackets):
#   ALTERNATIONS [3]   alternations per rate
#   SECONDS_1K   [10]  seconds per run at 1 kHz
#   SECONDS_24   [10]  seconds per run at 24 Hz (240 wakes)
#   RATES        ["1000 24"]  loop rates in Hz
#   PRIORITY     [80]  SCHED_FIFO priority for all three
#   CPU          []    pin all three to this CPU (empty: no pinning)
#   HIST_MAX_US  [100000]  cyclictest histogram range; later wakes count as overflows (at max)
#   OUT          [target dir/jitter-<timestamp>]  raw outputs
#   CARGO_TARGET_DIR   as usual
set -euo pipefail
cd "$(dirname "$0")/../.."

ALTERNATIONS="${ALTERNATIONS:-3}"
SECONDS_1K="${SECONDS_1K:-10}"
SECONDS_24="${SECONDS_24:-10}"
RATES="${RATES:-1000 24}"
PRIORITY="${PRIORITY:-80}"
CPU="${CPU:-}"
HIST_MAX_US="${HIST_MAX_US:-100000}"
TARGET="${CARGO_TARGET_DIR:-$PWD/target}"
OUT="${OUT:-$TARGET/jitter-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$OUT"

. ops/bench/lib.sh
need_cyclictest
echo "# building the bench binary (release)" >&2
BENCH="$(bench_bin jitter)"

{ context; echo "# alternations $ALTERNATIONS"; } | tee "$OUT/context.txt" >&2

: >"$OUT/results.txt"
for rate in $RATES; do
    interval=$(( (1000000 + rate / 2) / rate ))
    if [ "$rate" -ge 100 ]; then secs="$SECONDS_1K"; else secs="$SECONDS_24"; fi
    loops=$(awk -v s="$secs" -v i="$interval" 'BEGIN { n = int(s * 1e6 / i + 0.5); print (n < 1 ? 1 : n) }')
    for alt in $(seq 1 "$ALTERNATIONS"); do
        echo "# ${rate} Hz (interval ${interval} us, ${loops} wakes), alternation $alt/$ALTERNATIONS" >&2
        line=$(run_cyclictest "$interval" "$loops" "$OUT/cyclictest-$rate-$alt.hist")
        echo "rate=$rate alt=$alt $line" | tee -a "$OUT/results.txt" >&2
        for mode in rt tokio; do
            line=$("$BENCH" --mode "$mode" --interval-us "$interval" --seconds "$secs" \
                --priority "$PRIORITY" "${cpu_ours[@]}" 2>>"$OUT/warnings.txt" | grep '^RESULT')
            echo "rate=$rate alt=$alt $line" | tee -a "$OUT/results.txt" >&2
        done
    done
done

if [ -s "$OUT/warnings.txt" ]; then
    echo "WARNINGS from the bench binary (RT settings refused):" >&2
    sort -u "$OUT/warnings.txt" >&2
fi

python3 ops/bench/summarise.py lateness "$OUT/results.txt" cyclictest=cyclictest rt="npidd rt" tokio=tokio
echo "# raw results: $OUT" >&2
