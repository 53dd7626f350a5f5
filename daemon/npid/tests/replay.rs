//! Replay of the published headline log (issue 3, item 3).

mod common;
use npid::replay::{replay, replay_with, TimeStamps};

/// Columns that do not depend on the RBF regressor Phi.
const PHI_FREE: [&str; 13] = [
    "q_ref_rad",
    "qd_ref_rad_s",
    "qd_meas_rad_s",
    "e_rad",
    "e_dot_rad_s",
    "e_int",
    "psi",
    "psi_dot",
    "u_aux",
    "u_fric",
    "tail_activation",
    "max_control_eff",
    "max_current_slew_eff_raw_s",
];

/// Downstream of kappa_delta: reproducible once it is forced.
const DOWNSTREAM: [&str; 5] = ["nussbaum_n", "zeta", "zeta_dot", "u_cmd", "current_from_u_raw"];

/// goal_current_raw is printed with 3 decimals.
const GOAL_PRINT_TOL: f64 = 0.5e-3 + 1e-6;

#[test]
fn headline_phi_free_columns_within_1e6() {
    let cfg = common::config("headline.toml");
    let r = replay(&cfg.to_params(), &common::headline_log(), &[]).unwrap();
    assert_eq!(r.rows, 1080);
    for c in PHI_FREE {
        let d = r.deviation(c).unwrap_or_else(|| panic!("column {c} not compared"));
        assert!(d.max_abs_dev <= 1e-6, "{c}: {d:?}");
    }
}

#[test]
fn headline_forced_kappa_holds_downstream_within_1e6() {
    let cfg = common::config("headline.toml");
    let r = replay(&cfg.to_params(), &common::headline_log(), &["kappa_delta".to_string()]).unwrap();
    assert!(r.deviation("kappa_delta").is_none(), "forced columns are not compared");
    for c in PHI_FREE.iter().chain(DOWNSTREAM.iter()) {
        let d = r.deviation(c).unwrap();
        assert!(d.max_abs_dev <= 1e-6, "{c}: {d:?}");
    }
    let g = r.deviation("goal_current_raw").unwrap();
    assert!(g.max_abs_dev <= GOAL_PRINT_TOL, "goal_current_raw: {g:?}");
    // psi_hat follows the scalar update with Phi = kappa / psi_hat_prev only to ~1e-3 relative
    // (npid.md B.7); a bound, not a claim of identity.
    let p = r.deviation("psi_hat_norm").unwrap();
    assert!(p.max_abs_dev <= 1e-3, "psi_hat_norm: {p:?}");
    // The forced run crosses zeta = 1.0 on the same sample as the published run (31.083464 s).
    let z = r.samples.iter().find(|s| s.law.zeta >= 1.0).expect("zeta crosses 1.0");
    assert!((z.t - 31.083464).abs() < 1e-5, "{}", z.t);
}

#[test]
fn a_wrong_parameter_is_detected() {
    // The replay must be able to fail: a 1 % change of gamma_link moves psi far beyond 1e-6.
    let mut cfg = common::config("headline.toml");
    cfg.npid.gamma_link *= 1.01;
    let r = replay(&cfg.to_params(), &common::headline_log(), &[]).unwrap();
    assert!(r.deviation("psi").unwrap().max_abs_dev > 1e-4);
    // And so does a wrong velocity-filter coefficient in e (via the latency prediction).
    let mut cfg = common::config("headline.toml");
    cfg.tracking.predict_horizon_sec *= 2.0;
    let r = replay(&cfg.to_params(), &common::headline_log(), &[]).unwrap();
    assert!(r.deviation("e_rad").unwrap().max_abs_dev > 1e-6);
}

#[test]
fn printed_time_stamps_explain_the_residual() {
    // With t as printed (1 us), q_ref is still within 1e-7 but psi_dot (a difference over
    // 1/24 s) moves by ~3e-6: why the replay refines t within its print precision.
    let cfg = common::config("headline.toml");
    let r = replay_with(&cfg.to_params(), &common::headline_log(), &[], TimeStamps::Logged).unwrap();
    assert!(r.deviation("q_ref_rad").unwrap().max_abs_dev < 1e-7);
    assert!(r.deviation("psi_dot").unwrap().max_abs_dev > 1e-6);
}

