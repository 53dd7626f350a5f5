//! Replay of the published hardware logs: the headline run and the direct baseline (paper-pure).
//! Every reproduced column is held to 1e-6 without forcing anything.

mod common;
use npid::config::{Config, PhiFormName};
use npid::rbf::{phi_rotated, RbfParams, MAX_RBF_NODES};
use npid::replay::{replay, replay_with, Log, Report, TimeStamps};

/// goal_current_raw is printed with 3 decimals.
const GOAL_PRINT_TOL: f64 = 0.5e-3 + 1e-9;

/// Columns each log has that the controller reproduces (forced columns excepted).
const HEADLINE_COLUMNS: usize = 23;
const PURE_COLUMNS: usize = 16;

fn tol(column: &str) -> f64 {
    if column == "goal_current_raw" {
        GOAL_PRINT_TOL
    } else {
        1e-6
    }
}

/// dev <= tol(column); false for NaN, so a NaN deviation counts as over.
fn within(column: &str, dev: f64) -> bool {
    dev <= tol(column)
}

/// Every compared column within its tolerance; returns the ones that are not, for messages.
fn over(r: &Report) -> Vec<String> {
    r.columns
        .iter()
        .filter(|(c, d)| !within(c, d.max_abs_dev))
        .map(|(c, d)| format!("{c}: {:.3e} at row {}", d.max_abs_dev, d.row))
        .collect()
}

fn pure_log() -> Log {
    let text = std::fs::read_to_string(common::companion(
        "data/best_results/raw/nussbaum_compare_pure_300.csv",
    ))
    .unwrap();
    Log::parse(&text).unwrap()
}

