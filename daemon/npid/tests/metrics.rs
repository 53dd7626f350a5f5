//! Metrics and the tuner score against the companion's published numbers.

mod common;
use npid::metrics::{percentile, ErrorStats, MetricsContext, RunMetrics, ScoreInputs, Tuner};
use npid::replay::replay;

#[test]
fn percentile_is_linear_interpolation() {
    assert_eq!(percentile(&[1.0, 2.0, 3.0, 4.0, 5.0], 50.0), 3.0);
    assert!((percentile(&[1.0, 2.0, 3.0, 4.0], 95.0) - 3.85).abs() < 1e-12);
    let s = ErrorStats::of(&[0.0, (3f64).to_radians(), -(4f64).to_radians()]);
    assert!((s.mae_deg - 7.0 / 3.0).abs() < 1e-12);
    assert!((s.rmse_deg - (25.0f64 / 3.0).sqrt()).abs() < 1e-12);
    assert!((s.max_deg - 4.0).abs() < 1e-12);
}

#[test]
fn archive_penalties_are_reproduced() {
    // The 24-trial archive: penalised trials scored 1e6 + 100 * excess (zeta growth over 0.18,
    // tail P95 over 8 deg); unpenalised trials get no penalty.
    let text = std::fs::read_to_string(common::companion(
        "data/optuna_trials/nussbaum_plus_optuna_20260409_trials.csv",
    ))
    .unwrap();
    let mut rdr = text.lines();
    let header: Vec<&str> = rdr.next().unwrap().split(',').collect();
    let idx = |n: &str| header.iter().position(|h| *h == n).unwrap();
    let (i_score, i_zg, i_tail) = (idx("score"), idx("zeta_growth"), idx("tail_p95_abs_e_deg"));
    let tuner = Tuner::default();
    let (mut penalised, mut n) = (0, 0);
    for line in rdr {
        // params_json (last) holds commas; the metric columns before it do not.
        let f: Vec<&str> = line.split(',').collect();
        let num = |i: usize| f[i].parse::<f64>().unwrap();
        let m = ScoreInputs {
            samples: 1440,
            mae_deg: 0.0,
            rmse_deg: 0.0,
            p95_deg: 0.0,
            max_deg: 0.0,
            sat_ratio: 0.0,
            effort_ratio: 0.0,
            span_ratio: 1.0,
            u_activity_ratio: 0.0,
            zeta_abs_max: 0.0,
            u_max: 0.0,
            zeta_growth: num(i_zg),
            tail_p95_deg: Some(num(i_tail)),
        };
        let score = num(i_score);
        match tuner.penalty(&m) {
            Some(p) => {
                assert!((p - score).abs() < 1e-6, "penalty {p} vs {score}");
                penalised += 1;
            }
            None => assert!(score < 1e5, "{score}"),
        }
        n += 1;
    }
    assert_eq!((n, penalised), (24, 3));
}

#[test]
fn score_j_by_hand_and_hard_filters() {
    let t = Tuner { r_u_min: 0.2, ..Tuner::default() };
    let m = ScoreInputs {
        samples: 100,
        mae_deg: 1.0,
        rmse_deg: 2.0,
        p95_deg: 3.0,
        max_deg: 4.0,
        sat_ratio: 0.1,
        effort_ratio: 0.2,
        span_ratio: 0.9,
        u_activity_ratio: 0.1,
        zeta_abs_max: 21.0,
        u_max: 0.06,
        zeta_growth: 0.1,
        tail_p95_deg: None,
    };
    // 1 + 1.2 + 0.6 + 0.12 + 1.5 + 0.1 + 0.8 + 0.8 + 0.1 + 0.003
    assert!((t.score_j(&m) - 6.223).abs() < 1e-12, "{}", t.score_j(&m));
    assert!(t.reject(&m).is_none());
    assert!(t.reject(&ScoreInputs { samples: 39, ..m }).is_some());
    assert!(t.reject(&ScoreInputs { span_ratio: 1.41, ..m }).is_some());
    assert!(t.reject(&ScoreInputs { max_deg: 25.1, ..m }).is_some());
    assert!(t.reject(&ScoreInputs { p95_deg: 12.1, ..m }).is_some());
}

#[test]
fn headline_window_metrics() {
    let cfg = common::config("headline.toml");
    let r =
        replay(&cfg.to_params(), &common::headline_log(), &["kappa_delta".to_string()]).unwrap();
    let ctx = MetricsContext {
        max_control: 0.0632,
        max_current_raw: 39.0,
        frequency_hz: Some(0.05),
        step_start_sec: None,
        tail_sec: 0.0,
    };
    let m = RunMetrics::compute(&r.samples, &ctx);
    // Published (full 300 s): zeta_start 0.885692967, first crossing of 1.0 at 31.083464 s.
    assert_eq!(m.zeta_start, 0.885692967);
    assert!((m.cross["z=1.0"].unwrap() - 31.083464).abs() < 1e-5);
    // The 45 s window tracks well: span and amplitude near 1, small lag, high correlation.
    assert!(m.errors.mae_deg > 0.5 && m.errors.mae_deg < 2.0, "{}", m.errors.mae_deg);
    assert!(m.correlation > 0.95 && m.span_ratio > 0.8 && m.span_ratio < 1.4, "{m:?}");
    assert!(m.amplitude_ratio.unwrap() > 0.9 && m.amplitude_ratio.unwrap() < 1.1, "{m:?}");
    // The run's largest error (published max_deg over 300 s) falls inside this window.
    assert!((m.errors.max_deg - 6.529984034231398).abs() < 1e-8, "{}", m.errors.max_deg);
    assert!(m.u_sat_ratio > 0.0 && m.u_sat_ratio < 0.05, "{}", m.u_sat_ratio);
    let json = serde_json::to_value(&m).unwrap();
    for k in [
        "mae_deg",
        "rmse_deg",
        "p95_deg",
        "max_deg",
        "u_sat_ratio",
        "zeta_growth",
        "cross",
        "zeta_dot_p95",
    ] {
        assert!(json.get(k).is_some(), "{k}");
    }
}
