"""Our TPE against Optuna's TPESampler and random search on the same twin objective.

Arms (serial, one worker, the same seeds):
  ours    `npid-tuner run STUDY --workers 1 --trials N --seed S` (our TPE: multivariate,
          constant liar on (no effect serially), n_startup_trials 10, n_ei_candidates 24)
  optuna  optuna.samplers.TPESampler(seed=S) with Optuna 5.1's defaults: multivariate (the
          default for one objective), constant_liar True (no effect serially),
          n_startup_trials 10, n_ei_candidates 24; each trial's objective is
          `npid-tuner eval STUDY --params JSON` (the same twin run and score, in a subprocess)
  random  `npid-tuner run` with the study's sampler switched to random

Prints median and IQR of the best J after trials 24 and N, the one-sided Mann-Whitney p for
"Optuna better than ours" (normal approximation with tie correction), time per suggestion and
trials per second; writes per-seed rows to OUT/bench.csv. Not a test (DECISIONS.md).

usage: tuner_vs_optuna.py TUNER STUDY OUT [--seeds 30] [--trials 79] [--jobs 2]
"""

import argparse
import concurrent.futures as cf
import csv
import json
import math
import os
import pathlib
import re
import statistics
import subprocess
import tempfile
import time
import tomllib

import optuna

optuna.logging.set_verbosity(optuna.logging.WARNING)


def best_curve(values):
    out, b = [], math.inf
    for v in values:
        if v is not None and v < b:
            b = v
        out.append(b)
    return out


def journal_values(journal, name):
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    st = optuna.load_study(study_name=name, storage=JournalStorage(JournalFileBackend(str(journal))))
    return [t.value if t.state == optuna.trial.TrialState.COMPLETE else None for t in st.trials]


def run_ours(tuner, study, seed, trials, tmp):
    journal = pathlib.Path(tmp) / f"{pathlib.Path(study).stem}-{seed}.log"
    t0 = time.perf_counter()
    r = subprocess.run(
        [tuner, "run", str(study), "--storage", f"journal:{journal}", "--workers", "1",
         "--trials", str(trials), "--seed", str(seed), "--quiet"],
        capture_output=True, text=True, check=True,
    )
    wall = time.perf_counter() - t0
    ms = float(re.search(r"([0-9.]+) ms per suggestion", r.stdout).group(1))
    name = tomllib.loads(pathlib.Path(study).read_text()).get("name", pathlib.Path(study).stem)
    return journal_values(journal, name), ms, wall


def run_optuna(tuner, study, seed, trials, _tmp):
    space = tomllib.loads(pathlib.Path(study).read_text())["space"]
    s = optuna.create_study(direction="minimize", sampler=optuna.samplers.TPESampler(seed=seed))
    values, suggest_s = [], 0.0
    t0 = time.perf_counter()
    for _ in range(trials):
        ts = time.perf_counter()
        trial = s.ask()
        params = {k: trial.suggest_float(k, v["low"], v["high"], log=v.get("log", False)) for k, v in space.items()}
        suggest_s += time.perf_counter() - ts
        r = subprocess.run([tuner, "eval", str(study), "--params", json.dumps(params)],
                           capture_output=True, text=True, check=True)
        out = json.loads(r.stdout)
        if out["state"] == "COMPLETE":
            s.tell(trial, out["J"])
            values.append(out["J"])
        else:
            s.tell(trial, state=optuna.trial.TrialState.FAIL)
            values.append(None)
    return values, suggest_s * 1e3 / trials, time.perf_counter() - t0


