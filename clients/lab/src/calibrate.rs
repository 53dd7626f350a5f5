//! `npid calibrate [--start FILE] [--out FILE] [--max-evals N] ...`: calibrates the wrist plant
//! so the twin ranks parameter sets as the hardware did, and writes the plant file (by default
//! config/plant/ned3pro-wrist.toml, the built-in default of `npid sim`).
//!
//! Procedure (re-runnable; deterministic for given options):
//! 1. Data: the even-numbered Stage-A trials (12 of 24, 60 s each, run once on the hardware) and
//!    the two published log windows (headline 45 s, direct baseline 150 s). The odd trials and
//!    the published 300 s metrics are NOT used: `npid twin-check` reports them as predictions.
//! 2. The twin runs each fit trial and both windows in closed loop (the `npid sim` loop, the real
//!    controller) with the same seeds every evaluation (common random numbers, so the objective
//!    is deterministic and the simplex can compare points).
//! 3. Objective ([`crate::twin::Objective`]): per-trial level error (squared log ratio of the
//!    seed-mean MAE, P95, max to the hardware), ranking error (1 - Spearman per metric), the log
//!    windows' errors, zeta growth and peak Goal Current, their rest fraction and burst rate, and
//!    the open-loop short-horizon position error of the logs' segments (goal current in).
//! 4. Nelder-Mead in the fit module's coordinates (log scale for positive quantities). If the
//!    simplex does not converge within --max-evals, nothing is written (exit 1) unless
//!    --write-unconverged is given, and the file then says so.
//!
//! The run-to-run spread (friction_spread_rel, start_spread_deg) is not fitted: each hardware
//! trial ran once, so the data cannot show it. It is taken from the start file, labelled an
//! assumption.

use std::error::Error;
use std::fmt::Write as _;
use std::path::PathBuf;

use plant::fit::{self, Free, ALL_FREE};
use plant::JointParams;

use crate::twin::{Configs, Hardware, Objective, Terms};

#[derive(clap::Args)]
pub struct Args {
    /// Start point (plant TOML); default: the current built-in wrist.
    #[arg(long)]
    start: Option<PathBuf>,
    /// Where to write the calibrated plant.
    #[arg(long, default_value = "config/plant/ned3pro-wrist.toml")]
    out: PathBuf,
    /// Parameters to free (fit-plant names, comma separated).
    #[arg(
        long,
        default_value = "reflected_inertia_kg_m2,coulomb_friction_n_m,static_friction_n_m,stribeck_velocity_rad_s,viscous_friction_n_m_s_per_rad,gravity_torque_n_m,gravity_down_angle_rad,current_lag_s"
    )]
    free: String,
    /// Largest number of objective evaluations.
    #[arg(long, default_value_t = 160)]
    max_evals: usize,
    /// Relative cost spread of the simplex at which it counts as converged.
    #[arg(long, default_value_t = 1e-3)]
    ftol: f64,
    /// Initial simplex step in the coordinates (log scale: 0.3 = x1.35).
    #[arg(long, default_value_t = 0.3)]
    step: f64,
    /// Seeds per closed-loop run in the objective.
    #[arg(long, default_value_t = 2)]
    seeds: u64,
    /// Open-loop segment length for the short-horizon term, s.
    #[arg(long, default_value_t = 1.0)]
    segment: f64,
    /// Multi-start: evaluate this many random points around the start first (log-uniform within
    /// --screen-width in the coordinates, +-0.15 rad for the gravity angle) and start the simplex
    /// from the best (0 = from the start point).
    #[arg(long, default_value_t = 0)]
    screen: usize,
    #[arg(long, default_value_t = 0.7)]
    screen_width: f64,
    /// Seed of the screening draws.
    #[arg(long, default_value_t = 1)]
    screen_seed: u64,
    /// Stage-A trials to fit on (even numbers only: the odd ones are held out); default all 12.
    #[arg(long)]
    fit_trials: Option<String>,
    /// Write the file even if the simplex did not converge (the file says so).
    #[arg(long)]
    write_unconverged: bool,
    #[arg(long, default_value = "../shared/data/companion")]
    companion: PathBuf,
    #[arg(long, default_value = "config")]
    configs: PathBuf,
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

