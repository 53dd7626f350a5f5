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

if [ "$(id -u)" != 0 ]; then
    echo "WARNING: not root: SCHED_FIFO and mlockall are likely refused; numbers are not RT numbers" >&2
fi
if ! command -v cyclictest >/dev/null; then
    echo "# installing rt-tests (cyclictest)" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null
fi

echo "# building the bench binary (release)" >&2
BENCH="$(cargo bench -p npidd --bench jitter --no-run 2>&1 | sed -n 's/.*Executable benches\/jitter.rs (\(.*\))/\1/p' | tail -1)"
[ -x "$BENCH" ] || { echo "could not build/find the jitter bench binary" >&2; exit 1; }

{
    echo "# kernel $(uname -r); $(nproc) CPUs; sched_rt_runtime_us=$(cat /proc/sys/kernel/sched_rt_runtime_us 2>/dev/null || echo ?)"
    echo "# $(cyclictest --help 2>&1 | head -1); priority $PRIORITY; cpu ${CPU:-any}; alternations $ALTERNATIONS"
} | tee "$OUT/context.txt" >&2

cpu_ct=(); cpu_ours=()
if [ -n "$CPU" ]; then cpu_ct=(-a "$CPU"); cpu_ours=(--cpu "$CPU"); fi

# cyclictest -> one RESULT line in the same form as the bench binary's.
run_cyclictest() { # interval_us loops histfile
    local interval="$1" loops="$2" hist="$3"
    cyclictest -m -p "$PRIORITY" -i "$interval" -l "$loops" -q -h "$HIST_MAX_US" \
        --histfile="$hist" "${cpu_ct[@]}" >"$hist.stdout" 2>&1
    awk -v interval="$interval" '
        /^# Max Latencies:/ { max = $4 + 0 }
        /^# Histogram Overflows:/ { over = $4 + 0 }
        !/^#/ && NF >= 2 { b[n] = $1 + 0; c[n] = $2 + 0; total += $2; n++ }
        function q(p,   i, cum, want) {
            want = p * (total + over)
            for (i = 0; i < n; i++) { cum += c[i]; if (cum >= want) return b[i] }
            return max
        }
        END {
            printf "RESULT mode=cyclictest interval_us=%d samples=%d p50_us=%.1f p99_us=%.1f p999_us=%.1f max_us=%.1f overflows=%d\n",
                interval, total + over, q(0.50), q(0.99), q(0.999), max, over
        }' "$hist"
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

python3 - "$OUT/results.txt" <<'EOF'
import statistics, sys
rows = []
for line in open(sys.argv[1]):
    kv = dict(t.split("=", 1) for t in line.split() if "=" in t)
    rows.append(kv)
def med(rs, k):
    return statistics.median(float(r[k]) for r in rs)
print("Wake lateness (us), medians over %d alternation(s); ratio = p99 / cyclictest's p99" %
      max(int(r["alt"]) for r in rows))
print("%-7s %-11s %8s %8s %8s %9s %9s %9s %12s" %
      ("rate", "loop", "samples", "p50", "p99", "p99.9", "max", "p99 ratio", "paired ratio"))
for rate in dict.fromkeys(r["rate"] for r in rows):
    rr = [r for r in rows if r["rate"] == rate]
    ct = [r for r in rr if r["mode"] == "cyclictest"]
    ct_p99 = med(ct, "p99_us")
    ct_by_alt = {r["alt"]: float(r["p99_us"]) for r in ct}
    for mode, name in (("cyclictest", "cyclictest"), ("rt", "npidd rt"), ("tokio", "tokio")):
        m = [r for r in rr if r["mode"] == mode]
        if not m:
            continue
        paired = statistics.median(float(r["p99_us"]) / max(ct_by_alt[r["alt"]], 1e-9) for r in m)
        print("%-7s %-11s %8d %8.1f %8.1f %8.1f %9.1f %8.2fx %11.2fx" % (
            rate + "Hz", name, int(med(m, "samples")), med(m, "p50_us"), med(m, "p99_us"),
            med(m, "p999_us"), med(m, "max_us"), med(m, "p99_us") / max(ct_p99, 1e-9), paired))
EOF
echo "# raw results: $OUT" >&2