def mann_whitney_less(x, y):
    """One-sided p for H1: x tends to be smaller than y (normal approximation, ties corrected)."""
    pooled = sorted((v, i) for i, v in enumerate(list(x) + list(y)))
    ranks = [0.0] * len(pooled)
    i, tie_term = 0, 0.0
    while i < len(pooled):
        j = i
        while j + 1 < len(pooled) and pooled[j + 1][0] == pooled[i][0]:
            j += 1
        for k in range(i, j + 1):
            ranks[pooled[k][1]] = (i + j) / 2 + 1
        t = j - i + 1
        tie_term += t**3 - t
        i = j + 1
    n1, n2 = len(x), len(y)
    u1 = sum(ranks[:n1]) - n1 * (n1 + 1) / 2
    mu = n1 * n2 / 2
    n = n1 + n2
    sigma = math.sqrt(n1 * n2 / 12 * ((n + 1) - tie_term / (n * (n - 1))))
    z = (u1 - mu + 0.5) / sigma  # continuity correction toward H0
    return 0.5 * math.erfc(-z / math.sqrt(2))


def iqr(v):
    q = statistics.quantiles(v, n=4)
    return q[0], q[2]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("tuner")
    ap.add_argument("study")
    ap.add_argument("out")
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--trials", type=int, default=79)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    random_study = out / "random-study.toml"
    text = pathlib.Path(a.study).read_text()
    base_dir = pathlib.Path(a.study).resolve().parent
    text = re.sub(r'^base = "(.*)"', lambda m: f'base = "{(base_dir / m.group(1)).resolve()}"', text, flags=re.M)
    text = re.sub(r"\[sampler\][^\[]*", '[sampler]\nkind = "random"\n\n', text, count=1)
    random_study.write_text(text)
    arms = {
        "ours": (run_ours, a.study),
        "optuna": (run_optuna, a.study),
        "random": (run_ours, str(random_study)),
    }
    seeds = list(range(1, a.seeds + 1))
    rows, results = [], {k: {} for k in arms}
    with tempfile.TemporaryDirectory() as tmp, cf.ProcessPoolExecutor(a.jobs) as pool:
        futs = {}
        # Arms alternate seed by seed, so load on the shared machine hits them alike.
        for s in seeds:
            for arm, (fn, study) in arms.items():
                futs[pool.submit(fn, a.tuner, study, s, a.trials, tmp)] = (arm, s)
        for f in cf.as_completed(futs):
            arm, s = futs[f]
            values, ms, wall = f.result()
            curve = best_curve(values)
            results[arm][s] = (curve, ms, wall)
            rows.append({"arm": arm, "seed": s, "best_24": curve[min(23, len(curve) - 1)],
                         f"best_{a.trials}": curve[-1], "ms_per_suggestion": ms,
                         "trials_per_s": len(values) / wall})
    rows.sort(key=lambda r: (r["arm"], r["seed"]))
    with open(out / "bench.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [f"study {a.study}, {a.trials} trials, {a.seeds} seeds per arm, serial",
             f"{'arm':<8}{'best J @24 median [IQR]':>30}{f'best J @{a.trials} median [IQR]':>30}"
             f"{'ms/suggestion':>15}{'trials/s':>10}"]
    for arm in arms:
        r = results[arm]
        b24 = [r[s][0][min(23, a.trials - 1)] for s in seeds]
        bN = [r[s][0][-1] for s in seeds]
        ms = statistics.median(r[s][1] for s in seeds)
        tps = statistics.median(a.trials / r[s][2] for s in seeds)
        fmt = lambda v: f"{statistics.median(v):.4f} [{iqr(v)[0]:.4f}, {iqr(v)[1]:.4f}]"
        lines.append(f"{arm:<8}{fmt(b24):>30}{fmt(bN):>30}{ms:>15.3f}{tps:>10.2f}")
    for at, idx in ((min(24, a.trials), min(23, a.trials - 1)), (a.trials, -1)):
        ours = [results["ours"][s][0][idx] for s in seeds]
        opt = [results["optuna"][s][0][idx] for s in seeds]
        p = mann_whitney_less(opt, ours)
        ratio = statistics.median(ours) / statistics.median(opt)
        lines.append(f"@{at}: median(ours)/median(optuna) = {ratio:.4f}; one-sided Mann-Whitney p "
                     f"(Optuna better) = {p:.3f}; non-inferior (within 5 %, p >= 0.05): "
                     f"{ratio <= 1.05 and p >= 0.05}")
    text = "\n".join(lines)
    (out / "summary.txt").write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