fn show(t: &Terms) -> String {
    format!(
        "total {:.4} (level {:.4}, rank {:.4}, windows {:.4}, stick {:.4}, open loop {:.4}, trips {:.3})",
        t.total, t.level, t.rank, t.windows, t.stick, t.open_loop, t.trips
    )
}

pub fn run(a: Args) -> Result<bool, Box<dyn Error>> {
    let start = match &a.start {
        Some(p) => JointParams::load(p)?,
        None => crate::sim::fitted_wrist(),
    };
    let names: Vec<&str> = a.free.split(',').map(str::trim).collect();
    for n in &names {
        if !ALL_FREE.iter().any(|f| f.name() == *n) {
            let known: Vec<&str> = ALL_FREE.iter().map(|f| f.name()).collect();
            return Err(format!("--free: unknown `{n}` (known: {})", known.join(", ")).into());
        }
    }
    let free: Vec<Free> = ALL_FREE.iter().copied().filter(|f| names.contains(&f.name())).collect();
    let cfgs = Configs::load(&a.configs)?;
    let hw = Hardware::load(&a.companion, &cfgs)?;
    let mut obj = Objective::new(&cfgs, &hw, (1..=a.seeds).collect(), a.threads, a.segment);
    if let Some(list) = &a.fit_trials {
        let t = crate::twin_check::parse_list(list)?;
        if let Some(odd) = t.iter().find(|t| *t % 2 == 1) {
            return Err(format!(
                "--fit-trials: trial {odd} is held out (odd trials are predictions)"
            )
            .into());
        }
        if let Some(big) = t.iter().find(|t| **t >= crate::twin::STAGE_A_TRIALS) {
            return Err(format!("--fit-trials: trial {big}: Stage A has trials 0..23").into());
        }
        obj.fit_trials = t;
    }
    let t0 = obj.terms(&start);
    println!("start: {}", show(&t0));
    let mut x0 = fit::coordinates(&start, &free);
    if a.screen > 0 {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.screen_seed);
        let centre = x0.clone();
        let mut best = t0.total;
        for k in 0..a.screen {
            let x: Vec<f64> = centre
                .iter()
                .zip(&free)
                .map(|(c, f)| {
                    let w = if *f == Free::GravityDown { 0.15 } else { a.screen_width };
                    c + w * (2.0 * rng.random::<f64>() - 1.0)
                })
                .collect();
            let c = obj.terms(&fit::apply(&start, &free, &x)).total;
            if c < best {
                best = c;
                x0 = x;
                eprintln!("  screen {k}: {c:.4} (best so far)");
            }
        }
        println!("screening: best of {} random points {best:.4} (start {:.4})", a.screen, t0.total);
    }
    let steps = vec![a.step; x0.len()];
    let mut evals = 0usize;
    let started = std::time::Instant::now();
    let m = fit::minimise(
        |x| {
            evals += 1;
            let c = obj.terms(&fit::apply(&start, &free, x)).total;
            if evals.is_multiple_of(10) {
                eprintln!("  eval {evals}: {c:.4} ({:.0} s)", started.elapsed().as_secs_f64());
            }
            c
        },
        &x0,
        &steps,
        a.max_evals,
        a.ftol,
    );
    let best = fit::apply(&start, &free, &m.x);
    let t1 = obj.terms(&best);
    println!(
        "{} after {} evaluations ({:.0} s): {}",
        if m.converged { "converged" } else { "NOT converged" },
        m.evals,
        started.elapsed().as_secs_f64(),
        show(&t1)
    );
    if !m.converged && !a.write_unconverged {
        println!(
            "not writing {}: the simplex did not converge within --max-evals {} (raise it, or \
             --write-unconverged to keep the best point seen)",
            a.out.display(),
            a.max_evals
        );
        return Ok(false);
    }
    if t1.total >= t0.total {
        println!("not writing {}: no improvement on the start point", a.out.display());
        return Ok(false);
    }
    let outcome = Outcome {
        fit_trials: &obj.fit_trials,
        start: &start,
        best: &best,
        free: &free,
        t0: &t0,
        t1: &t1,
        m: &m,
    };
    let text = file_text(&a, &outcome);
    // Re-read what is written: the file must load as a plant.
    JointParams::from_toml_str(&text, &a.out.display().to_string())?;
    std::fs::write(&a.out, text).map_err(|e| format!("{}: {e}", a.out.display()))?;
    println!("wrote {}", a.out.display());
    Ok(true)
}