fn cases() -> [(&'static str, Config, Log, usize, usize); 2] {
    [
        (
            "headline",
            common::config("headline.toml"),
            common::headline_log(),
            1080,
            HEADLINE_COLUMNS,
        ),
        ("paper-pure", common::config("paper-pure.toml"), pure_log(), 3600, PURE_COLUMNS),
    ]
}

#[test]
fn every_column_within_1e6_without_force() {
    for (name, cfg, log, rows, ncols) in cases() {
        let r = replay(&cfg.to_params(), &log, &[]).unwrap();
        assert_eq!(r.rows, rows, "{name}");
        assert_eq!(
            r.columns.len(),
            ncols,
            "{name}: {:?}",
            r.columns.iter().map(|c| c.0).collect::<Vec<_>>()
        );
        for c in [
            "kappa_delta",
            "psi_hat_norm",
            "zeta",
            "zeta_dot",
            "nussbaum_n",
            "u_cmd",
            "current_from_u_raw",
            "goal_current_raw",
            "psi",
        ] {
            assert!(r.deviation(c).is_some(), "{name}: {c} not compared");
        }
        assert!(over(&r).is_empty(), "{name}: {:?}", over(&r));
        assert_eq!(r.trips, 0, "{name}");
    }
}

#[test]
fn forced_internals_keep_everything_else_within_1e6() {
    for (name, cfg, log, _, ncols) in cases() {
        for force in [
            &["kappa_delta"][..],
            &["psi_hat_norm"],
            &["zeta"],
            &["kappa_delta", "zeta", "psi_hat_norm", "goal_current_raw"],
        ] {
            let force: Vec<String> = force.iter().map(|s| s.to_string()).collect();
            let r = replay(&cfg.to_params(), &log, &force).unwrap();
            for f in &force {
                assert!(r.deviation(f).is_none(), "forced columns are not compared");
            }
            assert_eq!(r.columns.len(), ncols - force.len(), "{name} {force:?}");
            assert!(over(&r).is_empty(), "{name} {force:?}: {:?}", over(&r));
        }
    }
}

#[test]
fn published_zeta_crossings() {
    // The headline crosses zeta = 1.0 on the same sample as the published run (31.083464 s).
    let cfg = common::config("headline.toml");
    let r = replay(&cfg.to_params(), &common::headline_log(), &[]).unwrap();
    let z = r.samples.iter().find(|s| s.law.zeta >= 1.0).expect("zeta crosses 1.0");
    assert!((z.t - 31.083464).abs() < 1e-5, "{}", z.t);
    // paper-pure crosses 1.0, 1.2 and 1.4 inside the window, at the published times.
    let params = common::config("paper-pure.toml").to_params();
    match params.law {
        npid::Law::Npid(p) => assert!(p.is_direct_baseline()),
        _ => panic!("paper-pure is an NPID config"),
    }
    let r = replay(&params, &pure_log(), &[]).unwrap();
    let m = npid::metrics::RunMetrics::compute(
        &r.samples,
        &npid::metrics::MetricsContext {
            max_control: 0.0632,
            max_current_raw: 39.0,
            frequency_hz: Some(0.05),
            step_start_sec: None,
            tail_sec: 0.0,
        },
    );
    assert!((m.cross["z=1.0"].unwrap() - 40.791764).abs() < 1e-5, "{:?}", m.cross);
    assert!((m.cross["z=1.2"].unwrap() - 104.750126).abs() < 1e-5, "{:?}", m.cross);
    assert!((m.cross["z=1.4"].unwrap() - 146.958571).abs() < 1e-5, "{:?}", m.cross);
    assert_eq!(m.cross["z=pi/2"], None);
}

#[test]
fn the_step_publishes_the_weight_vector() {
    let cfg = common::config("headline.toml");
    let r = replay(&cfg.to_params(), &common::headline_log(), &[]).unwrap();
    let last = r.samples.last().unwrap();
    assert_eq!(last.law.psi_hat().len(), 11);
    let n: f64 = last.law.psi_hat().iter().map(|w| w * w).sum::<f64>().sqrt();
    assert!(n > 0.0 && (n - last.law.psi_hat_norm).abs() <= 1e-15 * n);
    assert!(last.law.psi_hat[11..].iter().all(|w| *w == 0.0));
}

/// The replay must be able to fail. Each change moves the named column beyond `min_dev`.
#[test]
fn a_wrong_parameter_is_detected() {
    type Edit = fn(&mut Config);
    let cases: [(&str, Edit, &str, f64); 9] = [
        ("gamma_link x1.01", |c| c.npid.gamma_link *= 1.01, "psi", 1e-4),
        ("predict_horizon x2", |c| c.tracking.predict_horizon_sec *= 2.0, "e_rad", 1e-6),
        // FINDINGS.md: width x1.0001 misses kappa by 3e-5, 1.46 by 7e-4, centres +-3.0 by 5.7e-3.
        ("rbf_width x1.0001", |c| c.npid.rbf_width *= 1.0001, "kappa_delta", 1e-5),
        ("rbf_width 1.46", |c| c.npid.rbf_width = 1.46, "kappa_delta", 1e-4),
        (
            "centres +-3.0",
            |c| (c.npid.rbf_center_min, c.npid.rbf_center_max) = (-3.0, 3.0),
            "kappa_delta",
            1e-3,
        ),
        ("rbf_nodes 10", |c| c.npid.rbf_nodes = 10, "kappa_delta", 1e-3),
        ("part A regressor", |c| c.npid.phi_form = PhiFormName::PaperA, "kappa_delta", 1e-3),
        ("alpha x1.001", |c| c.npid.alpha *= 1.001, "kappa_delta", 1e-5),
        ("sigma_mod x1.01", |c| c.npid.sigma_mod *= 1.01, "psi_hat_norm", 1e-5),
    ];
    for (what, edit, column, min_dev) in cases {
        for (name, mut cfg, log, _, _) in cases_for(&["headline", "paper-pure"]) {
            edit(&mut cfg);
            let r = replay(&cfg.to_params(), &log, &[]).unwrap();
            let d = r.deviation(column).unwrap().max_abs_dev;
            assert!(d > min_dev, "{name}, {what}: {column} only off by {d:e}");
        }
    }
}

fn cases_for(names: &[&str]) -> Vec<(&'static str, Config, Log, usize, usize)> {
    cases().into_iter().filter(|c| names.contains(&c.0)).collect()
}

/// The NN term alone, driven by the log's own e, e_dot, q_ref - e and Psi (as FINDINGS.md
/// section 1 did), with the centres of input d rotated by `rotation * d` nodes. Returns the max
/// abs deviation of (kappa_delta, psi_hat_norm).
fn nn_term_from_log(cfg: &Config, log: &Log, rotation: usize) -> (f64, f64) {
    let n = &cfg.npid;
    let rbf = RbfParams {
        rbf_nodes: n.rbf_nodes,
        rbf_width: n.rbf_width,
        rbf_center_min: n.rbf_center_min,
        rbf_center_max: n.rbf_center_max,
    };
    let col = |name: &str| log.index(name).unwrap();
    let (ie, ied, iqr, ipsi, iu, ik, inorm) = (
        col("e_rad"),
        col("e_dot_rad_s"),
        col("q_ref_rad"),
        col("psi"),
        col("u_cmd"),
        col("kappa_delta"),
        col("psi_hat_norm"),
    );
    let dt = 1.0 / cfg.run.rate;
    let mut w = [0.0; MAX_RBF_NODES];
    let mut buf = [0.0; MAX_RBF_NODES];
    let (mut dk, mut dn) = (0.0f64, 0.0f64);
    for r in &log.rows {
        let (e, psi) = (r[ie], r[ipsi]);
        let phi = phi_rotated(&rbf, &[e, r[ied], r[iqr] - e, psi], rotation, &mut buf);
        let kappa: f64 = n.alpha * phi.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>();
        if r[iu].abs() < n.max_control {
            for (wi, p) in w.iter_mut().zip(phi) {
                *wi += dt * n.gamma_adapt * (n.alpha * psi * psi * p - n.sigma_mod * *wi);
            }
        }
        let norm = w.iter().map(|x| x * x).sum::<f64>().sqrt();
        dk = dk.max((kappa - r[ik]).abs());
        dn = dn.max((norm - r[inorm]).abs());
    }
    (dk, dn)
}

#[test]
fn only_rotated_centres_reproduce_the_nn_term() {
    for (name, cfg, log, _, _) in cases() {
        // Rotation 1 (the deployed layout) reproduces the NN columns at print precision
        // (FINDINGS.md: 3.1e-10 / 1.2e-10 headline, 1.06e-10 paper-pure) ...
        let (dk, dn) = nn_term_from_log(&cfg, &log, 1);
        assert!(dk < 1e-8 && dn < 1e-8, "{name}: kappa {dk:e}, norm {dn:e}");
        // ... unrotated (diagonal) centres, or any other rotation, do not.
        for rot in [0, 2, 3] {
            let (dk, dn) = nn_term_from_log(&cfg, &log, rot);
            assert!(dk > 1e-3 || dn > 1e-3, "{name}, rotation {rot}: kappa {dk:e}, norm {dn:e}");
        }
    }
}

#[test]
fn printed_time_stamps_explain_the_residual() {
    // With t as printed (1 us) q_ref moves by up to ~3e-8 rad. Most columns stay within 1e-6,
    // but psi_dot (a difference over 1/24 s) moves by ~3e-6, current_from_u_raw (210 u) by
    // ~6e-6 to 9e-6 and goal_current_raw just past its print tolerance: why the replay refines
    // t within its print precision by default.
    for (name, cfg, log, _, _) in cases() {
        let r = replay_with(&cfg.to_params(), &log, &[], TimeStamps::Logged).unwrap();
        let mut bad: Vec<&str> =
            r.columns.iter().filter(|(c, d)| !within(c, d.max_abs_dev)).map(|(c, _)| *c).collect();
        bad.sort();
        assert_eq!(bad, ["current_from_u_raw", "goal_current_raw", "psi_dot"], "{name}");
        assert!(r.deviation("q_ref_rad").unwrap().max_abs_dev < 1e-7);
        assert!(r.deviation("psi_dot").unwrap().max_abs_dev < 1e-5);
        assert!(r.deviation("current_from_u_raw").unwrap().max_abs_dev < 1e-5);
        assert!(r.deviation("goal_current_raw").unwrap().max_abs_dev < 0.51e-3);
    }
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
        Err(LogError::NotANumber { row, column, .. }) => {
            assert_eq!((row, column.as_str()), (1, "qd_meas_rad_s"))
        }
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
