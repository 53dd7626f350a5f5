#!/usr/bin/env bash
# On-target check: run on the robot (as root) with the npidd packages installed and npidd
# running as the service (idle is enough: the cycle runs at the loop rate whether or not a run
# is going, so nothing moves). It prints a report to send back:
#   - the machine: kernel (PREEMPT_RT?), CPUs, isolcpus/nohz_full, CPU governor, npidd's
#     loop.cpu and the CPUAffinity of the units, the FTDI latency timer of a USB adapter;
#   - wake lateness of cyclictest (rt-tests) at npidd's rate and priority on npidd's CPU, and
#     npidd's own wake lateness from its Timing stream (npidctl status --json), alternating, one
#     after the other, never at the same time (DECISIONS.md "Tests and benchmarks"), and the
#     ratio of npidd's p99 to cyclictest's p99: the same ratio ops/bench/daemon-jitter.sh
#     reports on the development machine.
#
#   sudo bash /usr/share/doc/npidd/examples/on-target.sh [--seconds S] [--alternations N] [--out FILE]
#
# Needs: cyclictest (apt install rt-tests), npidctl (package npid-clients).
set -euo pipefail

SECONDS_PER=20
ALTERNATIONS=3
OUT=""
PREFIX=npid
CONF=/etc/npidd/npidd.toml
while [ $# -gt 0 ]; do
    case "$1" in
        --seconds) SECONDS_PER="$2"; shift 2 ;;
        --alternations) ALTERNATIONS="$2"; shift 2 ;;
        --out) OUT="$2"; shift 2 ;;
        --ipc-prefix) PREFIX="$2"; shift 2 ;;
        --config) CONF="$2"; shift 2 ;;
        *) echo "usage: $0 [--seconds S] [--alternations N] [--out FILE] [--ipc-prefix NAME] [--config FILE]" >&2; exit 2 ;;
    esac
done
[ "$(id -u)" = 0 ] || { echo "run as root (cyclictest needs SCHED_FIFO; npidctl runs as the npidd user)" >&2; exit 1; }
command -v cyclictest >/dev/null || { echo "cyclictest is missing: apt install rt-tests" >&2; exit 1; }
command -v npidctl >/dev/null || { echo "npidctl is missing: install npid-clients" >&2; exit 1; }
ctl() { if id npidd >/dev/null 2>&1; then runuser -u npidd -- npidctl --ipc-prefix "$PREFIX" "$@"; else npidctl --ipc-prefix "$PREFIX" "$@"; fi; }
status="$(ctl status --json 2>/dev/null)" || {
    echo "npidd is not reachable under prefix $PREFIX: systemctl start npidd (idle is enough), then run this again" >&2
    exit 1
}

report() { if [ -n "$OUT" ]; then tee -a "$OUT"; else cat; fi; }
[ -z "$OUT" ] || : >"$OUT"

# npidd's rate, priority and CPU (from its config; the rate from the controller it names).
prio="$(sed -n 's/^rt_priority *= *\([0-9]*\).*/\1/p' "$CONF" | head -n 1)"; prio="${prio:-80}"
cpu="$(sed -n 's/^cpu *= *\([0-9]*\).*/\1/p' "$CONF" | head -n 1)"
ctrl="$(sed -n 's/^controller *= *"\(.*\)".*/\1/p' "$CONF" | head -n 1)"
case "$ctrl" in /*) ;; *) ctrl="$(dirname "$CONF")/$ctrl" ;; esac
rate="$(sed -n 's/^rate_hz *= *\([0-9.]*\).*/\1/p' "$CONF" | head -n 1)"
[ -n "$rate" ] || rate="$(sed -n 's/^rate *= *\([0-9.]*\).*/\1/p' "$ctrl" 2>/dev/null | head -n 1)"
rate="${rate:-24}"
interval=$(awk -v r="$rate" 'BEGIN { printf "%d", 1e6 / r + 0.5 }')
loops=$(awk -v s="$SECONDS_PER" -v r="$rate" 'BEGIN { printf "%d", s * r + 0.5 }')

