//! `npid twin-check` and `npid calibrate` as a user runs them (a few trials, one seed: short
//! in a debug build; virtual time, no wall-clock gates).

use std::path::PathBuf;
use std::process::Command;

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join(rel)
}

fn npid(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_npid"))
        .args(args)
        .arg("--companion")
        .arg(repo("../shared/data/companion"))
        .arg("--configs")
        .arg(repo("config"))
        .output()
        .unwrap()
}

#[test]
fn twin_check_json_has_the_fixed_shape_and_the_hardware_numbers() {
    let out = npid(&["twin-check", "--trials", "0-5", "--seeds", "2", "--json"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let targets = v["targets"].as_array().unwrap();
    let get = |name: &str| {
        targets
            .iter()
            .find(|t| t["name"].as_str().unwrap().starts_with(name))
            .unwrap_or_else(|| panic!("no target {name}: {v}"))
    };
    for t in targets {
        for k in ["name", "twin_mean", "twin_std", "hardware", "tolerance", "met"] {
            assert!(t.get(k).is_some(), "target lacks {k}: {t}");
        }
    }
    // The published 300 s numbers (npid.md E) and the baseline's crossing.
    assert!((get("headline.mae_deg")["hardware"].as_f64().unwrap() - 1.054).abs() < 1e-3);
    assert!((get("baseline.mae_deg")["hardware"].as_f64().unwrap() - 10.476).abs() < 1e-3);
    assert!((get("baseline.cross.z=pi/2")["hardware"].as_f64().unwrap() - 164.625151).abs() < 1e-6);
    assert!((get("headline.rest_fraction")["hardware"].as_f64().unwrap() - 0.5917).abs() < 1e-3);
    // The twin ran: finite errors, a seed spread, and the Stage-A rankings over both sets.
    let mae = get("headline.mae_deg");
    assert!(mae["twin_mean"].as_f64().unwrap() > 0.1, "{mae}");
    assert!(mae["twin_std"].as_f64().unwrap() > 0.0, "seeds differ: {mae}");
    for set in ["held_out", "all"] {
        for m in ["mae_deg", "p95_deg", "max_deg"] {
            let r = v["stage_a"]["spearman"][set][m].as_f64().unwrap();
            assert!((-1.0..=1.0).contains(&r), "{set} {m} {r}");
            let ci = &v["stage_a"]["ci90"][set][m];
            assert!(ci[0].as_f64().unwrap() <= ci[1].as_f64().unwrap());
        }
    }
    assert_eq!(v["stage_a"]["spearman"]["held_out"]["trials"], 3);
    assert_eq!(v["stage_a"]["spearman"]["all"]["trials"], 6);
    // --strict: exit 1 exactly when a target is missed.
    let missed = targets.iter().any(|t| t["met"] == serde_json::Value::Bool(false));
    let strict = npid(&["twin-check", "--trials", "0-5", "--seeds", "2", "--json", "--strict"]);
    assert_eq!(strict.status.code(), Some(if missed { 1 } else { 0 }));
    let (a, b): (serde_json::Value, serde_json::Value) =
        (serde_json::from_slice(&strict.stdout).unwrap(), v.clone());
    assert_eq!(a["targets"], b["targets"], "the same seeds give the same numbers");
}

#[test]
fn twin_check_table_and_bad_trials() {
    let out = npid(&["twin-check", "--trials", "1,3,4,5", "--seeds", "1", "--no-full-runs"]);
    assert_eq!(out.status.code(), Some(0), "{}", String::from_utf8_lossy(&out.stderr));
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("held_out") && s.contains("stage_a.spearman.mae_deg"), "{s}");
    let bad = npid(&["twin-check", "--trials", "24", "--seeds", "1"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("trial 24"));
}

#[test]
fn calibrate_that_does_not_converge_writes_nothing() {
    let out_file = std::env::temp_dir().join(format!("npid-cal-{}.toml", std::process::id()));
    let _ = std::fs::remove_file(&out_file);
    let out = npid(&[
        "calibrate",
        "--max-evals",
        "3",
        "--seeds",
        "1",
        "--fit-trials",
        "0,2",
        "--free",
        "coulomb_friction_n_m,viscous_friction_n_m_s_per_rad",
        "--out",
        out_file.to_str().unwrap(),
    ]);
    let s = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{s}{}", String::from_utf8_lossy(&out.stderr));
    assert!(s.contains("NOT converged") && s.contains("not writing"), "{s}");
    assert!(!out_file.exists());
    // Held-out trials cannot be fitted on.
    let odd = npid(&["calibrate", "--fit-trials", "1", "--out", out_file.to_str().unwrap()]);
    assert_eq!(odd.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&odd.stderr).contains("held out"));
}

/// The built-in plant is the calibrated one: on the headline config it sticks like the joint
/// (the hardware log's first 45 s: 59 % of the velocity registers at 0 LSB; the open-loop fit
/// it replaces gave 14 %).
#[test]
fn default_plant_sticks_like_the_hardware() {
    let dir = std::env::temp_dir().join(format!("npid-twin-stick-{}", std::process::id()));
    let out = Command::new(env!("CARGO_BIN_EXE_npid"))
        .args(["sim", "--config"])
        .arg(repo("config/headline.toml"))
        .args(["--seed", "1", "--duration", "45", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = std::fs::read_to_string(dir.join("samples.csv")).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let c = header.iter().position(|h| *h == "present_velocity_raw").unwrap();
    let v: Vec<i32> = lines.map(|l| l.split(',').nth(c).unwrap().parse().unwrap()).collect();
    let rest = v.iter().filter(|x| **x == 0).count() as f64 / v.len() as f64;
    assert!((rest - 0.5917).abs() < 0.10, "rest fraction {rest}");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert!(summary["plant"].as_str().unwrap().contains("ned3pro-wrist.toml (built in)"));
    // The seed drew this run's friction and start (the calibrated plant has a spread).
    let file = summary["plant_params"]["static_friction_n_m"].as_f64().unwrap();
    let run = summary["run_friction"]["static_friction_n_m"].as_f64().unwrap();
    assert!(run != file && (run / file).ln().abs() < 0.5, "{run} vs {file}");
    assert!(summary["initial_deg"].as_f64().unwrap() != 136.0, "start drawn around 136 deg");
    let _ = std::fs::remove_dir_all(&dir);
}
