//! The `npid` binary: replay JSON shape and exit codes, import of every published source.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_npid"))
}

fn repo(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join(rel)
}

fn companion(rel: &str) -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/companion/")).join(rel)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("npid-lab-test-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

#[test]
fn replay_prints_the_fixed_json() {
    let out = bin()
        .args(["replay", "--config"])
        .arg(repo("config/headline.toml"))
        .arg("--log")
        .arg(companion("data/best_results/raw/nuss_break_c12a_300.csv"))
        .args(["--force", "kappa_delta"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["rows"], 1080);
    let cols = v["columns"].as_object().unwrap();
    assert!(cols.get("kappa_delta").is_none(), "forced column is not reported");
    for (name, d) in cols {
        let dev = d["max_abs_dev"].as_f64().unwrap();
        let tol = match name.as_str() {
            "goal_current_raw" => 0.5e-3 + 1e-9,
            _ => 1e-6,
        };
        assert!(dev <= tol, "{name}: {dev}");
        assert!(d["row"].as_u64().unwrap() < 1080);
    }
    assert!(
        cols.contains_key("zeta") && cols.contains_key("u_cmd") && cols.contains_key("psi_dot")
    );
}

fn replay_json(config: &str, log: &str, extra: &[&str]) -> serde_json::Value {
    let out = bin()
        .args(["replay", "--config"])
        .arg(repo(config))
        .arg("--log")
        .arg(companion(log))
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn over_tolerance(v: &serde_json::Value) -> Vec<String> {
    let mut bad: Vec<String> = v["columns"]
        .as_object()
        .unwrap()
        .iter()
        .filter(|(name, d)| {
            let tol = if name.as_str() == "goal_current_raw" { 0.5e-3 + 1e-9 } else { 1e-6 };
            // A NaN deviation (printed as null) counts as over.
            d["max_abs_dev"].as_f64().is_none_or(|dev| dev.is_nan() || dev > tol)
        })
        .map(|(name, _)| name.clone())
        .collect();
    bad.sort();
    bad
}

#[test]
fn replay_without_force_holds_every_column_on_both_logs() {
    for (config, log, rows) in [
        ("config/headline.toml", "data/best_results/raw/nuss_break_c12a_300.csv", 1080),
        ("config/paper-pure.toml", "data/best_results/raw/nussbaum_compare_pure_300.csv", 3600),
    ] {
        let v = replay_json(config, log, &[]);
        assert_eq!(v["rows"], rows);
        assert_eq!(v["time_stamps"], "refined");
        let cols = v["columns"].as_object().unwrap();
        assert!(cols.contains_key("kappa_delta") && cols.contains_key("psi_hat_norm"), "{config}");
        assert!(over_tolerance(&v).is_empty(), "{config}: {:?}", over_tolerance(&v));
        // --raw-t: t exactly as printed. Only these exceed their tolerance (tests/replay.rs).
        let v = replay_json(config, log, &["--raw-t"]);
        assert_eq!(v["time_stamps"], "logged");
        assert_eq!(
            over_tolerance(&v),
            ["current_from_u_raw", "goal_current_raw", "psi_dot"],
            "{config}"
        );
    }
}

#[test]
fn replay_of_a_malformed_log_fails_naming_the_row() {
    let log = tmp("bad.csv");
    std::fs::write(&log, "t,q_meas_rad,qd_meas_rad_s\n0,2.4,0\n0.04,2.4,x\n").unwrap();
    let out = bin()
        .args(["replay", "--config"])
        .arg(repo("config/headline.toml"))
        .arg("--log")
        .arg(&log)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("row 1") && err.contains("qd_meas_rad_s"), "{err}");
}

#[test]
fn bad_config_fails_naming_file_and_key() {
    let cfg = tmp("bad.toml");
    let text = std::fs::read_to_string(repo("config/headline.toml"))
        .unwrap()
        .replace("max_current_raw = 39.0", "max_current_raw = 5000.0");
    std::fs::write(&cfg, text).unwrap();
    let out = bin()
        .args(["replay", "--config"])
        .arg(&cfg)
        .arg("--log")
        .arg(companion("data/best_results/raw/nuss_break_c12a_300.csv"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("bad.toml")
            && err.contains("deploy.max_current_raw")
            && err.contains("[1, 2047]"),
        "{err}"
    );
}

fn import(src: &PathBuf) -> (String, String) {
    let out = bin().arg("import").arg(src).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    (String::from_utf8(out.stdout).unwrap(), String::from_utf8(out.stderr).unwrap())
}

#[test]
fn import_of_the_run_command_matches_headline_toml() {
    let (toml_text, _) = import(&companion("data/run_commands/final_run_commands.md"));
    let shipped = std::fs::read_to_string(repo("config/headline.toml")).unwrap();
    let strip = |s: &str| s.lines().filter(|l| !l.starts_with('#')).collect::<Vec<_>>().join("\n");
    assert_eq!(strip(&toml_text), strip(&shipped));
    assert!(
        toml_text.contains("gamma_link = 1.1824623105")
            && toml_text.contains("predict_horizon_sec = 0.0056165844")
    );
}

#[test]
fn import_of_best_json_keeps_companion_keys_and_reports_them() {
    let (toml_text, err) =
        import(&companion("data/optuna_trials/nuss_optuna_break_baseline_best.json"));
    assert!(
        toml_text.contains("\n[companion]\n") && toml_text.contains("disturb_mode = \"mixed\"")
    );
    assert!(
        toml_text.contains("rbf_nodes = 11\n") && toml_text.contains("command_sign = -1\n"),
        "integers stored as floats"
    );
    assert!(err.contains("[companion]") && err.contains("pulse_current_raw_max"), "{err}");
    // And the result loads as a config.
    let p = tmp("imported.toml");
    std::fs::write(&p, &toml_text).unwrap();
    npid::config::Config::load(&p).unwrap();
    // best_attrs.params only.
    let json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(companion(
            "data/optuna_trials/nussbaum_plus_optuna_20260409_best.json",
        ))
        .unwrap(),
    )
    .unwrap();
    let p = tmp("attrs.json");
    std::fs::write(&p, serde_json::json!({"best_attrs": json["best_attrs"]}).to_string()).unwrap();
    let (t, err) = import(&p);
    assert!(t.contains("k_delta = 0.12971991539791272"));
    assert!(err.contains("`tail_kd` absent"), "{err}");
}

#[test]
fn import_refuses_out_of_range_values() {
    let p = tmp("bad.json");
    let mut json: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(companion(
            "data/optuna_trials/nussbaum_plus_optuna_20260409_best.json",
        ))
        .unwrap(),
    )
    .unwrap();
    json["best_params"]["qd_lpf_alpha"] = serde_json::json!(2.0);
    std::fs::write(&p, json.to_string()).unwrap();
    let out = bin().arg("import").arg(&p).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("tracking.qd_lpf_alpha"));
}
