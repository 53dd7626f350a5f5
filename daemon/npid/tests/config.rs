//! Config refusal: unknown keys and out-of-range values, with file, key and range in the message.

mod common;
use npid::config::Config;

fn headline_text() -> String {
    std::fs::read_to_string(common::repo().join("config/headline.toml")).unwrap()
}

#[test]
fn every_shipped_config_loads() {
    let mut n = 0;
    for dir in ["config", "config/trials"] {
        for entry in std::fs::read_dir(common::repo().join(dir)).unwrap() {
            let p = entry.unwrap().path();
            // Daemon configs (npidd-*.toml) are checked by the daemon's own tests.
            let daemon = p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("npidd-"));
            if p.extension().is_some_and(|e| e == "toml") && !daemon {
                let cfg = Config::load(&p).unwrap_or_else(|e| panic!("{e}"));
                let _ = cfg.to_params();
                n += 1;
            }
        }
    }
    assert!(n >= 27, "only {n} configs");
}

#[test]
fn unknown_key_is_refused_with_file_and_key() {
    let text = headline_text().replace("k_delta = ", "k_dleta = ");
    let e = Config::from_toml_str(&text, "bad.toml").unwrap_err().to_string();
    assert!(e.contains("bad.toml") && e.contains("k_dleta"), "{e}");
    let text = headline_text().replace("\n[guard]\n", "\n[guard]\nzeta_guard = 3.0\n");
    let e = Config::from_toml_str(&text, "bad2.toml").unwrap_err().to_string();
    assert!(e.contains("bad2.toml") && e.contains("zeta_guard"), "{e}");
    // ... but the [companion] table takes anything.
    let text = headline_text().replace("\n[companion]\n", "\n[companion]\nwhatever = 1\n");
    Config::from_toml_str(&text, "ok.toml").unwrap();
}

#[test]
fn out_of_range_names_file_key_and_range() {
    let cases = [
        ("qd_lpf_alpha = 0.1383932134", "qd_lpf_alpha = 1.5", "tracking.qd_lpf_alpha", "(0, 1]"),
        ("command_sign = -1", "command_sign = 2", "deploy.command_sign", "{-1, 1}"),
        ("rbf_nodes = 11", "rbf_nodes = 64", "npid.rbf_nodes", "[1, 32]"),
        ("max_control = 0.0632", "max_control = -0.0632", "npid.max_control", "(0, 100]"),
        (
            "tail_err_full_deg = 4.0",
            "tail_err_full_deg = 1.0",
            "npid.tail_err_full_deg",
            "(npid.tail_err_thresh_deg = 1.5, 180]",
        ),
        ("rate = 24.0", "rate = nan", "run.rate", "(0, 10000]"),
        ("q_abs_guard_deg = 35.0", "q_abs_guard_deg = 0.0", "guard.q_abs_guard_deg", "(0, 180]"),
    ];
    for (from, to, key, range) in cases {
        let text = headline_text();
        assert!(text.contains(from), "{from}");
        let e = Config::from_toml_str(&text.replace(from, to), "cfg.toml").unwrap_err().to_string();
        assert!(e.contains("cfg.toml") && e.contains(key) && e.contains(range), "{to}: {e}");
    }
}

#[test]
fn missing_required_key_and_wrong_type_are_refused() {
    let text = headline_text().replace("k_delta = 0.133634547\n", "");
    let e = Config::from_toml_str(&text, "m.toml").unwrap_err().to_string();
    assert!(e.contains("m.toml") && e.contains("k_delta"), "{e}");
    let text =
        headline_text().replace("reference_shape = \"sine\"", "reference_shape = \"square\"");
    assert!(Config::from_toml_str(&text, "m.toml").is_err());
}

#[test]
fn round_trip() {
    let cfg = common::config("headline.toml");
    let again = Config::from_toml_str(&cfg.to_toml_string(), "rt.toml").unwrap();
    assert_eq!(cfg, again);
}

#[test]
fn headline_matches_the_article_parameter_table() {
    // tables/article_best_params.csv (Table 6) and the run command must agree.
    let cfg = common::config("headline.toml");
    let v = toml::Value::try_from(&cfg).unwrap();
    let text =
        std::fs::read_to_string(common::companion("tables/article_best_params.csv")).unwrap();
    let mut n = 0;
    for line in text.lines().skip(1) {
        let (key, value) = line.split_once(',').unwrap();
        let want: f64 = value.parse().unwrap();
        let got = ["npid", "tracking", "deploy", "guard"]
            .iter()
            .find_map(|s| v.get(s).and_then(|t| t.get(key)))
            .unwrap_or_else(|| panic!("{key} not in config"));
        let got = got.as_float().or_else(|| got.as_integer().map(|i| i as f64)).unwrap();
        assert_eq!(got, want, "{key}");
        n += 1;
    }
    assert_eq!(n, 24);
}
