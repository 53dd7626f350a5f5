//! npid-logger against the fake daemon (daemon/ipc/examples/fake_daemon.rs) in separate
//! processes: whole runs without gaps, a gap reported exactly, SIGTERM mid-run, kill -9 mid-run.
//!
//! The fake daemon binary must be built already (the project's test command runs
//! `cargo build --workspace --all-targets` first); it is looked up beside the logger binary as
//! `<target>/<profile>/examples/fake_daemon`, or at `$NPID_IPC_FAKE`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use nix::sys::signal::Signal;
use system_tests::Piped;

use runlog::COMPANION_COLUMNS;
use serde_json::Value;

fn logger_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_npid-logger"))
}

fn fake_bin() -> PathBuf {
    if let Ok(p) = std::env::var("NPID_IPC_FAKE") {
        return PathBuf::from(p);
    }
    let p = logger_bin().parent().unwrap().join("examples").join("fake_daemon");
    assert!(
        p.exists(),
        "{} is missing: build it first with `cargo build -p ipc --example fake_daemon` (or `cargo build --workspace --all-targets`), or set NPID_IPC_FAKE",
        p.display()
    );
    p
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("npid-logger-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn prefix(name: &str) -> String {
    format!("lgt{}-{name}", std::process::id())
}

fn logger(prefix: &str, out: &Path) -> Piped {
    Piped::spawn(Command::new(logger_bin()).args(["--ipc-prefix", prefix, "--out"]).arg(out))
}

fn fake(prefix: &str, args: &[&str]) -> Piped {
    let mut p = Piped::spawn(Command::new(fake_bin()).args(["--prefix", prefix]).args(args));
    p.expect("ready", Duration::from_secs(20));
    p
}

fn field(line: &str, key: &str) -> String {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("no {key}= in {line}"))
        .to_string()
}

