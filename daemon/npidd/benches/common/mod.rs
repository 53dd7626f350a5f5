//! Parts shared by the benchmark binaries (`jitter`, `daemon_probe`, `attach_churn`): argument
//! scanning and the one-line `RESULT key=value ...` output that the ops/bench scripts parse.
//! Not a target of its own (cargo only builds top-level files of benches/ as benches).

#![allow(dead_code)]

use npidd::rt::stats::{CycleStats, Metric, MetricSummary};

/// `--key value` pairs from the command line (cargo bench's own `--bench` is dropped).
pub struct Args(Vec<(String, String)>);

impl Args {
    pub fn parse(known: &[&str]) -> Args {
        let mut v = Vec::new();
        let mut it = std::env::args().skip(1);
        while let Some(k) = it.next() {
            if k == "--bench" {
                continue;
            }
            assert!(
                known.contains(&k.as_str()),
                "unknown argument {k} (known: {})",
                known.join(" ")
            );
            let val = it.next().unwrap_or_else(|| panic!("{k} needs a value"));
            v.push((k, val));
        }
        Args(v)
    }
    pub fn get(&self, k: &str) -> Option<&str> {
        self.0.iter().rev().find(|(key, _)| key == k).map(|(_, v)| v.as_str())
    }
    pub fn or<T: std::str::FromStr>(&self, k: &str, default: T) -> T {
        self.get(k)
            .map_or(default, |v| v.parse().unwrap_or_else(|_| panic!("{k}: cannot parse `{v}`")))
    }
    pub fn string(&self, k: &str, default: &str) -> String {
        self.get(k).unwrap_or(default).to_string()
    }
}

/// Nanoseconds as microseconds with one decimal.
pub fn us(ns: u64) -> String {
    format!("{:.1}", ns as f64 / 1000.0)
}

/// The `RESULT` line: the lateness of `s` in the fields cyclictest's line has (mode, interval_us,
/// samples, p50_us, p99_us, p999_us, max_us), its overrun counts, then `extra` pairs.
pub fn result_line(
    mode: &str,
    interval_us: u64,
    s: &CycleStats,
    extra: &[(String, String)],
) -> String {
    let l = s.lateness.summary();
    let mut line = format!(
        "RESULT mode={} interval_us={} samples={} p50_us={} p99_us={} p999_us={} max_us={} mean_us={:.1} \
         overruns={} skipped={} saturated={}",
        mode,
        interval_us,
        l.count,
        us(l.p50_ns),
        us(l.p99_ns),
        us(l.p999_ns),
        us(l.max_ns),
        l.mean_ns / 1000.0,
        s.overruns,
        s.skipped,
        l.saturated
    );
    for (k, v) in extra {
        line.push(' ');
        line.push_str(k);
        line.push('=');
        line.push_str(v);
    }
    line
}

/// `(key, value)` for `result_line`'s extras.
pub fn kv(k: &str, v: impl std::fmt::Display) -> (String, String) {
    (k.to_string(), v.to_string())
}

/// `NAME_p50_us`, `NAME_p99_us`, `NAME_p999_us`, `NAME_max_us` of a metric, for `result_line`'s extras.
pub fn metric_fields(name: &str, m: &Metric) -> Vec<(String, String)> {
    let s: MetricSummary = m.summary();
    vec![
        (format!("{name}_p50_us"), us(s.p50_ns)),
        (format!("{name}_p99_us"), us(s.p99_ns)),
        (format!("{name}_p999_us"), us(s.p999_ns)),
        (format!("{name}_max_us"), us(s.max_ns)),
    ]
}
