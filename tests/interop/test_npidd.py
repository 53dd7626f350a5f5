"""npidd's state service read with iceoryx2's Python package through clients/python/npid_ipc.py,
against the real daemon and dxl-sim (each test with its own link and IPC prefix)."""

import json
import os
import subprocess
import sys
import time

import pytest

from conftest import ROOT, Sim


def binary(name):
    path = os.path.join(os.environ.get("CARGO_TARGET_DIR") or str(ROOT / "target"), "debug", name)
    if not os.path.exists(path):
        pytest.fail(f"{name} not built at {path}: run `cargo build --workspace`")
    return path


@pytest.fixture
def daemon(tmp_path):
    sim = Sim(tmp_path, "--config", str(ROOT / "config" / "sim" / "wrist.toml"))
    prefix = f"py-npidd-{os.getpid()}"
    cfg = tmp_path / "npidd.toml"
    cfg.write_text(
        f"""[bus]
port = "{sim.link}"
baud = 1000000
reply_margin_ms = 40.0
[loop]
max_consecutive_overruns = 50
[state]
trip_file = "{tmp_path / 'trip.json'}"
[[joint]]
name = "wrist"
id = 6
model = "XM430-W350"
controller = "{ROOT / 'config' / 'headline.toml'}"
"""
    )
    proc = subprocess.Popen([binary("npidd"), "--config", str(cfg), "--ipc-prefix", prefix, "--run-on-start"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    yield prefix, sim, proc
    proc.terminate()
    try:
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, proc.stderr.read()
    assert sim.get(6, 64, 1) == b"\x00", "SIGTERM left the torque on"
    sim.stop()


def read_states(prefix, count, joint=None):
    cmd = [sys.executable, str(ROOT / "clients" / "python" / "npid_ipc.py"), "state", "--prefix", prefix, "--count", str(count)]
    if joint:
        cmd += ["--joint", joint]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return [json.loads(line) for line in out.stdout.splitlines()]


def test_state_stream_of_the_real_daemon(daemon):
    prefix, sim, _ = daemon
    # Wait until the run is under way (pre-centring first).
    deadline = time.time() + 40
    while True:
        s = read_states(prefix, 1)[0]
        if s["run_state"] == "Running":
            break
        assert time.time() < deadline, f"never running: {s}"
        time.sleep(0.5)
    states = read_states(prefix, 12, joint="wrist")
    assert len(states) == 12
    for a, b in zip(states, states[1:]):
        assert b["seq"] == a["seq"] + 1
    s = states[-1]
    for field in ("q_ref_rad", "q_rad", "e_rad", "psi", "kappa_delta", "zeta", "psi_hat_norm", "u_cmd",
                  "goal_current_raw", "goal_current_register", "present_current_raw", "wake_lateness_ns",
                  "cycle_time_ns", "bus_time_ns", "trip_reason", "run_id"):
        assert field in s, field
    assert s["run_state"] == "Running"
    assert s["trip_reason"] == "None"
    assert s["run_id"] >= 1
    assert isinstance(s["saturated"], int)
    assert abs(s["e_rad"]) < 0.1
    assert 0.5 < s["zeta"] < 1.6
