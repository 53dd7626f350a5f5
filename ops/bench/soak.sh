#!/usr/bin/env bash
# Soak benchmark (issue 8; ops/bench, not a test, never in CI): npidd on dxl-sim with
# npid-logger and npid-supervisor attached, one long run at 24 Hz and one at 1 kHz, one after
# the other. Every SAMPLE_SECONDS it records, for every process, VmRSS, VmHWM, open fds and
# threads from /proc. At the end of each run: samples lost (the logger's summary.json, proven
# by seq), trips (trip file, the logger's end cause and events, the supervisor's breach and
# daemon_trip lines, npidctl status), wake lateness p99 per minute from the logger's CSV (drift
# = slope, and last minute / first minute), RSS growth per hour and fd growth; tables in
# OUT/summary.txt. Release builds; on this noisy shared VM only trends and ratios mean
# anything. The controller state over 24 h is checked in virtual time by a separate program:
#   cargo run --release -p lab --example soak_virtual -- --hours 24
#
# Environment (defaults in brackets):
#   SOAK_24HZ_SECONDS  [3600]  length of the 24 Hz run (0: skip it)
#   SOAK_1KHZ_SECONDS  [600]   length of the 1 kHz run (0: skip it)
#   SAMPLE_SECONDS     [5]     /proc sampling interval
#   WARMUP_SECONDS     [60]    /proc samples before this are left out of the growth fits
#   GOAL_WRITE_1KHZ    [no_reply]  Goal Current write at 1 kHz (Sync Write: "ack" is not
#                              sustained at 1 kHz on this VM, see README "Results")
#   GOAL_WRITE_24HZ    [ack]
#   SUPERVISOR         [1]     attach npid-supervisor (0: without)
#   SUPERVISOR_ARGS    []      extra npid-supervisor arguments (thresholds), for both runs
#   SUPERVISOR_ARGS_1KHZ [$SUPERVISOR_ARGS]  ... for the 1 kHz run only (its default lateness
#                              guard, 5 of 100 samples later than 0.5 ms, stops 1 kHz runs on
#                              a loaded VM; see README "Results")
#   PRIORITY           [80]    SCHED_FIFO priority of the loop
#   CPU                []      pin the loop to this CPU
#   PACE, SIM_PRIO             as in lib.sh (dxl-sim wire-time pacing, dxl-sim priority)
#   OUT                [target dir/soak-<timestamp>]
#   CARGO_TARGET_DIR           as usual (e.g. /work/target-bench)
set -euo pipefail
cd "$(dirname "$0")/../.."

SOAK_24HZ_SECONDS="${SOAK_24HZ_SECONDS:-3600}"
SOAK_1KHZ_SECONDS="${SOAK_1KHZ_SECONDS:-600}"
SAMPLE_SECONDS="${SAMPLE_SECONDS:-5}"
WARMUP_SECONDS="${WARMUP_SECONDS:-60}"
GOAL_WRITE_1KHZ="${GOAL_WRITE_1KHZ:-no_reply}"
GOAL_WRITE_24HZ="${GOAL_WRITE_24HZ:-ack}"
SUPERVISOR="${SUPERVISOR:-1}"
SUPERVISOR_ARGS="${SUPERVISOR_ARGS:-}"
SUPERVISOR_ARGS_1KHZ="${SUPERVISOR_ARGS_1KHZ:-$SUPERVISOR_ARGS}"
PRIORITY="${PRIORITY:-80}"
CPU="${CPU:-}"
HIST_MAX_US=100000 # lib.sh wants it; no cyclictest here
TARGET="${CARGO_TARGET_DIR:-$PWD/target}"
OUT="${OUT:-$TARGET/soak-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$OUT"
OUT="$(cd "$OUT" && pwd)"

. ops/bench/lib.sh

die() { echo "soak.sh: $*" >&2; exit 1; }

for v in SOAK_24HZ_SECONDS SOAK_1KHZ_SECONDS SAMPLE_SECONDS WARMUP_SECONDS; do
    [[ "${!v}" =~ ^[0-9]+$ ]] || die "$v=${!v}: a whole number of seconds"
done
[ "$SAMPLE_SECONDS" -ge 1 ] || die "SAMPLE_SECONDS must be >= 1"

build_daemon
echo "# building npid-logger, npid-supervisor, npidctl (release)" >&2
cargo build --release -q -p logger --bin npid-logger -p supervisor --bin npid-supervisor \
    -p ctl --bin npidctl >&2
