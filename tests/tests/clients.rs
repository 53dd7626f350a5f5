//! The README's main job and the clients around a running daemon.

use std::process::{Command, Stdio};
use std::time::Duration;

use ipc::{EventKind, RunState};
use nix::sys::signal::Signal;
use system_tests::*;

const S: Duration = Duration::from_secs(1);

#[test]
fn the_demo_writes_a_gapless_csv_a_summary_and_plots() {
    let scratch = Scratch::new("demo");
    let out = scratch.path("runs");
    let r = Command::new(bin("npid"))
        .args(["demo", "--duration", "6", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&r.stderr));
    assert!(stdout.contains("mae_deg") && stdout.contains("published"), "{stdout}");
    let runs: Vec<_> = std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().path()).collect();
    assert_eq!(runs.len(), 1, "{runs:?}");
    let dir = &runs[0];
    let csv = std::fs::read_to_string(dir.join("samples.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let seq_col = header.iter().position(|c| *c == "seq").expect("a seq column");
    let seqs: Vec<u64> = csv
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(seq_col).unwrap().parse::<f64>().unwrap() as u64)
        .collect();
    assert!(seqs.len() >= 100, "{} rows", seqs.len());
    assert!(seqs.windows(2).all(|w| w[1] == w[0] + 1), "gaps in the CSV");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["lost"], 0, "{}", summary["loss"]);
    for k in ["mae_deg", "rmse_deg", "p95_deg", "max_deg", "u_sat_ratio", "zeta_growth"] {
        assert!(summary["metrics"][k].is_number(), "metrics.{k}");
    }
    assert!(summary["metrics"]["mae_deg"].as_f64().unwrap() < 5.0);
    let png = std::fs::read(dir.join("overview.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let svg = std::fs::read_to_string(dir.join("overview.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.trim_end().ends_with("</svg>"));
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["seed"], 1);
    assert!(dir.join("controller.toml").exists());
}

#[test]
fn kill_9_of_the_logger_or_the_supervisor_does_not_disturb_the_loop() {
    let scratch = Scratch::new("killclients");
    let sim = DxlSim::start(&scratch, &[]);
    let cfg = daemon_config(&scratch, &sim.link, "config/headline.toml", "");
    let p = prefix("killclients");
    let _daemon = start_npidd(&cfg, &p, true);
    let ipc = Ipc::connect(&p, 20 * S);
    let sub = ipc.client.state_subscriber("wrist").unwrap();
    let events = ipc.client.events_subscriber().unwrap();
    assert!(eventually(40 * S, || ipc
        .states(&sub, 1, S)
        .iter()
        .any(|s| s.run_state == RunState::Running as u8)));
    let spawn = |b: &str, extra: &[&str]| {
        Proc(
            Command::new(bin(b))
                .arg("--config")
                .arg(&cfg)
                .args(["--ipc-prefix", &p])
                .args(extra)
                .stdout(Stdio::null())
                .stderr(Stdio::null())
                .spawn()
                .unwrap(),
        )
    };
    let logger = spawn("npid-logger", &["--out", scratch.path("runs").to_str().unwrap()]);
    let supervisor = spawn("npid-supervisor", &["--stale-periods", "48"]);
    let mut all = ipc.states(&sub, 48, 4 * S);
    logger.signal(Signal::SIGKILL);
    all.extend(ipc.states(&sub, 48, 4 * S));
    supervisor.signal(Signal::SIGKILL);
    all.extend(ipc.states(&sub, 48, 4 * S));
    assert!(all.len() >= 120, "{} samples", all.len());
    assert!(all.windows(2).all(|w| w[1].seq == w[0].seq + 1), "a gap in what this client received");
    assert!(all.iter().all(|s| s.run_state == RunState::Running as u8), "the run did not go on");
    let skipped = all.last().unwrap().skipped_periods - all[0].skipped_periods;
    // Never a trip; a stall of the VM may skip a period or two, but no burst that trips.
    while let Ok(Some(e)) = events.receive() {
        assert_ne!(e.kind(), Ok(EventKind::GuardTrip), "{} (skipped {skipped})", e.detail());
    }
    assert!(skipped < 5, "{skipped} periods skipped while the clients died");
}
