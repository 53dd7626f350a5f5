#!/usr/bin/env bash
# The arm64 package under emulation: npidd from target/debian/npidd_*_arm64.deb (extracted with
# dpkg-deb -x, not installed) runs under qemu-aarch64-static against the x86 dxl-sim on a PTY,
# reaches `running`, publishes samples that the x86 npidctl reads through iceoryx2, and leaves
# the device safe on SIGTERM (exit 0, torque off, goal 0, Bus Watchdog 0). The IPC layout is
# asserted on both sides: the ipc crate's contract test (exact sizes and offsets of every
# message) runs natively and, cross-built, under qemu; and the values the x86 client reads match
# the virtual device's true state.
#
# Under qemu the emulated npidd runs SCHED_OTHER without mlockall (CAP_SYS_NICE/CAP_IPC_LOCK
# dropped, RLIMIT_RTPRIO/MEMLOCK 0: the daemon's own refusal path) with a long Bus Watchdog and
# reply margin (2 cores shared with dxl-sim and the emulator). A functional check, not a timing
# figure: the times printed are what emulation costs.
#   tests/packaging/qemu-arm64.sh
# Prints "SKIPPED arm64" and exits 0 when there is no arm64 package (ops/package.sh skipped it).
set -uo pipefail
cd "$(dirname "$0")/../.."

pass=0
fail=0
ok() { pass=$((pass + 1)); echo "ok   $*"; }
bad() { fail=$((fail + 1)); echo "FAIL $*"; }

deb="$(ls target/debian/npidd_*_arm64.deb 2>/dev/null | tail -n 1)"
if [ -z "$deb" ]; then
    echo "################################################################################"
    echo "# SKIPPED arm64: no target/debian/npidd_*_arm64.deb (see ops/package.sh's output)"
    echo "################################################################################"
    exit 0
fi
qemu="$(command -v qemu-aarch64-static || command -v qemu-aarch64 || true)"
if [ -z "$qemu" ] || [ ! -e /usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1 ]; then
    echo "FAIL qemu-user-static and libc6-arm64-cross are needed (apt-get install qemu-user-static libc6-arm64-cross)"
    echo "0 passed, 1 failed"
    exit 1
fi
# dxl-sim is not packaged: ops/test's debug build of it; npidctl: ops/package.sh's release one.
sim_bin="${DXL_SIM:-target/debug/dxl-sim}"
[ -x "$sim_bin" ] || sim_bin=target/release/dxl-sim
ctl_bin=target/release/npidctl
[ -x "$ctl_bin" ] || ctl_bin=target/debug/npidctl
for b in "$sim_bin" "$ctl_bin"; do
    [ -x "$b" ] || { echo "FAIL $b is not built"; echo "0 passed, 1 failed"; exit 1; }
done

work="$(mktemp -d /tmp/npid-qemu.XXXXXX)"
pids=()
cleanup() {
    for p in "${pids[@]}"; do kill "$p" 2>/dev/null; done
    wait 2>/dev/null
    rm -rf "$work"
}
trap cleanup EXIT
root="$work/root"
dpkg-deb -x "$deb" "$root"
npidd="$root/usr/bin/npidd"
run_arm() { "$qemu" -L /usr/aarch64-linux-gnu "$@"; }

# 1. The same IPC layout on both architectures: the contract test, native and under qemu
# (under qemu without the one test that re-executes itself as a child: without binfmt_misc the
# kernel cannot run the aarch64 child)
# (release builds: they reuse the dependencies ops/package.sh built).
cargo test --release --locked -q --no-run -p ipc --test contract >"$work/build-contract.txt" 2>&1 \
    && CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc \
       CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar \
       BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu=--sysroot=/usr/aarch64-linux-gnu \
       cargo test --release --locked -q --no-run -p ipc --test contract --target aarch64-unknown-linux-gnu >>"$work/build-contract.txt" 2>&1 \
    || echo "    building the contract tests failed: $(tail -n 5 "$work/build-contract.txt")"