/// Parses samples.csv (complete lines only: a trailing partial line is dropped).
fn read_csv(path: &Path) -> npid::replay::Log {
    let text = std::fs::read_to_string(path).unwrap();
    let complete = match text.rfind('\n') {
        Some(i) => &text[..=i],
        None => "",
    };
    npid::replay::Log::parse(complete).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn seqs(log: &npid::replay::Log) -> Vec<u64> {
    let i = log.index("seq").unwrap();
    log.rows.iter().map(|r| r[i] as u64).collect()
}

fn check_plots(dir: &Path) {
    let png = std::fs::read(dir.join("overview.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "overview.png is not a PNG");
    assert!(png.len() > 10_000, "overview.png is suspiciously small");
    let svg = std::fs::read_to_string(dir.join("overview.svg")).unwrap();
    assert!(
        svg.trim_start().starts_with("<svg") && svg.trim_end().ends_with("</svg>"),
        "overview.svg is not an SVG document"
    );
    let (open, close) = (svg.matches("<text").count(), svg.matches("</text>").count());
    assert!(
        open > 20 && open == close,
        "overview.svg text elements: {open} opened, {close} closed"
    );
    for label in
        ["Position", "Tracking error", "Current", "zeta0", "pi/2", "P95", "max_current_raw"]
    {
        assert!(svg.contains(label), "overview.svg has no text {label:?}");
    }
}

fn summary(dir: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap()
}

#[test]
fn records_whole_runs_without_gaps() {
    let p = prefix("whole");
    let out = out_dir("whole");
    let mut lg = logger(&p, &out);
    let _fk = fake(&p, &["--idle", "0.6", "--run-length", "1.5", "--runs", "2"]);
    let mut dirs = Vec::new();
    for run in 1..=2 {
        let l = lg.expect("run-finished", Duration::from_secs(20)).0;
        assert_eq!(field(&l, "run_id"), run.to_string(), "{l}");
        assert_eq!(field(&l, "lost"), "0", "{l}");
        assert_eq!(field(&l, "complete"), "true", "{l}");
        dirs.push(PathBuf::from(field(&l, "dir")));
    }
    lg.signal(Signal::SIGTERM);
    assert!(lg.wait_timeout(Duration::from_secs(10)).expect("did not exit").success());
    for (k, dir) in dirs.iter().enumerate() {
        let name = dir.file_name().unwrap().to_string_lossy().to_string();
        assert!(
            name.ends_with(&format!("-r{}", k + 1)) && name.len() == "yyyymmdd-hhmmss-r1".len(),
            "{name}"
        );
        let log = read_csv(&dir.join("samples.csv"));
        for c in COMPANION_COLUMNS {
            assert!(
                log.columns.iter().any(|h| h == c),
                "samples.csv lacks the companion column {c}"
            );
        }
        for c in [
            "seq",
            "t_mono_ns",
            "run_state",
            "trip_reason",
            "wake_lateness_ns",
            "cycle_time_ns",
            "bus_time_ns",
        ] {
            assert!(log.columns.iter().any(|h| h == c), "samples.csv lacks {c}");
        }
        let s = seqs(&log);
        assert!(s.len() > 100, "{} rows", s.len());
        assert!(s.windows(2).all(|w| w[1] == w[0] + 1), "seq not consecutive");
        let j = summary(dir);
        assert_eq!(j["lost"], 0);
        assert_eq!(j["complete"], true);
        assert_eq!(j["start"], "observed");
        assert_eq!(j["end"]["cause"], "state");
        assert_eq!(j["end"]["run_state"], "Stopped");
        assert_eq!(j["loss"]["received"], s.len() as u64);
        assert_eq!(j["loss"]["first_seq"], s[0]);
        assert_eq!(j["loss"]["last_seq"], *s.last().unwrap());
        assert_eq!(j["loss"]["gaps"].as_array().unwrap().len(), 0);
        let m = &j["metrics"];
        for key in [
            "samples",
            "duration_s",
            "mae_deg",
            "rmse_deg",
            "p95_deg",
            "max_deg",
            "zeta_start",
            "zeta_end",
            "zeta_growth",
            "zeta_dot_mean",
            "u_sat_ratio",
            "cross",
            "effort_ratio",
            "u_activity_ratio",
            "span_ratio",
            "amplitude_ratio",
            "phase_lag_deg",
            "correlation",
        ] {
            assert!(m.get(key).is_some(), "metrics lack {key}");
        }
        assert_eq!(m["samples"], s.len() as u64);
        // The fake's error is 0.001 rad.
        assert!((m["mae_deg"].as_f64().unwrap() - 0.001f64.to_degrees()).abs() < 1e-6);
        assert_eq!(j["context"]["source"], "inferred");
        assert!(
            j["context"]["notes"].as_array().unwrap().len() >= 3,
            "inferred values are explained"
        );
        for key in ["p50", "p99", "p999", "max"] {
            assert_eq!(j["timing"]["wake_lateness_ns"][key], 1000.0, "{key}");
        }
        assert!(j["timing"]["cycle_time_ns"]["p50"].is_number());
        assert!(j["timing"]["bus_time_ns"]["p99"].is_number());
        let kinds: Vec<&str> =
            j["events"].as_array().unwrap().iter().map(|e| e["kind"].as_str().unwrap()).collect();
        assert_eq!(kinds, ["RunStarted", "RunEnded"]);
        check_plots(dir);
    }
}

#[test]
fn a_gap_in_the_stream_is_reported_exactly() {
    let p = prefix("gap");
    let out = out_dir("gap");
    let mut lg = logger(&p, &out);
    // Run 1 covers about seq 51..=251 at 100 Hz: three seqs are never published.
    let _fk = fake(
        &p,
        &[
            "--idle",
            "0.5",
            "--run-length",
            "2",
            "--runs",
            "1",
            "--skip-seq",
            "90",
            "--skip-seq",
            "91",
            "--skip-seq",
            "150",
        ],
    );
    let l = lg.expect("run-finished", Duration::from_secs(20)).0;
    assert_eq!(field(&l, "lost"), "3", "{l}");
    let dir = PathBuf::from(field(&l, "dir"));
    let j = summary(&dir);
    assert_eq!(j["lost"], 3);
    assert_eq!(j["loss"]["missed"], 3);
    assert_eq!(j["loss"]["proven"], true);
    let gaps: Vec<(u64, u64)> = j["loss"]["gaps"]
        .as_array()
        .unwrap()
        .iter()
        .map(|g| (g["from"].as_u64().unwrap(), g["to"].as_u64().unwrap()))
        .collect();
    assert_eq!(gaps, [(90, 91), (150, 150)]);
    let s = seqs(&read_csv(&dir.join("samples.csv")));
    assert!(!s.contains(&90) && !s.contains(&91) && !s.contains(&150));
    assert_eq!(j["loss"]["received"], s.len() as u64);
    assert_eq!(j["loss"]["expected"], s.len() as u64 + 3);
}

#[test]
fn sigterm_mid_run_writes_incomplete_files_and_exits_0() {
    let p = prefix("term");
    let out = out_dir("term");
    let mut lg = logger(&p, &out);
    let _fk = fake(&p, &["--idle", "0.3"]);
    let l = lg.expect("run-started", Duration::from_secs(20)).0;
    let dir = PathBuf::from(field(&l, "dir"));
    std::thread::sleep(Duration::from_millis(1500));
    lg.signal(Signal::SIGTERM);
    assert!(
        lg.wait_timeout(Duration::from_secs(10)).expect("did not exit").success(),
        "npid-logger must exit 0 on SIGTERM"
    );
    let j = summary(&dir);
    assert_eq!(j["complete"], false);
    assert_eq!(j["end"]["cause"], "signal");
    assert_eq!(j["lost"], 0, "what was received is still accounted");
    let s = seqs(&read_csv(&dir.join("samples.csv")));
    assert!(s.len() >= 100, "{} rows after 1.5 s at 100 Hz", s.len());
    assert!(s.windows(2).all(|w| w[1] == w[0] + 1));
    assert_eq!(j["metrics"]["samples"], s.len() as u64);
    check_plots(&dir);
}

#[test]
fn kill_9_mid_run_leaves_a_csv_whose_complete_lines_parse() {
    let p = prefix("kill");
    let out = out_dir("kill");
    let mut lg = logger(&p, &out);
    let _fk = fake(&p, &["--idle", "0.3"]);
    let l = lg.expect("run-started", Duration::from_secs(20)).0;
    let dir = PathBuf::from(field(&l, "dir"));
    std::thread::sleep(Duration::from_millis(2500));
    lg.signal(Signal::SIGKILL);
    lg.wait_timeout(Duration::from_secs(10)).expect("did not exit");
    let log = read_csv(&dir.join("samples.csv"));
    for c in COMPANION_COLUMNS {
        assert!(log.columns.iter().any(|h| h == c), "{c}");
    }
    let s = seqs(&log);
    // Flushed at least once a second: after 2.5 s at 100 Hz, well over a second of rows.
    assert!(s.len() >= 100, "only {} rows survived the kill", s.len());
    assert!(s.windows(2).all(|w| w[1] == w[0] + 1));
    assert!(!dir.join("summary.json").exists(), "a killed logger writes no summary");
}
