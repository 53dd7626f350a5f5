#!/usr/bin/env python3
"""Tables of the ops/bench scripts from their results files (lines of `key=value` tokens, one
RESULT line of a bench binary or of cyclictest each, prefixed with the script's own keys such as
rate=, alt=, churn=). Medians over the alternations; ratios to cyclictest's p99.

  summarise.py lateness RESULTS MODE=NAME...   wake lateness per rate, ratio to cyclictest
  summarise.py daemon RESULTS                  1 kHz sustained? cycle/bus time; publish latency
  summarise.py churn RESULTS                   lateness p99 with and without attach churn
"""
import statistics
import sys


def load(path):
    rows = []
    for line in open(path):
        kv = dict(t.split("=", 1) for t in line.split() if "=" in t)
        if "mode" in kv:
            rows.append(kv)
    return rows


def med(rs, k):
    v = [float(r[k]) for r in rs if k in r]
    return statistics.median(v) if v else float("nan")


def lateness(rows, modes):
    alts = max(int(r["alt"]) for r in rows)
    print("Wake lateness (us), medians over %d alternation(s); ratio = p99 / cyclictest's p99 "
          "(of the medians; paired = median of per-alternation ratios)" % alts)
    print("%-7s %-18s %8s %8s %8s %9s %9s %9s %12s" %
          ("rate", "loop", "samples", "p50", "p99", "p99.9", "max", "p99 ratio", "paired ratio"))
    for rate in dict.fromkeys(r["rate"] for r in rows):
        rr = [r for r in rows if r["rate"] == rate]
        ct = [r for r in rr if r["mode"] == "cyclictest"]
        ct_p99 = med(ct, "p99_us")
        ct_by_alt = {r["alt"]: float(r["p99_us"]) for r in ct}
        for mode, name in modes:
            m = [r for r in rr if r["mode"] == mode]
            if not m:
                continue
            paired = statistics.median(float(r["p99_us"]) / max(ct_by_alt.get(r["alt"], float("nan")), 1e-9) for r in m)
            print("%-7s %-18s %8d %8.1f %8.1f %8.1f %9.1f %8.2fx %11.2fx" % (
                rate + "Hz", name, int(med(m, "samples")), med(m, "p50_us"), med(m, "p99_us"),
                med(m, "p999_us"), med(m, "max_us"), med(m, "p99_us") / max(ct_p99, 1e-9), paired))


