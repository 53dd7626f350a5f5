#!/usr/bin/env python3
"""Tables for ops/bench/soak.sh: soak_summary.py [--warmup S] PHASE_DIR...

Each PHASE_DIR holds one soak run: proc.tsv (the /proc samples), runs/<run>/summary.json and
samples.csv (npid-logger), trip.json (npidd's trip file, only if a trip was persisted),
supervisor.out, status.json (npidctl status --json at the end), npidd.rc, rate_hz, seconds.

Per run it prints: samples and proven loss; trips from every source; the wake lateness p99 of
each whole minute (from the CSV's wake_lateness_ns), its least-squares slope and the ratio of
the last minute to the first; per process the RSS after the warm-up, at the end, the peak
(VmHWM), the least-squares RSS slope in kB per hour, and the fd and thread counts. Exit 1 if a
run lost samples (or loss is not proven), tripped, or did not finish; the numbers are printed
either way. Trend figures only: on a shared VM absolute numbers mean little.
"""

import argparse
import csv
import glob
import json
import math
import os
import sys


def slope(xs, ys):
    """Least-squares slope of ys over xs (NaN with fewer than 2 distinct xs)."""
    n = len(xs)
    if n < 2:
        return float("nan")
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    if sxx == 0:
        return float("nan")
    return sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx


def pct(v, p):
    """Nearest-rank percentile of a list."""
    if not v:
        return float("nan")
    s = sorted(v)
    k = max(0, min(len(s) - 1, math.ceil(p / 100.0 * len(s)) - 1))
    return s[k]


def read_text(path, default=""):
    try:
        with open(path) as f:
            return f.read().strip()
    except OSError:
        return default


def fmt(x, spec=".1f"):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return format(x, spec)