/// What the written file reports.
struct Outcome<'a> {
    fit_trials: &'a [usize],
    start: &'a JointParams,
    best: &'a JointParams,
    free: &'a [Free],
    t0: &'a Terms,
    t1: &'a Terms,
    m: &'a fit::Minimum,
}

fn file_text(a: &Args, o: &Outcome) -> String {
    let Outcome { fit_trials, start, best: p, free, t0, t1, m } = *o;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# Plant (joint model) of the NED3 Pro wrist (joint 6, XM430-W350 at 12 V), current mode,\n\
         # CALIBRATED IN CLOSED LOOP so the twin ranks parameter sets as the hardware did.\n\
         # WRITTEN BY `npid calibrate` (clients/lab/src/calibrate.rs; procedure in its module docs);\n\
         # do not edit by hand, re-run it. Check with `npid twin-check` (held-out = odd trials).\n\
         #\n\
         # Fit data: Stage-A trials {:?} (60 s each) and the two published log windows\n\
         # (headline 45 s, direct baseline 150 s). Held out: odd trials, published 300 s metrics.\n\
         # Options: --start {} --free {} --max-evals {} --ftol {} --step {} --seeds {} --segment {}\n\
         #   --screen {} --screen-width {} --screen-seed {}\n\
         # Result: {} after {} evaluations.\n\
         #   start:      {}\n\
         #   calibrated: {}\n\
         # Free: {}. The rest is kept from the start file (datasheet: k_t, rail, backlash).\n\
         # ASSUMPTION (not in the data: each hardware trial ran once): friction_spread_rel and\n\
         # start_spread_deg, the run-to-run variation each seed draws.\n",
        fit_trials,
        a.start.as_ref().map_or("(built-in wrist)".to_string(), |p| p.display().to_string()),
        a.free,
        a.max_evals,
        a.ftol,
        a.step,
        a.seeds,
        a.segment,
        a.screen,
        a.screen_width,
        a.screen_seed,
        if m.converged { "converged" } else { "NOT CONVERGED (--write-unconverged)" },
        m.evals,
        show(t0),
        show(t1),
        free.iter().map(|f| f.name()).collect::<Vec<_>>().join(", "),
    );
    // A staged calibration (the start file is itself a calibration) keeps the earlier stages'
    // options, so the file says how to reproduce it.
    if let Some(path) = &a.start {
        let earlier = std::fs::read_to_string(path).unwrap_or_default();
        for l in earlier.lines().filter(|l| {
            l.starts_with("# Options:")
                || l.starts_with("#   --screen")
                || l.starts_with("# Earlier stage:")
        }) {
            let _ = writeln!(
                s,
                "# Earlier stage: {}",
                l.trim_start_matches("# Earlier stage: ").trim_start_matches('#').trim()
            );
        }
    }
    // Every key with a comment saying where its value comes from.
    let fitted: Vec<&str> = free.iter().map(|f| f.name()).collect();
    for ((key, v, ..), (_, v0, ..)) in p.ranges().iter().zip(start.ranges().iter()) {
        let why = if fitted.contains(key) {
            format!("FITTED (closed loop); start value {v0:e}.")
        } else if *key == "friction_spread_rel" || *key == "start_spread_deg" {
            "ASSUMPTION (run-to-run spread, not identifiable from single runs): kept from the start file.".to_string()
        } else if *key == "link_inertia_kg_m2" && fitted.contains(&"reflected_inertia_kg_m2") {
            "0: folded into reflected_inertia_kg_m2 (only the sum is identifiable).".to_string()
        } else {
            "KEPT from the start file (datasheet value or earlier fit).".to_string()
        };
        let _ = writeln!(s, "\n# {why}\n{key} = {v:e}");
    }
    s
}
