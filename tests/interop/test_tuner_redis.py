"""npid-tuner on Redis (Optuna's JournalRedisBackend layout) against the real Optuna 5.1 and
redis-py: Optuna reads and continues our study, a Python worker and two npid-tuner workers
share one Redis study, and a Redis server that goes away mid-campaign gives a clear error and
loses nothing already stored. redis-server (Debian's package) is started on 127.0.0.1 only."""

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import time

import optuna
import pytest
import redis
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalRedisBackend

from test_tuner_optuna import PY_WORKER, space, study_file, tuner_binary  # noqa: F401

optuna.logging.set_verbosity(optuna.logging.WARNING)


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RedisServer:
    def __init__(self, tmp_path, port=None):
        exe = os.environ.get("REDIS_SERVER") or shutil.which("redis-server")
        if not exe:
            pytest.fail("redis-server not installed: apt-get install redis-server (ops/test does it)")
        self.exe, self.dir = exe, tmp_path / "redis"
        self.dir.mkdir(exist_ok=True)
        self.port = port or free_port()
        self.start()

    def start(self):
        # Append-only file with fsync on every write: a killed server comes back with its data.
        self.proc = subprocess.Popen(
            [self.exe, "--bind", "127.0.0.1", "--port", str(self.port), "--dir", str(self.dir),
             "--save", "", "--appendonly", "yes", "--appendfsync", "always", "--protected-mode", "yes"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        deadline = time.time() + 20
        while time.time() < deadline:
            try:
                if redis.Redis(host="127.0.0.1", port=self.port).ping():
                    return
            except redis.exceptions.ConnectionError:
                time.sleep(0.05)
        raise RuntimeError(f"redis-server did not start: {self.proc.stdout.read()}")

    @property
    def url(self):
        return f"redis://127.0.0.1:{self.port}"

    def kill(self):
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            self.proc.wait(timeout=10)


@pytest.fixture
def server(tmp_path):
    s = RedisServer(tmp_path)
    yield s
    s.stop()


def load(url, prefix=""):
    return optuna.load_study(study_name="stage-a", storage=JournalStorage(JournalRedisBackend(url, prefix=prefix)))


def run_tuner(study_file, url, *args, check=True):
    r = subprocess.run(
        [tuner_binary(), "run", str(study_file), "--storage", url, "--quiet", *args],
        capture_output=True, text=True, timeout=300,
    )
    if check:
        assert r.returncode == 0, r.stderr
    return r


def records(url, prefix=""):
    r = redis.Redis.from_url(url)
    n = int(r.get(f"{prefix}:log_number"))
    return [json.loads(r.get(f"{prefix}:log:{i}")) for i in range(n + 1)]


def test_optuna_reads_and_continues_our_redis_study(server, study_file):
    run_tuner(study_file, server.url, "--trials", "11", "--workers", "2")
    recs = records(server.url)
    assert recs[0]["op_code"] == 0 and recs[0]["study_name"] == "stage-a"
    study = load(server.url)
    assert [t.number for t in study.trials] == list(range(11))
    assert all(t.user_attrs["source"] == "twin" for t in study.trials)
    bounds = space(study_file)
    study.sampler = optuna.samplers.TPESampler(seed=2)
    study.optimize(lambda t: sum(t.suggest_float(n, lo, hi) for n, (lo, hi) in bounds.items()), n_trials=2)
    run_tuner(study_file, server.url, "--trials", "2", "--workers", "1")
    again = load(server.url)
    assert [t.number for t in again.trials] == list(range(15))
    # A prefix keeps studies apart on one server, as Optuna's prefix does.
    run_tuner(study_file, server.url, "--trials", "1", "--workers", "1", "--redis-prefix", "robot2")
    assert len(load(server.url, prefix="robot2").trials) == 1
    assert len(load(server.url).trials) == 15


def test_python_and_two_tuner_workers_share_one_redis_study(server, study_file):
    bounds = space(study_file)
    worker = PY_WORKER.replace(
        "from optuna.storages.journal import JournalFileBackend",
        "from optuna.storages.journal import JournalRedisBackend",
    ).replace("JournalStorage(JournalFileBackend(journal))", "JournalStorage(JournalRedisBackend(journal))")
    py = subprocess.Popen([sys.executable, "-c", worker, server.url, "16", repr(bounds)],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    r = redis.Redis.from_url(server.url)
    deadline = time.time() + 60
    while time.time() < deadline:
        n = r.get(":log_number")
        if n is not None and any(b'"op_code": 4' in (r.get(f":log:{i}") or b"") for i in range(int(n) + 1)):
            break
        assert py.poll() is None, py.stderr.read()
        time.sleep(0.02)
    run_tuner(study_file, server.url, "--trials", "24", "--workers", "2")
    _, perr = py.communicate(timeout=300)
    assert py.returncode == 0, perr
    recs = records(server.url)
    study = load(server.url)
    assert [t.number for t in study.trials] == list(range(40))
    assert all(t.state.is_finished() for t in study.trials)
    creators = [x["worker_id"] for x in recs if x["op_code"] == 4]
    assert len(set(creators)) == 3
    ours = [i for i, w in enumerate(creators) if w != creators[0]]
    assert any(w == creators[0] for w in creators[ours[-1]:]), "the writers did not interleave"


def test_unreachable_redis_is_a_clear_error(study_file):
    r = run_tuner(study_file, f"redis://127.0.0.1:{free_port()}", "--trials", "1", check=False)
    assert r.returncode == 2
    assert "cannot connect" in r.stderr and "127.0.0.1" in r.stderr, r.stderr


def test_redis_going_away_mid_campaign_loses_nothing_stored(tmp_path, study_file):
    server = RedisServer(tmp_path)
    try:
        long_study = tmp_path / "long.toml"
        long_study.write_text(pathlib.Path(study_file).read_text().replace("duration = 3.0", "duration = 60.0"))
        tuner = subprocess.Popen(
            [tuner_binary(), "run", str(long_study), "--storage", server.url, "--trials", "500",
             "--workers", "1", "--quiet"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        r = redis.Redis.from_url(server.url)
        deadline = time.time() + 120
        while time.time() < deadline:
            n = r.get(":log_number")
            if n is not None and int(n) > 60:
                break
            time.sleep(0.05)
        before = records(server.url)
        server.kill()
        _, err = tuner.communicate(timeout=120)
        assert tuner.returncode == 2, err
        assert f"redis 127.0.0.1:{server.port}" in err and "connection" in err, err
        # The server comes back with everything that was acknowledged; `run` resumes the study and
        # fails the trial the dead process left RUNNING.
        server.start()
        after = records(server.url)
        assert after[: len(before)] == before
        run_tuner(study_file, server.url, "--trials", "2", "--workers", "1")
        study = load(server.url)
        numbers = [t.number for t in study.trials]
        assert numbers == list(range(len(numbers)))
        assert all(t.state.is_finished() for t in study.trials), [t.state for t in study.trials]
        interrupted = [t for t in study.trials if t.user_attrs.get("fail_reason", "").startswith("interrupted")]
        # Zero when the connection broke between trials, one when it broke inside one.
        assert len(interrupted) <= 1
    finally:
        server.stop()
