//! `fit-plant`: fits the joint model's few free parameters to the published hardware logs
//! (multiple shooting, open loop, driven by the logged Goal Current register) and writes
//! `config/plant/ned3pro-wrist-openloop.toml`, the open-loop average predictor (it averages the
//! stick-slip away). The default plant of `npid sim` is the closed-loop calibration of
//! `npid calibrate` (config/plant/ned3pro-wrist.toml). See `plant::fit`.
//!
//! `cargo run --release -p plant --bin fit-plant -- [--data DIR] [--out FILE] [--bootstrap N]`

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::Parser;
use plant::fit::{
    self, Drive, Free, Log, Quality, Segment, ALL_FREE, DEFAULT_FREE, HEADLINE_LOG, PURE_LOG,
    SEGMENT_S,
};
use plant::JointParams;

#[derive(Parser)]
#[command(about = "Fit the plant model to the published hardware logs")]
struct Args {
    /// Folder with the two companion logs.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/data/companion/data/best_results/raw"))]
    data: PathBuf,
    /// Output TOML.
    #[arg(long, default_value = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/plant/ned3pro-wrist-openloop.toml"))]
    out: PathBuf,
    /// Bootstrap resamples (over segments) for the uncertainties; 0 = none.
    #[arg(long, default_value_t = 16)]
    bootstrap: usize,
    /// Drive with the Present Current instead of the Goal Current register (comparison only).
    #[arg(long)]
    present_current: bool,
    /// Free parameters (comma-separated keys); default: plant::fit::DEFAULT_FREE (all but the lag).
    #[arg(long)]
    free: Option<String>,
    /// Multiple-shooting segment length, s.
    #[arg(long, default_value_t = SEGMENT_S)]
    segment: f64,
    /// Velocity scale of the cost, LSB.
    #[arg(long, default_value_t = 10.0)]
    vel_scale_lsb: f64,
    /// Only evaluate this parameter file on both logs (no fit).
    #[arg(long)]
    eval: Option<PathBuf>,
    /// Random global-search samples before the local fits (0 = start from the built-in guess).
    #[arg(long, default_value_t = 1500)]
    global: usize,
    /// Largest number of cost evaluations per Nelder-Mead run.
    #[arg(long, default_value_t = 1500)]
    evals: usize,
}

static VEL_SCALE: std::sync::OnceLock<f64> = std::sync::OnceLock::new();

fn cost(q: &Quality) -> f64 {
    fit::cost_with(
        q,
        fit::COST_POS_SCALE_RAD,
        *VEL_SCALE.get().unwrap_or(&fit::COST_VEL_SCALE_RAD_S),
    )
}

fn start_point() -> JointParams {
    // Starting guess: the datasheet defaults plus a gravity-like restoring load towards where the
    // joint drifts with zero current in both logs (~1590 ticks = 2.44 rad, the pre-centre angle).
    JointParams {
        gravity_torque_n_m: 0.1,
        gravity_down_angle_rad: 2.44,
        current_lag_s: 1e-3,
        position_noise_ticks: 0.0,
        velocity_noise_lsb: 0.0,
        ..JointParams::default()
    }
}

fn fit(
    base: &JointParams,
    free: &[Free],
    log: &Log,
    segs: &[Segment],
    drive: Drive,
    evals: usize,
    x0: &[f64],
) -> (Vec<f64>, f64) {
    let f = |x: &[f64]| cost(&fit::evaluate(&fit::apply(base, free, x), log, segs, drive));
    let step: Vec<f64> =
        free.iter().map(|f| if *f == Free::GravityDown { 0.1 } else { 0.5 }).collect();
    let (mut x, mut c) = fit::nelder_mead(f, x0, &step, evals, 1e-9);
    // Restarts from the best point with a fresh simplex (Nelder-Mead stalls on stick-slip costs).
    for r in 0..3 {
        let s: Vec<f64> = step.iter().map(|v| v * 0.5f64.powi(r + 1)).collect();
        let (x2, c2) = fit::nelder_mead(f, &x, &s, evals, 1e-9);
        if c2 < c {
            x = x2;
            c = c2;
        } else {
            break;
        }
    }
    (x, c)
}