contract_arm="$(ls -t target/aarch64-unknown-linux-gnu/release/deps/contract-* 2>/dev/null | grep -v '\.d$' | head -n 1)"
contract_x86="$(ls -t target/release/deps/contract-* 2>/dev/null | grep -v '\.d$' | head -n 1)"
# (the newest of each: an older build may be left in deps/)
if [ -n "$contract_arm" ] && [ -n "$contract_x86" ]; then
    if "$contract_x86" -q >"$work/contract-x86.txt" 2>&1 && run_arm "$contract_arm" -q --skip dead_subscriber_does_not_block_and_is_cleaned_up >"$work/contract-arm.txt" 2>&1; then
        ok "ipc contract test (sizes, alignments, offsets) passes on x86_64 and on aarch64 under qemu ($(grep -o '[0-9]* passed' "$work/contract-arm.txt"))"
    else
        bad "ipc contract test: $(tail -n 5 "$work"/contract-*.txt)"
    fi
else
    bad "ipc contract test binaries missing (ops/test builds them: cargo test --release -p ipc --test contract --no-run [--target aarch64-unknown-linux-gnu])"
fi

# 2. npidd (arm64) --version under qemu.
v="$(run_arm "$npidd" --version 2>&1)"
if [[ "$v" == npidd* ]]; then ok "arm64 npidd runs under qemu: $v"; else bad "arm64 npidd --version: $v"; fi

# 3. The daemon against the x86 dxl-sim.
link="$work/ttyDXL"
"$sim_bin" --link "$link" --config config/sim/wrist.toml >"$work/sim.out" 2>"$work/sim.err" &
pids+=($!)
for _ in $(seq 100); do grep -q '^link=' "$work/sim.out" 2>/dev/null && break; sleep 0.1; done
simctl() { python3 - "$link.ctl" "$1" <<'EOF'
import socket, sys
s = socket.socket(socket.AF_UNIX); s.settimeout(5); s.connect(sys.argv[1])
s.sendall((sys.argv[2] + "\n").encode()); print(s.makefile().readline().strip())
EOF
}
prefix="qemu-$$"
cat >"$work/npidd.toml" <<EOF
[bus]
port = "$link"
baud = 1000000
return_delay = 0
# Emulation: a long Bus Watchdog (127 x 20 ms) and reply margin, many tolerated errors.
bus_watchdog = 127
reply_margin_ms = 200.0
max_consecutive_errors = 50

[loop]
rt_priority = 80
max_consecutive_overruns = 200

[ipc]
prefix = "$prefix"
lock_dir = "$work/locks"

[state]
trip_file = "$work/trip.json"

[[joint]]
name = "wrist"
id = 6
model = "XM430-W350"
controller = "$PWD/config/headline.toml"
EOF
start=$(date +%s.%N)
prlimit --rtprio=0:0 --memlock=0:0 \
    setpriv --inh-caps=-all --bounding-set=-sys_nice,-ipc_lock -- \
    "$qemu" -L /usr/aarch64-linux-gnu "$npidd" --config "$work/npidd.toml" --run-on-start \
    >"$work/npidd.out" 2>"$work/npidd.err" &
npid_pid=$!
pids+=($npid_pid)

state=""
for _ in $(seq 240); do
    state="$("$ctl_bin" --ipc-prefix "$prefix" --timeout 2 status --json 2>/dev/null)"
    if python3 -c 'import json,sys; d=json.loads(sys.argv[1]); sys.exit(0 if d.get("run_state")=="Running" else 1)' "$state" 2>/dev/null; then break; fi
    kill -0 $npid_pid 2>/dev/null || break
    sleep 0.5
done
reached=$(date +%s.%N)
if python3 -c 'import json,sys; d=json.loads(sys.argv[1]); sys.exit(0 if d.get("run_state")=="Running" else 1)' "$state" 2>/dev/null; then
    ok "arm64 npidd reached running under qemu in $(awk -v a="$start" -v b="$reached" 'BEGIN{printf "%.1f", b-a}') s (emulated; not a timing figure)"
