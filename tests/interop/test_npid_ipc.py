"""Interop of the IPC contract with iceoryx2's Python package (0.10.0): the Python mirror
clients/python/npid_ipc.py, as a script and as a module, against the Rust example
`fake_daemon` (daemon/ipc/examples/fake_daemon.rs), which publishes State at 100 Hz.

Builds nothing: the test command builds all targets first. The example is looked up in
$CARGO_TARGET_DIR (or <repo>/target)/debug/examples/, or taken from $NPID_IPC_FAKE.
"""

import ctypes
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
import uuid

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "clients" / "python" / "npid_ipc.py"
sys.path.insert(0, str(SCRIPT.parent))

import npid_ipc  # noqa: E402

iox2 = pytest.importorskip("iceoryx2")


def fake_daemon_binary():
    path = os.environ.get("NPID_IPC_FAKE")
    if not path:
        target = pathlib.Path(os.environ.get("CARGO_TARGET_DIR") or ROOT / "target")
        path = str(target / "debug" / "examples" / "fake_daemon")
    if not os.path.exists(path):
        pytest.fail(f"fake_daemon not built at {path}: run `cargo build --workspace --all-targets`")
    return path


class FakeDaemon:
    def __init__(self, *joints):
        self.prefix = f"npidpy-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        args = [fake_daemon_binary(), "--prefix", self.prefix]
        for j in joints:
            args += ["--joint", j]
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().strip()
        if not line.startswith("ready "):
            self.proc.kill()
            raise RuntimeError(f"fake_daemon did not start: {line!r} {self.proc.stderr.read()}")

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode


@pytest.fixture
def daemon():
    d = FakeDaemon("wrist")
    yield d
    assert d.stop() == 0, d.proc.stderr.read()


