"""Fixtures: a dxl-sim process on a private PTY link, and its control socket."""

import os
import pathlib
import signal
import socket
import subprocess
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def dxl_sim_binary():
    path = os.environ.get("DXL_SIM") or str(ROOT / "target" / "debug" / "dxl-sim")
    if not os.path.exists(path):
        pytest.fail(f"dxl-sim not built at {path}: run `cargo build --workspace` (or set DXL_SIM)")
    return path


class Sim:
    def __init__(self, tmp_path, *args):
        self.link = str(tmp_path / "ttyDXL")
        cmd = [dxl_sim_binary(), "--link", self.link, "--baud", "1000000", *args]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline().strip()
        if not line.startswith("link="):
            self.proc.kill()
            raise RuntimeError(f"dxl-sim did not start: {line!r} {self.proc.stderr.read()}")
        self.pty = dict(kv.split("=", 1) for kv in line.split())["pty"]

    def ctl(self, command):
        with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
            s.settimeout(5)
            s.connect(self.link + ".ctl")
            s.sendall((command + "\n").encode())
            buf = b""
            while not buf.endswith(b"\n"):
                chunk = s.recv(4096)
                if not chunk:
                    break
                buf += chunk
        return buf.decode().strip()

    def get(self, dxl_id, addr, length):
        reply = self.ctl(f"get {dxl_id} {addr} {length}")
        assert reply.startswith("ok "), reply
        return bytes.fromhex(reply[3:])

    def stop(self):
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


@pytest.fixture
def sim(tmp_path):
    s = Sim(tmp_path, "--id", "6", "--id", "7", "--model", "XM430-W350")
    yield s
    s.stop()
    assert s.proc.returncode == 0, s.proc.stderr.read()
    assert not os.path.lexists(s.link), "dxl-sim left its link behind"