else
    bad "arm64 npidd did not reach running; status: ${state:0:300}; npidd: $(tail -n 5 "$work/npidd.err")"
fi
grep -q 'SCHED_OTHER\|refused' "$work/npidd.err" && ok "the emulated npidd says it runs without SCHED_FIFO/mlockall: $(grep -m1 -o 'real-time: .*' "$work/npidd.err" | cut -c1-120)" \
    || bad "no real-time refusal warning from the emulated npidd: $(grep -m3 'real-time\|control thread' "$work/npidd.err")"

# 4. Samples read by the x86 client: 5 s of `npidctl watch` lines, in order, no lost samples,
# and the position it reads equals the virtual device's true one.
"$ctl_bin" --ipc-prefix "$prefix" watch --lines --for 5 --interval 0.5 >"$work/watch.txt" 2>"$work/watch.err"
n=$(grep -c 'joint=wrist\|wrist' "$work/watch.txt" || true)
echo "    npidctl watch (x86), last line: $(tail -n 1 "$work/watch.txt" | cut -c1-200)"
if [ "$n" -ge 5 ]; then ok "the x86 npidctl read $n refreshes of the arm64 daemon's samples"; else bad "npidctl watch: $(head -c 300 "$work/watch.txt") $(head -c 300 "$work/watch.err")"; fi
python3 - "$work/watch.txt" <<'EOF' && ok "no lost samples in the x86 client's view (seq gaps = 0)" || bad "lost samples or unreadable watch lines"
import re, sys
lines = [l for l in open(sys.argv[1]) if "wrist" in l]
lost = [int(m.group(1)) for l in lines for m in [re.search(r"\blost=(\d+)", l)] if m]
sys.exit(0 if lines and lost and max(lost) == 0 else 1)
EOF
status="$("$ctl_bin" --ipc-prefix "$prefix" status --json 2>/dev/null)"
truth="$(simctl "state 6")"
python3 - "$status" "$truth" <<'EOF' && ok "the sample the x86 client reads matches the device's true position ($truth)" || bad "sample vs device: $status | $truth"
import json, math, sys
d = json.loads(sys.argv[1])
truth = dict(kv.split("=") for kv in sys.argv[2].split()[1:] if "=" in kv)
j = d["joints"][0] if isinstance(d.get("joints"), list) else list(d["joints"].values())[0]
q_deg = j.get("q_deg")
q_true = math.degrees(float(truth["q_rad"]))
# The sample is up to a few periods old under emulation: 2 degrees is far from any layout error.
sys.exit(0 if q_deg is not None and abs(q_deg - q_true) < 2.0 else 1)
EOF

# 5. SIGTERM: exit 0, and the device is safe (torque off, goal current 0, Bus Watchdog 0).
t0=$(date +%s.%N)
kill -TERM $npid_pid
code=""
for _ in $(seq 300); do kill -0 $npid_pid 2>/dev/null || break; sleep 0.1; done
if kill -0 $npid_pid 2>/dev/null; then bad "arm64 npidd did not exit within 30 s of SIGTERM"; else wait $npid_pid; code=$?; fi
t1=$(date +%s.%N)
[ "$code" = 0 ] && ok "arm64 npidd exited 0 on SIGTERM in $(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.1f", b-a}') s" || bad "arm64 npidd exit code on SIGTERM: $code; $(tail -n 3 "$work/npidd.err")"
torque="$(simctl "get 6 64 1")"; goal="$(simctl "get 6 102 2")"; wd="$(simctl "get 6 98 1")"
if [ "$torque" = "ok 00" ] && [ "$goal" = "ok 0000" ] && [ "$wd" = "ok 00" ]; then
    ok "safe after SIGTERM: torque $torque, goal $goal, bus watchdog $wd"
else
    bad "not safe after SIGTERM: torque $torque, goal $goal, bus watchdog $wd"
fi
grep -q 'termios2 ioctl is not available' "$work/npidd.err" && echo "    (the port was configured by the termios fallback: qemu-user lacks TCGETS2)"

echo "$pass passed, $fail failed"
[ "$fail" -eq 0 ]