def run_script(*args, python=None, timeout=30):
    cmd = [python or sys.executable, str(SCRIPT), *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


STATE_FIELDS = [name for name, _ in npid_ipc.State._fields_ if not name.startswith("_")]
INT_FIELDS = [name for name, t in npid_ipc.State._fields_ if t is not ctypes.c_double]


def check_state_lines(stdout, count):
    lines = [json.loads(line) for line in stdout.splitlines()]
    assert len(lines) == count
    for rec in lines:
        assert list(rec) == STATE_FIELDS, "every field, in the Rust order, nothing else"
        assert rec["run_state"] == "Running"
        assert rec["trip_reason"] == "None"
        assert rec["psi_dot"] is None, "NaN is printed as null"
        for name in ("saturated", "alert", "seq", "goal_current_register", "bus_errors"):
            assert isinstance(rec[name], int) and not isinstance(rec[name], bool), name
        assert isinstance(rec["q_rad"], float)
        assert rec["run_id"] == 1
    seqs = [rec["seq"] for rec in lines]
    assert seqs == list(range(seqs[0], seqs[0] + count)), f"not consecutive: {seqs}"
    return lines


def test_state_script_prints_consecutive_samples_with_every_field(daemon):
    r = run_script("state", "--prefix", daemon.prefix, "--count", "5")
    assert r.returncode == 0, r.stderr
    lines = check_state_lines(r.stdout, 5)
    for rec in lines:
        assert abs(rec["q_ref_rad"] - 2.443) < 0.2  # 140 deg +- 10 deg
        assert rec["t_mono_ns"] > 0


def test_state_script_with_explicit_joint_and_default_first_joint():
    d = FakeDaemon("wrist", "elbow")
    try:
        r = run_script("state", "--prefix", d.prefix, "--joint", "wrist", "--count", "3")
        assert r.returncode == 0, r.stderr
        check_state_lines(r.stdout, 3)
        r = run_script("joints", "--prefix", d.prefix)
        assert r.stdout.split() == ["elbow", "wrist"]
        r = run_script("state", "--prefix", d.prefix, "--count", "2")  # first joint: elbow
        assert r.returncode == 0, r.stderr
        check_state_lines(r.stdout, 2)
    finally:
        assert d.stop() == 0


@pytest.mark.skipif(shutil.which("python3") is None, reason="no python3 on PATH")
def test_state_script_runs_with_plain_python3(daemon):
    """The fixed form `python3 clients/python/npid_ipc.py ...` works even when the system python
    has no iceoryx2 (the script re-executes itself with the repository's .venv)."""
    r = run_script("state", "--prefix", daemon.prefix, "--count", "5", python="python3")
    assert r.returncode == 0, r.stderr
    check_state_lines(r.stdout, 5)


def test_events_script(daemon):
    r = run_script("events", "--prefix", daemon.prefix, "--count", "2")
    assert r.returncode == 0, r.stderr
    events = [json.loads(line) for line in r.stdout.splitlines()]
    assert [e["kind"] for e in events] == ["DaemonStarted", "RunStarted"]
    assert [e["seq"] for e in events] == [1, 2]
    assert events[0]["detail"] == "fake_daemon"
    assert events[0]["joint"] == 255
    assert events[0]["value"] is None
    assert set(events[0]) == {n for n, _ in npid_ipc.Event._fields_ if not n.startswith("_")}


def test_state_script_exits_1_when_the_service_is_absent():
    t = time.monotonic()
    r = run_script("state", "--prefix", f"npidpy-absent-{uuid.uuid4().hex[:8]}", "--count", "1",
                   "--timeout", "1")
    assert r.returncode == 1
    assert r.stdout == ""
    assert time.monotonic() - t < 15


def test_ctypes_layout_matches_rust():
    S = npid_ipc.State
    assert ctypes.sizeof(S) == 264 and ctypes.alignment(S) == 8
    # the same offsets as the Rust layout test (daemon/ipc/tests/contract.rs)
    assert S.seq.offset == 0
    assert S.t_run_s.offset == 24
    assert S.goal_current_raw.offset == 200
    assert S.wake_lateness_ns.offset == 208
    assert S.present_velocity_raw.offset == 232
    assert S.bus_errors.offset == 244
    assert S.goal_current_register.offset == 248
    assert S.saturated.offset == 252
    assert S.alert.offset == 255
    assert S.device_goal_current.offset == 256
    assert S.device_torque_enable.offset == 258
    assert S.link.offset == 260 and S.safe.offset == 261
    E = npid_ipc.Event
    assert ctypes.sizeof(E) == 280
    assert E.kind.offset == 32 and E.detail.offset == 40
    assert npid_ipc.State.type_name() == "npid::State.v2"
    assert npid_ipc.Event.type_name() == "npid::Event.v2"


def test_foreign_subscriber_reads_state_with_the_ctypes_type(daemon):
    """iceoryx2's Python package as a plain foreign subscriber of the Rust publisher."""
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    service = (
        node.service_builder(iox2.ServiceName.new(f"{daemon.prefix}/joint/wrist/state"))
        .publish_subscribe(npid_ipc.State)
        .open()
    )
    sub = service.subscriber_builder().create()
    got = []
    deadline = time.monotonic() + 10
    while len(got) < 10 and time.monotonic() < deadline:
        sample = sub.receive()
        if sample is None:
            time.sleep(0.002)
            continue
        s = sample.payload().contents
        got.append((s.seq, s.run_state, s.trip_reason, s.q_ref_rad, s.present_position_raw))
        sample.delete()
    sub.delete()
    assert len(got) == 10
    seqs = [g[0] for g in got]
    assert seqs == list(range(seqs[0], seqs[0] + 10))
    for _, run_state, trip, q_ref, pos in got:
        assert npid_ipc.RUN_STATE[run_state] == "Running"
        assert npid_ipc.TRIP_REASON[trip] == "None"
        assert abs(pos - q_ref * 4096 / (2 * 3.141592653589793)) < 5


def test_a_mismatched_type_is_refused_at_open(daemon):
    """Versioning rule: another type name (or size) for the same service does not connect."""

    class OldState(npid_ipc.State):
        @staticmethod
        def type_name():
            return "npid::State.v0"

    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    with pytest.raises(Exception):
        (
            node.service_builder(iox2.ServiceName.new(f"{daemon.prefix}/joint/wrist/state"))
            .publish_subscribe(OldState)
            .open()
        )
