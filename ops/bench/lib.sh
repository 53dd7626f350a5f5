# Shared parts of the ops/bench scripts (sourced, not run): rt-tests, building the bench
# binaries, the cyclictest RESULT line, and npidd on dxl-sim with a private link and prefix.
# Expects: PRIORITY, CPU, HIST_MAX_US, OUT set; the current folder is the repository root.

if [ "$(id -u)" != 0 ]; then
    echo "WARNING: not root: SCHED_FIFO and mlockall are likely refused; numbers are not RT numbers" >&2
fi

need_cyclictest() {
    if ! command -v cyclictest >/dev/null; then
        echo "# installing rt-tests (cyclictest)" >&2
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq rt-tests >/dev/null
    fi
}

# bench_bin NAME -> path of the built (release-profile) bench binary benches/NAME.rs of npidd.
bench_bin() {
    local b
    b="$(cargo bench -p npidd --bench "$1" --no-run 2>&1 | sed -n "s/.*Executable benches\/$1.rs (\(.*\))/\1/p" | tail -1)"
    [ -x "$b" ] || { echo "could not build/find the $1 bench binary" >&2; return 1; }
    echo "$b"
}

# build_daemon: release npidd and dxl-sim; sets NPIDD and DXL_SIM.
build_daemon() {
    echo "# building npidd and dxl-sim (release)" >&2
    cargo build --release -q -p npidd --bin npidd -p plant --bin dxl-sim >&2
    local target="${CARGO_TARGET_DIR:-$PWD/target}"
    NPIDD="$target/release/npidd"
    DXL_SIM="$target/release/dxl-sim"
}

context() {
    echo "# kernel $(uname -r); $(nproc) CPUs; sched_rt_runtime_us=$(cat /proc/sys/kernel/sched_rt_runtime_us 2>/dev/null || echo ?)"
    echo "# $(cyclictest --help 2>&1 | head -1); priority $PRIORITY; cpu ${CPU:-any}"
}

cpu_ct=(); cpu_ours=()
if [ -n "${CPU:-}" ]; then cpu_ct=(-a "$CPU"); cpu_ours=(--cpu "$CPU"); fi

# cyclictest -> one RESULT line in the same form as the bench binaries'.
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

# start_daemon RATE_HZ PREFIX DIR: dxl-sim on DIR/ttyDXL (wire-time pacing unless PACE=0) and
# npidd --run-on-start at RATE_HZ with a private prefix and trip file, as tests/src/lib.rs does.
# GOAL_WRITE=no_reply writes Goal Current with Sync Write (no status round trip; for 1 kHz).
# JOINT_EXTRA is appended to the [[joint]] table (e.g. controller overrides: soak.sh sets the
# run's duration there). Sets SIM_PID and NPIDD_PID; logs in DIR. The three steps are also
# callable one by one (soak.sh starts its clients between the config and npidd).
start_daemon() {
    start_sim "$3" && write_daemon_config "$1" "$3" && launch_npidd "$2" "$3"
}

# start_sim DIR: dxl-sim on DIR/ttyDXL; sets SIM_PID.
start_sim() {
    local dir="$1" pace=()
    mkdir -p "$dir"
    [ "${PACE:-1}" = 1 ] && pace=(--pace)
    local chrt=()
    # SIM_PRIO=N runs dxl-sim at SCHED_FIFO N (below the loop's): the virtual device then
    # answers like hardware, not like a normal-priority process on a shared CPU.
    [ -n "${SIM_PRIO:-}" ] && chrt=(chrt -f "$SIM_PRIO")
    "${chrt[@]}" "$DXL_SIM" --link "$dir/ttyDXL" --config config/sim/wrist.toml "${pace[@]}" >"$dir/sim.out" 2>"$dir/sim.log" &
    SIM_PID=$!
    local i
    for i in $(seq 100); do grep -q '^link=' "$dir/sim.out" 2>/dev/null && break; sleep 0.05; done
    grep -q '^link=' "$dir/sim.out" || { echo "dxl-sim did not start: $(cat "$dir/sim.log")" >&2; return 1; }
}

# write_daemon_config RATE_HZ DIR: DIR/npidd.toml for the link in DIR.
write_daemon_config() {
    local rate="$1" dir="$2"
    local cpu_line=""
    [ -n "${CPU:-}" ] && cpu_line="cpu = $CPU"
    cat >"$dir/npidd.toml" <<TOML
[bus]
port = "$dir/ttyDXL"
baud = 1000000
return_delay = 0
bus_watchdog = 5
reply_margin_ms = 20.0
max_consecutive_errors = 5
goal_write = "${GOAL_WRITE:-ack}"

[loop]
rate_hz = $rate
rt_priority = $PRIORITY
max_consecutive_overruns = 50
$cpu_line

[state]
trip_file = "$dir/trip.json"

[[joint]]
name = "wrist"
id = 6
model = "XM430-W350"
controller = "$PWD/config/headline.toml"
${JOINT_EXTRA:-}
TOML
}

# launch_npidd PREFIX DIR: npidd --run-on-start on DIR/npidd.toml; sets NPIDD_PID.
launch_npidd() {
    local prefix="$1" dir="$2"
    "$NPIDD" --config "$dir/npidd.toml" --ipc-prefix "$prefix" --run-on-start >"$dir/npidd.out" 2>"$dir/npidd.log" &
    NPIDD_PID=$!
}

# stop_daemon: SIGTERM to npidd (safe state, exit 0), then dxl-sim. Sets NPIDD_RC.
stop_daemon() {
    NPIDD_RC=0
    kill -TERM "$NPIDD_PID" 2>/dev/null || true
    wait "$NPIDD_PID" || NPIDD_RC=$?
    kill -TERM "$SIM_PID" 2>/dev/null || true
    wait "$SIM_PID" 2>/dev/null || true
}
