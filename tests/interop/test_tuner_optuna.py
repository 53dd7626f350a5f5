"""npid-tuner's journal against the real Optuna 5.1 and optuna-dashboard 0.21 (pinned in
requirements.txt): Optuna loads and continues our studies, we continue Optuna's, the dashboard
lists them, and a Python worker and two npid-tuner workers share one journal file.

Trials are short (the Stage-A study with 3 s of virtual time per trial)."""

import json
import os
import pathlib
import socket
import subprocess
import sys
import time
import tomllib
import urllib.request

import optuna
import pytest
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend

ROOT = pathlib.Path(__file__).resolve().parents[2]
optuna.logging.set_verbosity(optuna.logging.WARNING)


def tuner_binary():
    path = os.environ.get("NPID_TUNER") or str(ROOT / "target" / "debug" / "npid-tuner")
    if not os.path.exists(path):
        pytest.fail(f"npid-tuner not built at {path}: run `cargo build -p tuner` (or set NPID_TUNER)")
    return path


@pytest.fixture
def study_file(tmp_path):
    """config/studies/stage-a.toml with 3 s trials and its base path made absolute."""
    text = (ROOT / "config" / "studies" / "stage-a.toml").read_text()
    text = text.replace('base = "../trials/', f'base = "{ROOT}/config/trials/')
    text = text.replace("duration = 60.0", "duration = 3.0")
    p = tmp_path / "short.toml"
    p.write_text(text)
    return p


def space(study_file):
    s = tomllib.loads(pathlib.Path(study_file).read_text())["space"]
    return {name: (spec["low"], spec["high"]) for name, spec in s.items()}


def run_tuner(study_file, journal, *args, check=True):
    cmd = [tuner_binary(), "run", str(study_file), "--storage", f"journal:{journal}", "--quiet", *args]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    if check:
        assert r.returncode == 0, r.stderr
    return r


def load(journal, name="stage-a"):
    return optuna.load_study(study_name=name, storage=JournalStorage(JournalFileBackend(str(journal))))


def check_records(journal):
    """Every line is one complete record (Python's json reads bare NaN/Infinity as Optuna does)."""
    lines = pathlib.Path(journal).read_text().split("\n")
    assert lines[-1] == "", "the journal does not end with a complete line"
    recs = [json.loads(line) for line in lines[:-1]]
    for r in recs:
        assert isinstance(r["op_code"], int) and isinstance(r["worker_id"], str)
        if r["op_code"] in (8, 9):
            key = "user_attr" if r["op_code"] == 8 else "system_attr"
            assert len(r[key]) == 1, r
    return recs


def test_optuna_loads_our_study_and_its_tpe_continues_it(tmp_path, study_file):
    journal = tmp_path / "ours.log"
    run_tuner(study_file, journal, "--trials", "12", "--workers", "2", "--seed", "3")
    check_records(journal)
    study = load(journal)
    assert study.direction == optuna.study.StudyDirection.MINIMIZE
    trials = study.trials
    assert [t.number for t in trials] == list(range(12))
    bounds = space(study_file)
    for t in trials:
        assert t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
        assert set(t.params) == set(bounds)
        for name, v in t.params.items():
            lo, hi = bounds[name]
            assert lo <= v <= hi
            assert isinstance(t.distributions[name], optuna.distributions.FloatDistribution)
        assert t.user_attrs["source"] == "twin"
        if t.state == optuna.trial.TrialState.COMPLETE:
            assert t.value == pytest.approx(t.user_attrs["J"]) or t.value >= 1e6
            assert t.user_attrs["samples"] == 72 and isinstance(t.user_attrs["samples"], int)
            assert t.user_attrs["mae_deg"] > 0
            assert t.datetime_complete is not None
    # `npid-tuner best` agrees with Optuna's best trial.
    best = json.loads(
        subprocess.run(
            [tuner_binary(), "best", str(study_file), "--storage", f"journal:{journal}"],
            capture_output=True, text=True, check=True,
        ).stdout
    )
    assert best["number"] == study.best_trial.number
    assert best["value"] == study.best_value

    # Optuna's own TPE continues the study, on the same distributions.
    study.sampler = optuna.samplers.TPESampler(seed=1)

    def objective(trial):
        return sum(trial.suggest_float(n, lo, hi) for n, (lo, hi) in bounds.items())

    study.optimize(objective, n_trials=3)
    assert [t.number for t in study.trials] == list(range(15))
    # ... and we continue after Optuna: trial numbers go on, our reader accepts its records.
    run_tuner(study_file, journal, "--trials", "2", "--workers", "1")
    again = load(journal)
    assert [t.number for t in again.trials] == list(range(17))
    assert again.trials[16].user_attrs["source"] == "twin"