{
    echo "# npidd on-target check, $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "host: $(uname -n) $(uname -m), kernel $(uname -r) $(uname -v)"
    rt="no"; [ "$(cat /sys/kernel/realtime 2>/dev/null)" = 1 ] && rt="yes"
    uname -v | grep -q PREEMPT_RT && rt="yes"
    echo "PREEMPT_RT: $rt"
    echo "cpus: $(nproc --all) online, isolated: $(cat /sys/devices/system/cpu/isolated 2>/dev/null || echo '?'), nohz_full: $(cat /sys/devices/system/cpu/nohz_full 2>/dev/null || echo '?')"
    echo "cmdline: $(cat /proc/cmdline)"
    echo "governor: $(cat /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor 2>/dev/null | sort | uniq -c | tr -s ' ' | tr '\n' ';' || echo '?')"
    echo "npidd: $(npidd --version 2>/dev/null || echo '?'), loop ${rate} Hz, rt_priority ${prio}, loop.cpu ${cpu:-none}"
    for u in npidd npid-supervisor npid-logger; do
        echo "unit $u: $(systemctl show -p ActiveState -p CPUAffinity -p MainPID "$u" 2>/dev/null | tr '\n' ' ')"
    done
    pid="$(systemctl show -p MainPID --value npidd 2>/dev/null || true)"
    if [ -n "$pid" ] && [ "$pid" != 0 ]; then
        for t in /proc/"$pid"/task/*; do
            echo "  thread $(cat "$t/comm"): $(awk '{print "policy", $41, "rt_priority", $40, "cpu", $39}' "$t/stat")"
        done
    fi
    for f in /sys/bus/usb-serial/devices/*/latency_timer; do
        [ -e "$f" ] && echo "latency_timer $f: $(cat "$f") ms"
    done
    echo "alternations: $ALTERNATIONS x ${SECONDS_PER} s each, interval ${interval} us"
} | report

cpu_ct=(); [ -n "$cpu" ] && cpu_ct=(-a "$cpu")
work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT
ct_p99=(); np_p99=()
for alt in $(seq 1 "$ALTERNATIONS"); do
    # cyclictest alone.
    cyclictest -m -p "$prio" -i "$interval" -l "$loops" -q -h 100000 --histfile="$work/h" "${cpu_ct[@]}" >/dev/null 2>&1
    line="$(awk '
        /^# Max Latencies:/ { max = $4 + 0 }
        /^# Histogram Overflows:/ { over = $4 + 0 }
        !/^#/ && NF >= 2 { b[n] = $1 + 0; c[n] = $2 + 0; total += $2; n++ }
        function q(p,   i, cum, want) { want = p * (total + over); for (i = 0; i < n; i++) { cum += c[i]; if (cum >= want) return b[i] } return max }
        END { printf "cyclictest samples=%d p50_us=%.1f p99_us=%.1f max_us=%.1f\n", total + over, q(0.5), q(0.99), max }' "$work/h")"
    echo "alt $alt: $line" | report
    ct_p99+=("$(echo "$line" | sed -n 's/.*p99_us=\([0-9.]*\).*/\1/p')")
    # Then npidd's own lateness, one Timing window (1 s) per second.
    : >"$work/t"
    for _ in $(seq 1 "$SECONDS_PER"); do
        ctl status --json 2>/dev/null | python3 -c '
import json, sys
t = json.load(sys.stdin).get("timing") or {}
print(t.get("seq"), t.get("lateness_p99_ns"), t.get("lateness_max_ns"))' >>"$work/t" || true
        sleep 1
    done
    # One line per distinct Timing window; the median of the windows' p99 and the overall max.
    sort -u "$work/t" | awk '$2 != "None" && $2 != "" { print $2 / 1000, $3 / 1000 }' >"$work/w"
    if [ -s "$work/w" ]; then
        med="$(cut -d' ' -f1 "$work/w" | sort -g | awk '{ v[NR] = $1 } END { print v[int((NR + 1) / 2)] }')"
        max="$(cut -d' ' -f2 "$work/w" | sort -g | tail -n 1)"
        line="npidd windows=$(wc -l <"$work/w") p99_us(median of windows)=$med max_us=$max"
    else
        line="npidd windows=0 (no Timing from npidd: is it running?)"
    fi
    echo "alt $alt: $line" | report
    np_p99+=("$(echo "$line" | sed -n 's/.*windows)=\([0-9.]*\).*/\1/p')")
done
median() { printf '%s\n' "$@" | grep . | sort -g | awk '{ v[NR] = $1 } END { if (NR) print v[int((NR + 1) / 2)] }'; }
c="$(median "${ct_p99[@]}")"; n="$(median "${np_p99[@]}")"
{
    echo "median p99: cyclictest ${c:-?} us, npidd ${n:-?} us"
    if [ -n "$c" ] && [ -n "$n" ]; then
        awk -v c="$c" -v n="$n" 'BEGIN { if (c > 0) printf "ratio npidd/cyclictest p99: %.2f (ops/bench/daemon-jitter.sh gives the same ratio on the development machine)\n", n / c }'
    fi
} | report