LOGGER="$TARGET/release/npid-logger"
SUPERVISOR_BIN="$TARGET/release/npid-supervisor"
NPIDCTL="$TARGET/release/npidctl"
for b in "$NPIDD" "$DXL_SIM" "$LOGGER" "$SUPERVISOR_BIN" "$NPIDCTL"; do
    [ -x "$b" ] || die "missing binary $b"
done

{
    echo "# $(date -u +%FT%TZ) soak: 24 Hz ${SOAK_24HZ_SECONDS} s (goal_write=$GOAL_WRITE_24HZ), 1 kHz ${SOAK_1KHZ_SECONDS} s (goal_write=$GOAL_WRITE_1KHZ); sampling every ${SAMPLE_SECONDS} s; supervisor=$SUPERVISOR args 24 Hz [${SUPERVISOR_ARGS}] 1 kHz [${SUPERVISOR_ARGS_1KHZ}]"
    echo "# kernel $(uname -r); $(nproc) CPUs; loadavg at start $(cut -d' ' -f1-3 /proc/loadavg); priority $PRIORITY; cpu ${CPU:-any}; pace=${PACE:-1}"
    echo "# commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- . 2>/dev/null || echo ' (+ local changes)')"
} | tee "$OUT/context.txt" >&2

LOGGER_PID=""; SUP_PID=""; NPIDD_PID=""; SIM_PID=""
# On any exit, end what this script started (by pid), and never leave a joint powered: npidd
# gets SIGTERM first (its safe state), dxl-sim last.
cleanup() {
    local p
    for p in "$SUP_PID" "$LOGGER_PID" "$NPIDD_PID"; do
        [ -n "$p" ] && kill -TERM "$p" 2>/dev/null || true
    done
    for p in "$SUP_PID" "$LOGGER_PID" "$NPIDD_PID"; do
        [ -n "$p" ] && wait "$p" 2>/dev/null || true
    done
    [ -n "$SIM_PID" ] && { kill -TERM "$SIM_PID" 2>/dev/null || true; wait "$SIM_PID" 2>/dev/null || true; }
    return 0
}
trap cleanup EXIT

# sample_proc T_S NAME PID FILE: one TSV line of /proc figures (or a "gone" line).
sample_proc() {
    local t="$1" name="$2" pid="$3" file="$4" rss hwm thr fds
    if [ -r "/proc/$pid/status" ] && rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$pid/status" 2>/dev/null) && [ -n "$rss" ]; then
        hwm=$(awk '/^VmHWM:/ {print $2}' "/proc/$pid/status")
        thr=$(awk '/^Threads:/ {print $2}' "/proc/$pid/status")
        fds=$(find "/proc/$pid/fd" -mindepth 1 -maxdepth 1 2>/dev/null | wc -l)
        printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$t" "$name" "$pid" "$rss" "$hwm" "$fds" "$thr" >>"$file"
    else
        printf '%s\t%s\t%s\tgone\t\t\t\n' "$t" "$name" "$pid" >>"$file"
    fi
}