def test_a_journal_written_by_optuna_resumes_in_ours(tmp_path, study_file):
    journal = tmp_path / "optuna.log"
    storage = JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.create_study(study_name="stage-a", storage=storage, direction="minimize")
    bounds = space(study_file)

    def objective(trial):
        x = [trial.suggest_float(n, lo, hi) for n, (lo, hi) in bounds.items()]
        trial.set_user_attr("non_finite", float("inf"))
        trial.set_user_attr("nan", float("nan"))
        if trial.number == 3:
            raise RuntimeError("a failed trial")
        return sum(x)

    study.optimize(objective, n_trials=12, catch=(RuntimeError,))
    text = journal.read_text()
    assert "Infinity" in text and "NaN" in text  # Optuna's bare tokens, which we must read
    r = run_tuner(study_file, journal, "--trials", "3", "--workers", "1")
    assert "3 trials finished" in r.stdout, r.stdout
    resumed = load(journal)
    assert [t.number for t in resumed.trials] == list(range(15))
    assert resumed.trials[3].state == optuna.trial.TrialState.FAIL
    ours = resumed.trials[12:]
    assert all(t.user_attrs["source"] == "twin" for t in ours)
    assert all(set(t.params) == set(bounds) for t in ours)
    show = subprocess.run(
        [tuner_binary(), "show", "--storage", f"journal:{journal}", "--study-name", "stage-a"],
        capture_output=True, text=True, check=True,
    ).stdout
    assert "study stage-a: 15 trials" in show


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_optuna_dashboard_lists_our_study(tmp_path, study_file):
    journal = tmp_path / "dash.log"
    run_tuner(study_file, journal, "--trials", "3", "--workers", "1")
    port = free_port()
    dash = pathlib.Path(sys.executable).parent / "optuna-dashboard"
    proc = subprocess.Popen(
        [str(dash), str(journal), "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        deadline = time.time() + 30
        body = None
        while time.time() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies", timeout=2) as r:
                    body = json.loads(r.read())
                break
            except OSError:
                if proc.poll() is not None:
                    pytest.fail(f"optuna-dashboard exited: {proc.stdout.read()}")
                time.sleep(0.2)
        assert body is not None, "optuna-dashboard did not answer within 30 s"
        names = [s["study_name"] for s in body["study_summaries"]]
        assert names == ["stage-a"]
        summary = body["study_summaries"][0]
        sid = summary["study_id"]
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies/{sid}", timeout=5) as r:
            detail = json.loads(r.read())
        assert len(detail["trials"]) == 3
    finally:
        proc.terminate()
        proc.wait(timeout=10)


PY_WORKER = r"""
import sys, time, optuna
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
optuna.logging.set_verbosity(optuna.logging.WARNING)
journal, n = sys.argv[1], int(sys.argv[2])
bounds = eval(sys.argv[3])
storage = JournalStorage(JournalFileBackend(journal))
study = optuna.create_study(study_name="stage-a", storage=storage, load_if_exists=True,
                            sampler=optuna.samplers.TPESampler(seed=7))
def objective(trial):
    x = [trial.suggest_float(k, lo, hi) for k, (lo, hi) in bounds.items()]
    time.sleep(0.1)
    return sum(x)
study.optimize(objective, n_trials=n)
"""


def test_python_and_two_tuner_workers_share_one_journal(tmp_path, study_file):
    journal = tmp_path / "shared.log"
    bounds = space(study_file)
    py = subprocess.Popen(
        [sys.executable, "-c", PY_WORKER, str(journal), "16", repr(bounds)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    # Start the tuner once the Python worker is inside its first trial, so the writers overlap.
    deadline = time.time() + 60
    while time.time() < deadline:
        if journal.exists() and '"op_code":4' in journal.read_text():
            break
        assert py.poll() is None, py.stderr.read()
        time.sleep(0.02)
    tuner = subprocess.Popen(
        [tuner_binary(), "run", str(study_file), "--storage", f"journal:{journal}",
         "--trials", "24", "--workers", "2", "--quiet"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    out, err = tuner.communicate(timeout=300)
    assert tuner.returncode == 0, err
    pout, perr = py.communicate(timeout=300)
    assert py.returncode == 0, perr
    recs = check_records(journal)
    assert sum(1 for r in recs if r["op_code"] == 0) == 1, "the study was created once"
    study = load(journal)
    numbers = [t.number for t in study.trials]
    assert numbers == list(range(40)), numbers
    assert all(t.state.is_finished() for t in study.trials)
    sources = [t.user_attrs.get("source") for t in study.trials]
    assert sources.count("twin") == 24 and sources.count(None) == 16
    creators = [r["worker_id"] for r in recs if r["op_code"] == 4]
    assert len(set(creators)) == 3, set(creators)
    # The writers really interleaved: Python created trials both before and after the tuner's.
    python_id = creators[0]
    ours = [i for i, w in enumerate(creators) if w != python_id]
    assert any(w == python_id for w in creators[ours[-1]:]), "Python finished before the tuner started"
    for t in study.trials:
        assert set(t.params) == set(bounds), t.number