def phase(d, warmup):
    name = os.path.basename(d.rstrip("/"))
    rate = float(read_text(os.path.join(d, "rate_hz"), "nan"))
    secs = float(read_text(os.path.join(d, "seconds"), "nan"))
    problems = []
    out = []
    out.append(f"## {name}: {rate:g} Hz, {secs:g} s requested")

    # --- the logger's run ---
    sums = sorted(glob.glob(os.path.join(d, "runs", "*", "summary.json")))
    if len(sums) != 1:
        problems.append(f"{len(sums)} logger runs (want 1)")
    summary, csv_path = None, None
    if sums:
        with open(sums[-1]) as f:
            summary = json.load(f)
        csv_path = os.path.join(os.path.dirname(sums[-1]), "samples.csv")
    if summary:
        loss = summary.get("loss", {})
        lost = summary.get("lost")
        end = summary.get("end", {})
        t = summary.get("timing", {})
        out.append(
            f"run: {t.get('samples')} samples received of {loss.get('expected')} expected; "
            f"lost {lost} (proven {loss.get('proven')}, covers {loss.get('covers')}); "
            f"complete {summary.get('complete')}; start {summary.get('start')}; "
            f"end {end.get('cause')} run_state={end.get('run_state')} trip_reason={end.get('trip_reason')}"
        )
        out.append(
            f"daemon counters over the run: skipped_periods +{t.get('skipped_periods')}, bus_errors +{t.get('bus_errors')}"
        )
        if lost != 0:
            problems.append(f"lost = {lost}")
        if not summary.get("complete"):
            problems.append("logger run not complete")
        # The run's clock is the schedule: a skipped period (overrun) takes run time but
        # publishes no sample, so samples + skipped periods make up the requested length.
        expect = rate * secs
        got = (t.get("samples") or 0) + (t.get("skipped_periods") or 0)
        if expect == expect and got < 0.99 * expect:
            problems.append(f"run shorter than requested: {got} samples + skipped periods of {expect:.0f}")
        skipped = t.get("skipped_periods") or 0
        if skipped:
            out.append(f"skipped periods (overruns; no sample, not IPC loss): {skipped} = {100.0 * skipped / max(expect, 1):.2f} % of the periods")
    else:
        problems.append("no logger summary")

    # --- trips, from every source ---
    trips = []
    if os.path.exists(os.path.join(d, "trip.json")):
        trips.append("trip file written: " + read_text(os.path.join(d, "trip.json"))[:200])
    if summary:
        tr = summary.get("end", {}).get("trip_reason")
        if tr not in (None, "None", "none"):
            trips.append(f"logger: run ended with trip_reason {tr}")
        for e in summary.get("events", []):
            k = str(e.get("kind", ""))
            if "trip" in k.lower() or "breach" in k.lower():
                trips.append(f"event {k}: {json.dumps(e)[:160]}")
    sup = read_text(os.path.join(d, "supervisor.out"))
    for line in sup.splitlines():
        if line.startswith(("breach ", "daemon_trip ")):
            trips.append("supervisor: " + line[:200])
    st = read_text(os.path.join(d, "status.json"))
    status = None
    if st:
        try:
            status = json.loads(st)
        except json.JSONDecodeError:
            status = None
    runs_txt = read_text(os.path.join(d, "runs.json"))
    if runs_txt:
        try:
            for run in json.loads(runs_txt).get("runs", []):
                for t in run.get("trips") or []:
                    trips.append(f"npidctl runs: run {run.get('run_id')} trip {json.dumps(t)[:160]}")
                if run.get("end_reason") not in (None, "None"):
                    trips.append(f"npidctl runs: run {run.get('run_id')} ended {run.get('outcome')} reason {run.get('end_reason')}: {run.get('end_detail')}")
        except json.JSONDecodeError:
            out.append("npidctl runs: unreadable runs.json")
    if status and status.get("trip_reason") not in (None, "None"):
        trips.append(f"npidctl status: trip_reason {status.get('trip_reason')}")
    if status and isinstance(status.get("timing"), dict):
        tm = status["timing"]
        out.append(
            "npidctl status at the end: run_state {} trip_reason {}; daemon timing window: {}".format(
                status.get("run_state"),
                status.get("trip_reason"),
                ", ".join(f"{k}={v}" for k, v in tm.items() if k in ("overruns", "lateness_p99_ns", "lateness_max_ns", "skipped_periods")),
            )
        )
    elif not status:
        out.append("npidctl status: unavailable (" + read_text(os.path.join(d, "status.err"))[:120] + ")")
    out.append(f"trips: {len(trips)}" + "".join("\n  - " + t for t in trips))
    if trips:
        problems.append(f"{len(trips)} trip indications")
    rc = read_text(os.path.join(d, "npidd.rc"), "?")
    out.append(f"exit codes: npidd {rc}, logger {read_text(os.path.join(d, 'logger.rc'), '?')}, supervisor {read_text(os.path.join(d, 'supervisor.rc'), '-')}")
    if rc != "0":
        problems.append(f"npidd exit {rc}")

    # --- lateness per minute ---
    if csv_path and os.path.exists(csv_path):
        per_min = {}
        allv = []
        with open(csv_path, newline="") as f:
            r = csv.reader(f)
            head = next(r)
            it, il = head.index("t"), head.index("wake_lateness_ns")
            for row in r:
                if len(row) != len(head):
                    continue  # a cut final line
                try:
                    t, lat = float(row[it]), float(row[il])
                except ValueError:
                    continue
                if math.isnan(t) or math.isnan(lat):
                    continue
                per_min.setdefault(int(t // 60), []).append(lat / 1e3)
                allv.append(lat / 1e3)
        # Whole minutes only: the last one is usually cut.
        expect_per_min = 60 * rate
        mins = sorted(m for m, v in per_min.items() if len(v) >= 0.9 * expect_per_min)
        p99 = [pct(per_min[m], 99) for m in mins]
        p50 = [pct(per_min[m], 50) for m in mins]
        out.append(
            f"wake lateness (us) over the run: p50 {fmt(pct(allv, 50))} p99 {fmt(pct(allv, 99))} "
            f"p99.9 {fmt(pct(allv, 99.9))} max {fmt(max(allv) if allv else float('nan'))}"
        )
        if mins:
            s99 = slope(mins, p99) * 60  # per hour
            s50 = slope(mins, p50) * 60
            ratio = p99[-1] / p99[0] if p99[0] > 0 else float("nan")
            out.append(
                f"lateness drift over {len(mins)} whole minutes: p99 first {fmt(p99[0])} last {fmt(p99[-1])} "
                f"(last/first {fmt(ratio, '.2f')}); slope p99 {fmt(s99, '+.1f')} us/h, p50 {fmt(s50, '+.2f')} us/h; "
                f"per-minute p99 min {fmt(min(p99))} median {fmt(pct(p99, 50))} max {fmt(max(p99))}"
            )
            # VM stalls put single minutes 100x above the rest, which dominate the slope and
            # the first/last ratio; the medians of the first and last tenth are the robust view.
            k = max(1, len(p99) // 10)
            head, tail = pct(p99[:k], 50), pct(p99[-k:], 50)
            out.append(
                f"robust drift: median per-minute p99 of the first {k} min {fmt(head)} us, last {k} min {fmt(tail)} us "
                f"(ratio {fmt(tail / head if head > 0 else float('nan'), '.2f')}); minutes with p99 > 1 ms: "
                f"{sum(1 for x in p99 if x > 1000)} of {len(p99)}"
            )
            out.append("per-minute p99 (us): " + " ".join(fmt(x, ".0f") for x in p99))
        else:
            out.append("lateness drift: no whole minute in the CSV")
    else:
        out.append("lateness: no samples.csv")

    # --- /proc ---
    rows = []
    with open(os.path.join(d, "proc.tsv")) as f:
        r = csv.DictReader(f, delimiter="\t")
        rows = list(r)
    procs = []
    for row in rows:
        if row["proc"] not in procs:
            procs.append(row["proc"])
    out.append("")
    out.append("| process | samples | RSS after warm-up kB | RSS end kB | RSS slope kB/h | HWM end kB | fds start/after warm-up/end/max | threads start/end |")
    out.append("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for p in procs:
        live = [x for x in rows if x["proc"] == p and x["rss_kb"] not in ("gone", "")]
        gone = [x for x in rows if x["proc"] == p and x["rss_kb"] == "gone"]
        if gone and len(gone) > 0 and live and float(gone[0]["t_s"]) < float(live[-1]["t_s"]):
            problems.append(f"{p} vanished for a while")
        steady = [x for x in live if float(x["t_s"]) >= warmup] or live
        if not steady:
            out.append(f"| {p} | 0 | - | - | - | - | - | - |")
            problems.append(f"{p}: no /proc sample")
            continue
        ts = [float(x["t_s"]) / 3600.0 for x in steady]
        rss = [float(x["rss_kb"]) for x in steady]
        # A slope over less than two minutes of samples is noise, not a rate.
        rss_slope = slope(ts, rss) if (ts[-1] - ts[0]) * 3600.0 >= 120 else float("nan")
        fds = [int(x["fds"]) for x in live]
        # fds after the warm-up: before it the clients are still attaching to npidd.
        fds_steady = [int(x["fds"]) for x in steady]
        thr = [int(x["threads"]) for x in live]
        out.append(
            f"| {p} | {len(live)} | {rss[0]:.0f} | {rss[-1]:.0f} | {fmt(rss_slope, '+.0f')} | "
            f"{steady[-1]['hwm_kb']} | {fds[0]}/{fds_steady[0]}/{fds[-1]}/{max(fds)} | {thr[0]}/{thr[-1]} |"
        )
    out.append("")
    out.append("verdict: " + ("PASS (0 lost, 0 trips, finished)" if not problems else "FAIL: " + "; ".join(problems)))
    return "\n".join(out), not problems


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--warmup", type=float, default=60.0, help="seconds of /proc samples left out of the RSS fit")
    ap.add_argument("phases", nargs="+")
    a = ap.parse_args()
    ok_all = True
    for d in a.phases:
        text, ok = phase(d, a.warmup)
        print(text)
        print()
        ok_all &= ok
    sys.exit(0 if ok_all else 1)


if __name__ == "__main__":
    main()
