//! `npid sim`: closed loop around the virtual actuator; files, columns, determinism, refusals.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join(rel)
}

fn out_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("npid-sim-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn sim(config: &str, seed: u64, duration: f64, out: &Path) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_npid"))
        .args(["sim", "--config"])
        .arg(repo(config))
        .args(["--seed", &seed.to_string(), &format!("--duration={duration}"), "--out"])
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn writes_a_superset_of_the_companion_columns_and_a_summary() {
    let out = out_dir("files");
    let r = sim("config/headline.toml", 3, 10.0, &out);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let stdout = String::from_utf8_lossy(&r.stdout);
    assert!(stdout.contains("MAE (deg)"), "{stdout}");
    let csv = std::fs::read_to_string(out.join("samples.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let companion = std::fs::read_to_string(repo(
        "../shared/data/companion/data/best_results/raw/nuss_break_c12a_300.csv",
    ))
    .unwrap();
    for col in companion.lines().next().unwrap().split(',') {
        assert!(header.contains(&col), "samples.csv lacks the companion column {col}");
    }
    let rows = csv.lines().count() - 1;
    assert_eq!(rows, 240, "10 s at 24 Hz");
    // Every row has every field, and the goal register is the rounded goal.
    let gi = header.iter().position(|c| *c == "goal_current_raw").unwrap();
    let ri = header.iter().position(|c| *c == "goal_current_register").unwrap();
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), header.len());
        let g: f64 = f[gi].parse().unwrap();
        let reg: f64 = f[ri].parse().unwrap();
        assert!(
            (g.round() - reg).abs() < 1e-9 || (g.abs() - 0.5).abs() < 1e-6,
            "goal {g} written as {reg}"
        );
    }
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let m = &summary["metrics"];
    for key in [
        "mae_deg",
        "rmse_deg",
        "p95_deg",
        "max_deg",
        "u_sat_ratio",
        "zeta_growth",
        "cross",
        "span_ratio",
        "correlation",
    ] {
        assert!(!m[key].is_null(), "summary lacks metrics.{key}: {m}");
    }
    assert_eq!(summary["seed"], 3);
    assert_eq!(m["samples"], 240);
}

#[test]
fn same_seed_same_run_other_seed_other_noise() {
    let (a, b, c) = (out_dir("seed-a"), out_dir("seed-b"), out_dir("seed-c"));
    for (dir, seed) in [(&a, 5), (&b, 5), (&c, 6)] {
        let r = sim("config/headline.toml", seed, 5.0, dir);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    }
    let read = |d: &Path| std::fs::read_to_string(d.join("samples.csv")).unwrap();
    assert_eq!(read(&a), read(&b), "a run is not deterministic for its seed");
    assert_ne!(read(&a), read(&c), "the seed does not reach the plant's noise");
}

#[test]
fn the_controller_acts_on_the_joint() {
    // The joint must follow the sine at least roughly: correlation with the reference and the
    // commanded current are not zero.
    let out = out_dir("acts");
    let r = sim("config/headline.toml", 1, 20.0, &out);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let m = &summary["metrics"];
    assert!(m["effort_ratio"].as_f64().unwrap() > 0.01, "{m}");
    assert!(m["correlation"].as_f64().unwrap() > 0.3, "{m}");
}

#[test]
fn bad_arguments_are_refused_with_a_reason() {
    let out = out_dir("bad");
    let r = sim("config/headline.toml", 1, -1.0, &out);
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--duration"));
    let r = Command::new(env!("CARGO_BIN_EXE_npid"))
        .args(["sim", "--config"])
        .arg(repo("config/headline.toml"))
        .args(["--model", "AX-12", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(r.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&r.stderr).contains("--model AX-12"));
}