#[test]
fn unknown_force_column_is_refused() {
    let cfg = common::config("headline.toml");
    let e = replay(&cfg.to_params(), &common::headline_log(), &["u_cmd".to_string()]).unwrap_err();
    assert!(e.to_string().contains("u_cmd"), "{e}");
}

#[test]
fn malformed_logs_name_the_row() {
    use npid::replay::{Log, LogError};
    let bad = "t,q_meas_rad,qd_meas_rad_s\n0,1,0\n0.04,1,zz\n";
    match Log::parse(bad) {
        Err(LogError::NotANumber { row, column, .. }) => assert_eq!((row, column.as_str()), (1, "qd_meas_rad_s")),
        other => panic!("{other:?}"),
    }
    let short = "t,q_meas_rad,qd_meas_rad_s\n0,1,0\n0.04,1\n";
    assert!(matches!(Log::parse(short), Err(LogError::FieldCount { row: 1, .. })));
    // NaN parses as a float but is refused by the controller with its row.
    let nan = "t,q_meas_rad,qd_meas_rad_s\n0,1,0\n0.04,NaN,0\n";
    let log = Log::parse(nan).unwrap();
    let cfg = common::config("headline.toml");
    match replay(&cfg.to_params(), &log, &[]) {
        Err(LogError::Step { row: 1, source: npid::StepError::NonFinite { .. } }) => {}
        other => panic!("{other:?}"),
    }
    let missing = Log::parse("t,q\n0,1\n").unwrap();
    assert!(matches!(replay(&cfg.to_params(), &missing, &[]), Err(LogError::MissingColumn(_))));
}

fn pure_log() -> npid::replay::Log {
    let text = std::fs::read_to_string(common::companion("data/best_results/raw/nussbaum_compare_pure_300.csv")).unwrap();
    npid::replay::Log::parse(&text).unwrap()
}

#[test]
fn paper_pure_recovered_parameters_replay() {
    let cfg = common::config("paper-pure.toml");
    let params = cfg.to_params();
    match params.law {
        npid::Law::Npid(p) => assert!(p.is_direct_baseline()),
        _ => panic!("paper-pure is an NPID config"),
    }
    let log = pure_log();
    let r = replay(&params, &log, &[]).unwrap();
    assert_eq!(r.rows, 3600);
    for c in ["q_ref_rad", "qd_ref_rad_s", "qd_meas_rad_s", "e_rad", "e_dot_rad_s", "e_int", "psi", "psi_dot"] {
        let d = r.deviation(c).unwrap();
        assert!(d.max_abs_dev <= 1e-6, "{c}: {d:?}");
    }
    let r = replay(&params, &log, &["kappa_delta".to_string()]).unwrap();
    for c in ["nussbaum_n", "zeta", "zeta_dot", "u_cmd", "current_from_u_raw"] {
        let d = r.deviation(c).unwrap();
        assert!(d.max_abs_dev <= 1e-6, "{c}: {d:?}");
    }
    assert!(r.deviation("goal_current_raw").unwrap().max_abs_dev <= GOAL_PRINT_TOL);
    assert!(r.deviation("psi_hat_norm").unwrap().max_abs_dev <= 1e-4);
    // zeta crosses 1.0 and 1.2 inside the window, at the published times.
    let m = npid::metrics::RunMetrics::compute(
        &r.samples,
        &npid::metrics::MetricsContext { max_control: 0.0632, max_current_raw: 39.0, frequency_hz: Some(0.05), step_start_sec: None, tail_sec: 0.0 },
    );
    assert!((m.cross["z=1.0"].unwrap() - 40.791764).abs() < 1e-5, "{:?}", m.cross);
    assert!((m.cross["z=1.2"].unwrap() - 104.750126).abs() < 1e-5, "{:?}", m.cross);
    assert!((m.cross["z=1.4"].unwrap() - 146.958571).abs() < 1e-5, "{:?}", m.cross);
    assert_eq!(m.cross["z=pi/2"], None);
}
