//! The open-loop fitted plant (config/plant/ned3pro-wrist-openloop.toml, written by `fit-plant`) against the
//! published hardware logs: driven open-loop by the logged Goal Current register in multiple-
//! shooting segments (plant::fit), it must reproduce the logged positions of BOTH logs (the
//! headline log it was fitted on and the pure log it was not) within the stated RMSE, beat the
//! trivial "stays where it started" predictor, and the datasheet defaults must do markedly worse.

use std::path::PathBuf;

use plant::fit::{self, Drive, Log, Segment, HEADLINE_LOG, PURE_LOG, SEGMENT_S};
use plant::JointParams;

/// Stated position RMSE bounds (deg) of the fitted file, open loop, 3 s multiple shooting.
const HEADLINE_POS_RMSE_DEG: f64 = 1.9;
const PURE_POS_RMSE_DEG: f64 = 2.4;
/// Stated velocity RMSE bounds (rad/s) against the Present Velocity register.
const HEADLINE_VEL_RMSE: f64 = 0.11;
const PURE_VEL_RMSE: f64 = 0.065;

fn data(name: &str) -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../../shared/data/companion/data/best_results/raw/"
    ))
    .join(name)
}

fn fitted() -> JointParams {
    JointParams::load(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/plant/ned3pro-wrist-openloop.toml"
    ))
    .unwrap()
}

fn log(which: (&str, f64)) -> (Log, Vec<Segment>) {
    let l = Log::load(data(which.0), which.1).unwrap();
    let s = fit::segments(&l, SEGMENT_S);
    (l, s)
}

#[test]
fn log_parsing_recovers_integer_registers() {
    let (l, segs) = log(HEADLINE_LOG);
    assert_eq!(l.len(), 1080);
    // Present Velocity recovered from the filtered column is whole LSB (checked before rounding
    // by re-filtering: the filter of the recovered registers reproduces the column).
    let text = std::fs::read_to_string(data(HEADLINE_LOG.0)).unwrap();
    let a = HEADLINE_LOG.1;
    let mut y = 0.0;
    for (k, line) in text.lines().skip(1).enumerate() {
        let qd: f64 = line.split(',').nth(4).unwrap().parse().unwrap();
        y = (1.0 - a) * y + a * l.vel_lsb[k] * plant::model::VELOCITY_LSB_RAD_S;
        assert!((y - qd).abs() < 1e-6, "row {k}: {y} vs {qd}");
    }
    assert!(l.vel_lsb.iter().all(|v| v.fract() == 0.0));
    // Segments tile the log from their first start, each starting at rest.
    assert!(segs.len() >= 10);
    for w in segs.windows(2) {
        assert_eq!(w[0].end, w[1].start);
    }
    assert_eq!(segs.last().unwrap().end, l.len());
    assert!(segs.iter().all(|s| l.vel_lsb[s.start] == 0.0));
}

#[test]
fn fitted_plant_reproduces_both_logs_and_defaults_do_not() {
    let p = fitted();
    let d = JointParams::default();
    let stays_put = JointParams {
        torque_constant_n_m_per_a: 0.01,
        static_friction_n_m: 4.0,
        ..JointParams::default()
    };
    for (which, pos_bound, vel_bound) in [
        (HEADLINE_LOG, HEADLINE_POS_RMSE_DEG, HEADLINE_VEL_RMSE),
        (PURE_LOG, PURE_POS_RMSE_DEG, PURE_VEL_RMSE),
    ] {
        let (l, segs) = log(which);
        let q = fit::evaluate(&p, &l, &segs, Drive::GoalRegister);
        let qd = fit::evaluate(&d, &l, &segs, Drive::GoalRegister);
        let q0 = fit::evaluate(&stays_put, &l, &segs, Drive::GoalRegister);
        eprintln!(
            "{}: fitted {:.3} deg / {:.4} rad/s; defaults {:.3} deg; stays-put {:.3} deg",
            which.0,
            q.pos_rmse_deg(),
            q.vel_rmse_rad_s,
            qd.pos_rmse_deg(),
            q0.pos_rmse_deg()
        );
        assert!(
            q.pos_rmse_deg() < pos_bound,
            "{}: position RMSE {:.3} deg >= {pos_bound}",
            which.0,
            q.pos_rmse_deg()
        );
        assert!(
            q.vel_rmse_rad_s < vel_bound,
            "{}: velocity RMSE {:.4} >= {vel_bound}",
            which.0,
            q.vel_rmse_rad_s
        );
        // Better than predicting no motion at all, and the datasheet defaults are far worse.
        assert!(
            q.pos_rmse_deg() < 0.6 * q0.pos_rmse_deg(),
            "{}: no better than stays-put",
            which.0
        );
        assert!(
            qd.pos_rmse_deg() > 5.0 * q.pos_rmse_deg(),
            "{}: defaults {:.3} deg not markedly worse",
            which.0,
            qd.pos_rmse_deg()
        );
    }
}

#[test]
fn fitted_file_keeps_datasheet_values() {
    let p = fitted();
    let d = JointParams::default();
    assert_eq!(p.torque_constant_n_m_per_a, d.torque_constant_n_m_per_a);
    assert_eq!(p.backlash_rad, d.backlash_rad);
    assert_eq!(p.rail_stall_current_a, d.rail_stall_current_a);
    assert_eq!(p.rail_no_load_speed_rad_s, d.rail_no_load_speed_rad_s);
    // Every key is in the file, each preceded by a comment.
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../config/plant/ned3pro-wrist-openloop.toml"
    ))
    .unwrap();
    let lines: Vec<&str> = text.lines().collect();
    for k in plant::params::KEYS {
        let i = lines
            .iter()
            .position(|l| l.starts_with(&format!("{k} =")))
            .unwrap_or_else(|| panic!("{k} missing"));
        assert!(i > 0 && lines[i - 1].starts_with('#'), "{k} has no comment");
    }
}

#[test]
fn nelder_mead_finds_a_quadratic_minimum() {
    let f = |x: &[f64]| (x[0] - 1.0).powi(2) + 10.0 * (x[1] + 2.0).powi(2) + 1.0;
    let (x, c) = fit::nelder_mead(f, &[0.0, 0.0], &[0.5, 0.5], 2000, 1e-14);
    assert!((x[0] - 1.0).abs() < 1e-4 && (x[1] + 2.0).abs() < 1e-4, "{x:?}");
    assert!((c - 1.0).abs() < 1e-8);
}

#[test]
fn apply_and_coordinates_round_trip() {
    let p = JointParams {
        gravity_torque_n_m: 0.1,
        gravity_down_angle_rad: 2.4,
        link_inertia_kg_m2: 0.0,
        static_friction_rise_s: 0.2,
        ..JointParams::default()
    };
    let free = fit::ALL_FREE;
    let x = fit::coordinates(&p, &free);
    let back = fit::apply(&p, &free, &x);
    for ((k, a, ..), (_, b, ..)) in p.ranges().iter().zip(back.ranges().iter()) {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(1e-300), "{k}: {a} vs {b}");
    }
}