/// Deterministic random search over a physically plausible box (in fit coordinates); returns the
/// best point. The stick-slip cost has many local minima, so the local fit starts from here.
fn global_search(
    base: &JointParams,
    free: &[Free],
    log: &Log,
    segs: &[Segment],
    drive: Drive,
    samples: usize,
) -> Vec<f64> {
    let bounds = |f: Free| -> (f64, f64) {
        match f {
            Free::Inertia => (1e-4f64.ln(), 2e-2f64.ln()),
            Free::Coulomb => (1e-3f64.ln(), 5e-2f64.ln()),
            Free::StaticExcess => (1e-3f64.ln(), 5e-2f64.ln()),
            Free::StribeckVelocity => (5e-3f64.ln(), 0.5f64.ln()),
            Free::Viscous => (1e-3f64.ln(), 0.3f64.ln()),
            Free::Gravity => (0.02f64.ln(), 0.5f64.ln()),
            Free::GravityDown => (2.2, 2.7),
            Free::Deadband => (1e-4f64.ln(), 4e-3f64.ln()),
            Free::Lag => (1e-4f64.ln(), 3e-2f64.ln()),
            Free::StaticRise => (1e-2f64.ln(), 3.0f64.ln()),
            Free::Backlash => (1e-4f64.ln(), 3e-2f64.ln()),
        }
    };
    let mut seed: u64 = 0x2545_F491_4F6C_DD1D;
    let mut uni = || {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        (seed >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut best = (fit::coordinates(base, free), f64::INFINITY);
    for _ in 0..samples {
        let x: Vec<f64> = free
            .iter()
            .map(|&f| {
                let (lo, hi) = bounds(f);
                lo + (hi - lo) * uni()
            })
            .collect();
        let c = cost(&fit::evaluate(&fit::apply(base, free, &x), log, segs, drive));
        if c < best.1 {
            best = (x, c);
        }
    }
    println!("global search: best of {samples} samples, cost {:.4}", best.1);
    best.0
}

fn show(name: &str, q: &Quality) -> String {
    format!(
        "{name}: position RMSE {:.3} deg (max {:.2} deg), velocity RMSE {:.4} rad/s ({:.2} LSB), {} rows",
        q.pos_rmse_deg(),
        q.pos_max_rad.to_degrees(),
        q.vel_rmse_rad_s,
        q.vel_rmse_rad_s / plant::model::VELOCITY_LSB_RAD_S,
        q.rows
    )
}

fn value(p: &JointParams, f: Free) -> f64 {
    match f {
        Free::Inertia => p.total_inertia_kg_m2(),
        Free::Coulomb => p.coulomb_friction_n_m,
        Free::StaticExcess => p.static_friction_n_m,
        Free::StribeckVelocity => p.stribeck_velocity_rad_s,
        Free::Viscous => p.viscous_friction_n_m_s_per_rad,
        Free::Gravity => p.gravity_torque_n_m,
        Free::GravityDown => p.gravity_down_angle_rad,
        Free::Deadband => p.current_deadband_a,
        Free::Lag => p.current_lag_s,
        Free::StaticRise => p.static_friction_rise_s,
        Free::Backlash => p.backlash_rad,
    }
}

fn main() -> ExitCode {
    let a = Args::parse();
    let load = |(name, alpha): (&str, f64)| Log::load(a.data.join(name), alpha);
    let (head, pure) = match (load(HEADLINE_LOG), load(PURE_LOG)) {
        (Ok(h), Ok(p)) => (h, p),
        (Err(e), _) | (_, Err(e)) => {
            eprintln!("fit-plant: {e}");
            return ExitCode::FAILURE;
        }
    };
    let _ = VEL_SCALE.set(a.vel_scale_lsb * plant::model::VELOCITY_LSB_RAD_S);
    let drive = if a.present_current { Drive::PresentCurrent } else { Drive::GoalRegister };
    let free: Vec<Free> = match &a.free {
        None => DEFAULT_FREE.to_vec(),
        Some(s) => {
            let names: Vec<&str> = s.split(',').map(str::trim).collect();
            ALL_FREE.iter().copied().filter(|f| names.contains(&f.name())).collect()
        }
    };
    let hs = fit::segments(&head, a.segment);
    let ps = fit::segments(&pure, a.segment);
    println!(
        "headline: {} rows, {} segments; pure: {} rows, {} segments",
        head.len(),
        hs.len(),
        pure.len(),
        ps.len()
    );
    let d = JointParams::default();
    let dq_h = fit::evaluate(&d, &head, &hs, drive);
    let dq_p = fit::evaluate(&d, &pure, &ps, drive);
    println!("{}", show("defaults, headline", &dq_h));
    println!("{}", show("defaults, pure    ", &dq_p));
    let zero_motion = |log: &Log, segs: &[Segment]| {
        // The trivial model "stays where it started" (a floor the fit must beat).
        let p = JointParams {
            torque_constant_n_m_per_a: 0.01,
            static_friction_n_m: 4.0,
            ..JointParams::default()
        };
        fit::evaluate(&p, log, segs, drive)
    };
    println!("{}", show("stays-put, headline", &zero_motion(&head, &hs)));
    println!("{}", show("stays-put, pure    ", &zero_motion(&pure, &ps)));

    if let Some(f) = &a.eval {
        let p = match JointParams::load(f) {
            Ok(p) => p,
            Err(e) => {
                eprintln!("fit-plant: {e}");
                return ExitCode::FAILURE;
            }
        };
        println!("{}", show("file, headline", &fit::evaluate(&p, &head, &hs, drive)));
        println!("{}", show("file, pure    ", &fit::evaluate(&p, &pure, &ps, drive)));
        return ExitCode::SUCCESS;
    }
    let base = start_point();
    let mut x0 = fit::coordinates(&base, &free);
    if a.global > 0 {
        x0 = global_search(&base, &free, &head, &hs, drive, a.global);
    }
    let (x, c) = fit(&base, &free, &head, &hs, drive, a.evals, &x0);
    let best = fit::apply(&base, &free, &x);
    let fq_h = fit::evaluate(&best, &head, &hs, drive);
    let fq_p = fit::evaluate(&best, &pure, &ps, drive);
    println!("fit cost {c:.4}");
    println!("{}", show("fitted, headline (fit)", &fq_h));
    println!("{}", show("fitted, pure (validation)", &fq_p));
    // Fit on the pure log alone too, as a cross-check of identifiability.
    let (xp, _) = fit(&base, &free, &pure, &ps, drive, a.evals, &x);
    let best_p = fit::apply(&base, &free, &xp);

    // Block bootstrap over headline segments.
    let mut boot: Vec<JointParams> = vec![];
    let mut seed: u64 = 0x9E37_79B9_7F4A_7C15;
    for b in 0..a.bootstrap {
        let mut rs = Vec::with_capacity(hs.len());
        for _ in 0..hs.len() {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            rs.push(hs[(seed % hs.len() as u64) as usize]);
        }
        let (xb, _) = fit(&base, &free, &head, &rs, drive, a.evals / 2, &x);
        boot.push(fit::apply(&base, &free, &xb));
        eprint!("\rbootstrap {}/{}", b + 1, a.bootstrap);
    }
    eprintln!();
    let sd = |f: Free| -> f64 {
        if boot.len() < 2 {
            return f64::NAN;
        }
        let v: Vec<f64> = boot.iter().map(|p| value(p, f)).collect();
        let m = v.iter().sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (v.len() - 1) as f64).sqrt()
    };
    for &f in &free {
        println!(
            "{:34} fit {:12.6e} +- {:10.3e} (bootstrap sd)   pure-log fit {:12.6e}   default {:12.6e}",
            f.name(),
            value(&best, f),
            sd(f),
            value(&best_p, f),
            value(&d, f)
        );
    }

    // The file.
    let mut s = String::new();
    let drive_name = if a.present_current {
        "Present Current of the next row"
    } else {
        "Goal Current register round(goal_current_raw)"
    };
    let _ = writeln!(s, "# Plant (joint model) parameters FITTED to the NED3 Pro wrist (joint 6, XM430-W350 at 12 V),");
    let _ = writeln!(s, "# current-control mode. Read by `plant::params::JointParams::load` (npid sim --plant FILE).");
    let _ = writeln!(s, "# WRITTEN BY `cargo run --release -p plant --bin fit-plant` (daemon/plant/src/bin/fit-plant.rs,");
    let _ = writeln!(s, "# daemon/plant/src/fit.rs); do not edit by hand, re-run the fit.");
    let _ = writeln!(s, "#");
    let _ = writeln!(s, "# Data: shared/data/companion/data/best_results/raw/nuss_break_c12a_300.csv (fit, {} rows, {} segments)", head.len(), hs.len());
    let _ = writeln!(s, "# and nussbaum_compare_pure_300.csv (validation, {} rows, {} segments). Open loop, driven by the", pure.len(), ps.len());
    let _ = writeln!(
        s,
        "# {drive_name}, multiple shooting: each ~{} s segment restarts at rest",
        a.segment
    );
    let _ = writeln!(
        s,
        "# at the logged position of a row whose Present Velocity is 0. Cost (pos RMSE/1 deg)^2 +"
    );
    let _ = writeln!(s, "# (vel RMSE/{} LSB)^2 against Present Position and the Present Velocity register (recovered from", a.vel_scale_lsb);
    let _ = writeln!(s, "# the filtered qd_meas_rad_s). Nelder-Mead in log coordinates with restarts. Uncertainty: sd over");
    let _ = writeln!(s, "# {} bootstrap refits resampling headline segments with replacement; also the value fitted on the", a.bootstrap);
    let _ = writeln!(s, "# pure log alone. Friction parameters trade off against each other (stick-slip cost), so the");
    let _ = writeln!(s, "# bootstrap sd is a guide, not a confidence interval.");
    if best.static_friction_n_m < 2e-3 {
        let _ = writeln!(s, "#");
        let _ = writeln!(s, "# RESULT: the least-squares optimum is a heavily damped, practically frictionless joint with a");
        let _ = writeln!(s, "# restoring (gravity-like) load: Coulomb/static friction run to ~0 and the viscous term takes");
        let _ = writeln!(s, "# over. The real joint visibly sticks (~60 % of rows have zero Present Velocity) and moves in");
        let _ = writeln!(s, "# bursts, but the breakaway TIMES are not predictable open-loop from the logged current, and a");
        let _ = writeln!(s, "# stick-slip model that mistimes a burst costs more (squared error) than a smooth model that");
        let _ = writeln!(s, "# averages it. Stick-slip minima exist (e.g. tau_c 0.019, tau_s 0.032 N*m, b 0.013 found with 1 s");
        let _ = writeln!(
            s,
            "# segments) but reproduce the logs worse on both. So this file is the best open-loop"
        );
        let _ = writeln!(s, "# average predictor, not a model of the stick-slip itself.");
    }
    let _ = writeln!(s, "#");
    let _ = writeln!(
        s,
        "# Fit quality (model true position/speed vs log, first row of each segment excluded):"
    );
    for (n, q) in [
        ("datasheet defaults, headline", &dq_h),
        ("datasheet defaults, pure", &dq_p),
        ("this file, headline (fit)", &fq_h),
        ("this file, pure (validation)", &fq_p),
    ] {
        let _ = writeln!(s, "#   {}", show(n, q));
    }
    let _ = writeln!(s);
    let line = |s: &mut String, key: &str, v: f64, comment: &str| {
        let _ = writeln!(s, "# {comment}");
        let _ = writeln!(s, "{key} = {v:e}");
        let _ = writeln!(s);
    };
    let fitted = |f: Free| -> String {
        if free.contains(&f) {
            format!("FITTED: +- {:.2e} (bootstrap sd); pure-log-only fit {:.4e}; datasheet default {:.4e}.", sd(f), value(&best_p, f), value(&d, f))
        } else {
            format!("NOT FREED in this fit: start value (default {:.4e}).", value(&d, f))
        }
    };
    line(&mut s, "torque_constant_n_m_per_a", best.torque_constant_n_m_per_a, "DATASHEET (kept): stall 4.1 N*m / 2.3 A = 1.7826 N*m/A. Only torque/inertia and torque/friction ratios are identifiable with k_t fixed.");
    line(&mut s, "reflected_inertia_kg_m2", best.reflected_inertia_kg_m2, &format!("Total inertia about the output (link inertia folded in, only the sum is identifiable). {}", fitted(Free::Inertia)));
    line(
        &mut s,
        "link_inertia_kg_m2",
        best.link_inertia_kg_m2,
        "0: folded into reflected_inertia_kg_m2 by the fit.",
    );
    line(&mut s, "coulomb_friction_n_m", best.coulomb_friction_n_m, &fitted(Free::Coulomb));
    line(&mut s, "static_friction_n_m", best.static_friction_n_m, &fitted(Free::StaticExcess));
    line(
        &mut s,
        "stribeck_velocity_rad_s",
        best.stribeck_velocity_rad_s,
        &format!(
            "{} 1 LSB = 0.024 rad/s; poorly identified at 24 Hz.",
            fitted(Free::StribeckVelocity)
        ),
    );
    line(
        &mut s,
        "viscous_friction_n_m_s_per_rad",
        best.viscous_friction_n_m_s_per_rad,
        &fitted(Free::Viscous),
    );
    line(
        &mut s,
        "current_lag_s",
        best.current_lag_s,
        &format!("{} Well below the 41.7 ms sample: poorly identified.", fitted(Free::Lag)),
    );
    line(&mut s, "current_deadband_a", best.current_deadband_a, &format!("{} Cross-check: Present Current vs the previous Goal register is ~0.4-0.5 LSB below the goal for |goal| >= 2 LSB and ~0.2-0.35 LSB at |goal| = 1 LSB (both logs).", fitted(Free::Deadband)));
    line(&mut s, "gravity_torque_n_m", best.gravity_torque_n_m, &format!("Restoring load m*g*l (gravity of the wrist/tool and/or cable spring: with zero current the joint drifts towards the down angle from both sides in both logs). {}", fitted(Free::Gravity)));
    line(
        &mut s,
        "gravity_down_angle_rad",
        best.gravity_down_angle_rad,
        &format!(
            "{} ({:.2} deg, {:.0} ticks; the logs cover 128-153 deg.)",
            fitted(Free::GravityDown),
            best.gravity_down_angle_rad.to_degrees(),
            best.gravity_down_angle_rad / plant::model::RAD_PER_TICK
        ),
    );
    line(&mut s, "backlash_rad", best.backlash_rad, "DATASHEET (kept): 15 arcmin = 0.25 deg.");
    line(&mut s, "position_noise_ticks", 0.2, "ESTIMATE (kept from the defaults; not fitted): at rest the logged position is steady to the tick.");
    line(&mut s, "velocity_noise_lsb", 0.3, "ESTIMATE (kept from the defaults; not fitted).");
    line(
        &mut s,
        "integration_step_s",
        best.integration_step_s,
        "Model step (default 2 kHz); the fit simulated at this step.",
    );
    line(
        &mut s,
        "rail_stall_current_a",
        best.rail_stall_current_a,
        "DATASHEET (kept): stall current 2.3 A at 12 V (never reached: the logs stay below 40 mA).",
    );
    line(
        &mut s,
        "rail_no_load_speed_rad_s",
        best.rail_no_load_speed_rad_s,
        "DATASHEET (kept): 46 rpm at 12 V.",
    );
    line(
        &mut s,
        "static_friction_rise_s",
        best.static_friction_rise_s,
        "Frictional ageing: 0, plain stiction (the open-loop fit does not free it).",
    );
    line(&mut s, "friction_spread_rel", 0.0, "Run-to-run friction spread: 0, an open-loop fit has no runs to vary (npid calibrate sets it for the twin).");
    line(
        &mut s,
        "start_spread_deg",
        0.0,
        "Run-to-run start spread: 0 here (see friction_spread_rel).",
    );
    if let Err(e) = JointParams::from_toml_str(&s, "generated") {
        eprintln!("fit-plant: generated file does not load: {e}");
        return ExitCode::FAILURE;
    }
    if let Err(e) = std::fs::write(&a.out, s) {
        eprintln!("fit-plant: {}: {e}", a.out.display());
        return ExitCode::FAILURE;
    }
    println!("wrote {}", a.out.display());
    ExitCode::SUCCESS
}