def daemon(rows):
    d = [r for r in rows if r["mode"] == "npidd"]
    if not d:
        return
    print()
    print("npidd sustained? medians over alternations (us; the period is the budget)")
    print("%-7s %7s %8s %8s %8s %8s %8s %8s %8s %8s %9s %8s %9s" % (
        "rate", "period", "cycles", "overrun", "skipped", "cyc p50", "cyc p99", "cyc max",
        "bus p50", "bus p99", "bus p99/T", "bus max", "seq lost"))
    for rate in dict.fromkeys(r["rate"] for r in d):
        m = [r for r in d if r["rate"] == rate]
        T = med(m, "period_us")
        print("%-7s %7.0f %8d %8d %8d %8.1f %8.1f %8.1f %8.1f %8.1f %8.2f %9.1f %8d" % (
            rate + "Hz", T, int(med(m, "samples")), int(med(m, "overruns")), int(med(m, "skipped")),
            med(m, "cycle_p50_us"), med(m, "cycle_p99_us"), med(m, "cycle_max_us"),
            med(m, "bus_p50_us"), med(m, "bus_p99_us"), med(m, "bus_p99_us") / T, med(m, "bus_max_us"),
            int(med(m, "seq_lost"))))
    print("  wake lateness split (medians): OS wake latency of wakes whose deadline was ahead when "
          "the previous cycle ended | wakes late because the previous cycle ran past the deadline")
    ct = {rate: med([r for r in rows if r["mode"] == "cyclictest" and r["rate"] == rate], "p99_us")
          for rate in dict.fromkeys(r["rate"] for r in d)}
    for rate in dict.fromkeys(r["rate"] for r in d):
        m = [r for r in d if r["rate"] == rate]
        print("    %sHz: sched p50 %.1f p99 %.1f p99.9 %.1f max %.1f us (p99 %.2fx cyclictest's) | late by work: %d of %d wakes" % (
            rate, med(m, "sched_p50_us"), med(m, "sched_p99_us"), med(m, "sched_p999_us"), med(m, "sched_max_us"),
            med(m, "sched_p99_us") / max(ct[rate], 1e-9), int(med(m, "late_by_work")), int(med(m, "samples"))))
    print("  per alternation (overruns/skipped from the state stream | the daemon's Timing totals):")
    for r in d:
        print("    %sHz alt %s: overruns %s skipped %s | Timing: overruns +%s over %s cycles, "
              "window p99 median %s us, max %s us, bus p99 median %s us; npidd exit %s" % (
                  r["rate"], r["alt"], r["overruns"], r["skipped"], r.get("timing_overruns"),
                  r.get("timing_cycles"), r.get("timing_p99_med_us"), r.get("timing_max_us"),
                  r.get("timing_bus_p99_med_us"), r.get("npidd_exit", "?")))
    print()
    print("State publish -> subscriber latency (us), medians over alternations; from the wake "
          "(t_mono_ns) and from the cycle's end (t_mono_ns + cycle_time_ns)")
    print("%-7s %10s %10s %10s %10s %10s %10s" % ("rate", "wake p50", "wake p99", "wake max", "end p50", "end p99", "end max"))
    for rate in dict.fromkeys(r["rate"] for r in d):
        m = [r for r in d if r["rate"] == rate]
        print("%-7s %10.1f %10.1f %10.1f %10.1f %10.1f %10.1f" % (
            rate + "Hz", med(m, "pub_wake_p50_us"), med(m, "pub_wake_p99_us"), med(m, "pub_wake_max_us"),
            med(m, "pub_end_p50_us"), med(m, "pub_end_p99_us"), med(m, "pub_end_max_us")))


def churn(rows):
    d = [r for r in rows if r["mode"] == "npidd"]
    base = [r for r in d if r["churn"] == "0"]
    ch = [r for r in d if r["churn"] == "1"]
    print("npidd lateness (us) with and without attach/detach churn, medians over %d alternation(s)" %
          max(int(r["alt"]) for r in d))
    print("%-10s %8s %8s %8s %9s %9s %8s %10s" % ("churn", "samples", "p50", "p99", "p99.9", "max", "overrun", "attaches"))
    for name, m in (("without", base), ("with", ch)):
        print("%-10s %8d %8.1f %8.1f %8.1f %9.1f %8d %10s" % (
            name, int(med(m, "samples")), med(m, "p50_us"), med(m, "p99_us"), med(m, "p999_us"),
            med(m, "max_us"), int(med(m, "overruns")), "%d" % med(m, "attaches") if ch is m else "-"))
    b, c = med(base, "p99_us"), med(ch, "p99_us")
    by_alt = {r["alt"]: float(r["p99_us"]) for r in base}
    paired = [float(r["p99_us"]) / by_alt[r["alt"]] - 1 for r in ch if r["alt"] in by_alt]
    print("p99 change with churn: %+.1f%% (of the medians); paired per alternation: %s; goal < 10%%" % (
        100 * (c / b - 1), ", ".join("%+.1f%%" % (100 * p) for p in paired)))
    for k, label in (("p999_us", "p99.9"), ("pub_end_p99_us", "publish (end) p99")):
        print("%s change with churn: %+.1f%%" % (label, 100 * (med(ch, k) / med(base, k) - 1)))


def main():
    what, path = sys.argv[1], sys.argv[2]
    rows = load(path)
    if what == "lateness":
        modes = [tuple(a.split("=", 1)) for a in sys.argv[3:]]
        lateness(rows, modes)
    elif what == "daemon":
        daemon(rows)
    elif what == "churn":
        churn(rows)
    else:
        sys.exit(__doc__)


if __name__ == "__main__":
    main()