# soak RATE SECONDS GOAL_WRITE TAG SUPERVISOR_ARGS
soak() {
    local rate="$1" secs="$2" gw="$3" tag="$4" dir="$OUT/$4" prefix="soak-$$-$4"
    local sup_args=()
    read -r -a sup_args <<<"$5"
    mkdir -p "$dir"
    echo "# $tag: ${rate} Hz for ${secs} s, prefix $prefix, in $dir" >&2
    GOAL_WRITE="$gw"
    # The headline config's run is 300 s: the soak's run is as long as the soak.
    JOINT_EXTRA="overrides = { run = { duration = ${secs}.0 } }"
    start_sim "$dir" || die "$tag: dxl-sim did not start"
    write_daemon_config "$rate" "$dir"
    # Clients first: they wait for the daemon's services, so they see the run from its start
    # (the logger's loss accounting is then over the whole run, "start": "observed").
    "$LOGGER" --ipc-prefix "$prefix" --out "$dir/runs" --config "$dir/npidd.toml" \
        >"$dir/logger.out" 2>"$dir/logger.log" &
    LOGGER_PID=$!
    if [ "$SUPERVISOR" = 1 ]; then
        echo "npid-supervisor --ipc-prefix $prefix --config $dir/npidd.toml ${sup_args[*]}" >"$dir/supervisor.cmd"
        "$SUPERVISOR_BIN" --ipc-prefix "$prefix" --config "$dir/npidd.toml" "${sup_args[@]}" \
            >"$dir/supervisor.out" 2>"$dir/supervisor.log" &
        SUP_PID=$!
    fi
    launch_npidd "$prefix" "$dir"
    local procs="sim:$SIM_PID npidd:$NPIDD_PID logger:$LOGGER_PID"
    [ -n "$SUP_PID" ] && procs="$procs supervisor:$SUP_PID"
    printf 't_s\tproc\tpid\trss_kb\thwm_kb\tfds\tthreads\n' >"$dir/proc.tsv"

    # Sample until the logger reports the run finished; precentring takes a few seconds, and
    # the deadline leaves 120 s beyond the run for it and for the logger's summary.
    local t0 now t deadline next p name pid
    t0=$(date +%s.%N)
    deadline=$(awk -v a="$t0" -v s="$secs" 'BEGIN { printf "%.0f", a + s + 120 }')
    next=0
    while :; do
        now=$(date +%s.%N)
        t=$(awk -v a="$now" -v b="$t0" 'BEGIN { printf "%.1f", a - b }')
        if awk -v t="$t" -v n="$next" 'BEGIN { exit !(t >= n) }'; then
            for p in $procs; do sample_proc "$t" "${p%%:*}" "${p#*:}" "$dir/proc.tsv"; done
            next=$((next + SAMPLE_SECONDS))
        fi
        grep -q '^run-finished' "$dir/logger.out" 2>/dev/null && break
        kill -0 "$NPIDD_PID" 2>/dev/null || { echo "$tag: npidd exited early (see $dir/npidd.log)" >&2; break; }
        kill -0 "$LOGGER_PID" 2>/dev/null || { echo "$tag: npid-logger exited early (see $dir/logger.log)" >&2; break; }
        [ "${now%.*}" -lt "$deadline" ] || { echo "$tag: no run-finished within the run + 120 s" >&2; break; }
        sleep 1
    done
    for p in $procs; do sample_proc "$t" "${p%%:*}" "${p#*:}" "$dir/proc.tsv"; done

    # The daemon's view at the end, before anything is stopped.
    "$NPIDCTL" --ipc-prefix "$prefix" status --json >"$dir/status.json" 2>"$dir/status.err" || true
    "$NPIDCTL" --ipc-prefix "$prefix" runs --json >"$dir/runs.json" 2>"$dir/runs.err" || true

    # Stop in the safe order: supervisor and logger (SIGTERM: the logger closes open runs),
    # then npidd (safe state, exit 0 expected), then dxl-sim.
    local rc
    if [ -n "$SUP_PID" ]; then
        kill -TERM "$SUP_PID" 2>/dev/null || true
        rc=0; wait "$SUP_PID" || rc=$?; echo "$rc" >"$dir/supervisor.rc"; SUP_PID=""
    fi
    kill -TERM "$LOGGER_PID" 2>/dev/null || true
    rc=0; wait "$LOGGER_PID" || rc=$?; echo "$rc" >"$dir/logger.rc"; LOGGER_PID=""
    stop_daemon
    echo "$NPIDD_RC" >"$dir/npidd.rc"; NPIDD_PID=""; SIM_PID=""
    echo "$rate" >"$dir/rate_hz"
    echo "$secs" >"$dir/seconds"
}

PHASES=()
if [ "$SOAK_24HZ_SECONDS" -gt 0 ]; then
    soak 24 "$SOAK_24HZ_SECONDS" "$GOAL_WRITE_24HZ" soak-24hz "$SUPERVISOR_ARGS"
    PHASES+=("$OUT/soak-24hz")
fi
if [ "$SOAK_1KHZ_SECONDS" -gt 0 ]; then
    soak 1000 "$SOAK_1KHZ_SECONDS" "$GOAL_WRITE_1KHZ" soak-1khz "$SUPERVISOR_ARGS_1KHZ"
    PHASES+=("$OUT/soak-1khz")
fi
[ "${#PHASES[@]}" -gt 0 ] || die "both runs skipped"

# The tables; soak_summary.py exits 1 when a run lost samples, tripped or did not finish.
rc=0
python3 ops/bench/soak_summary.py --warmup "$WARMUP_SECONDS" "${PHASES[@]}" | tee "$OUT/summary.txt" || rc=$?
echo "# raw results: $OUT" >&2
exit "$rc"
