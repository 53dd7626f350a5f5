//! `npid twin-check [--seeds N] [--trials LIST] [--json] [--strict]`: runs the 24 Stage-A trials
//! and the 300 s headline and baseline configs on the twin and prints them next to the hardware
//! (see src/twin.rs for the data, the split and the definitions). Exit 0 when it ran; with
//! `--strict`, 1 if a target is missed.

use std::error::Error;
use std::io::Write as _;
use std::path::PathBuf;

use plant::JointParams;

use crate::sim;
use crate::twin::{self, Check, Configs, Hardware, Plan};

#[derive(clap::Args)]
pub struct Args {
    /// Seeds per run (1..=N): friction spread, start position and noise of the twin.
    #[arg(long, default_value_t = 5)]
    seeds: u64,
    /// Stage-A trials to run, e.g. "0-23" or "1,3,5" (default: all 24).
    #[arg(long)]
    trials: Option<String>,
    /// Print JSON instead of the table.
    #[arg(long)]
    json: bool,
    /// Exit 1 if a target is missed.
    #[arg(long)]
    strict: bool,
    /// Plant file; default: the built-in calibrated wrist (config/plant/ned3pro-wrist.toml).
    #[arg(long)]
    plant: Option<PathBuf>,
    /// The companion data folder.
    #[arg(long, default_value = "../shared/data/companion")]
    companion: PathBuf,
    /// The repository's config folder (trials/, headline.toml, paper-pure.toml).
    #[arg(long, default_value = "config")]
    configs: PathBuf,
    /// Skip the 300 s headline and baseline runs (Stage A only).
    #[arg(long)]
    no_full_runs: bool,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
}

/// "0-3,7,9" -> [0, 1, 2, 3, 7, 9].
pub fn parse_list(s: &str) -> Result<Vec<usize>, String> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let num = |x: &str| {
            x.trim().parse::<usize>().map_err(|_| format!("--trials: `{x}` is not a number"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (num(a)?, num(b)?);
                if a > b {
                    return Err(format!("--trials: empty range {part}"));
                }
                out.extend(a..=b);
            }
            None => out.push(num(part)?),
        }
    }
    out.sort_unstable();
    out.dedup();
    if out.is_empty() {
        return Err("--trials: no trial given".into());
    }
    Ok(out)
}

pub fn run(a: Args) -> Result<bool, Box<dyn Error>> {
    if a.seeds == 0 {
        return Err("--seeds: at least 1".into());
    }
    let plant_params = match &a.plant {
        Some(p) => JointParams::load(p)?,
        None => sim::fitted_wrist(),
    };
    let cfgs = Configs::load(&a.configs)?;
    let hw = Hardware::load(&a.companion, &cfgs)?;
    let trials = match &a.trials {
        Some(s) => parse_list(s)?,
        None => (0..twin::STAGE_A_TRIALS).collect(),
    };
    let plan = Plan {
        trials,
        seeds: (1..=a.seeds).collect(),
        full_runs: !a.no_full_runs,
        full_seconds: twin::FULL_RUN_SECONDS,
        threads: a.threads,
    };
    let started = std::time::Instant::now();
    let runs = twin::run_check(&plan, &cfgs, &hw, &plant_params)?;
    let check = twin::compare(&runs, &hw);
    let mut out = std::io::stdout().lock();
    if a.json {
        let v = serde_json::json!({
            "tool": "npid twin-check",
            "plant": a.plant.as_ref().map_or("config/plant/ned3pro-wrist.toml (built in)".to_string(), |p| p.display().to_string()),
            "seeds": plan.seeds,
            "trials": plan.trials,
            "burst_definition": format!("a non-zero velocity run after >= {} s at 0 LSB that moves >= {} deg", twin::BURST_MIN_REST_S, twin::BURST_MIN_TRAVEL_DEG),
            "targets": check.targets,
            "stage_a": check.stage_a,
            "trips": check.trips,
            "wall_s": started.elapsed().as_secs_f64(),
        });
        writeln!(out, "{}", serde_json::to_string_pretty(&v)?)?;
    } else {
        print_table(&mut out, &check, &plan)?;
        writeln!(out, "{} runs in {:.1} s wall", count(&plan), started.elapsed().as_secs_f64())?;
    }
    let missed = check.targets.iter().any(|t| t.met == Some(false));
    Ok(!(a.strict && missed))
}

fn count(p: &Plan) -> usize {
    p.seeds.len() * (p.trials.len() + if p.full_runs { 2 } else { 0 })
}

fn fmt(x: f64) -> String {
    if !x.is_finite() {
        "-".into()
    } else if x.abs() >= 100.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.3}")
    }
}

fn print_table(out: &mut impl std::io::Write, c: &Check, p: &Plan) -> std::io::Result<()> {
    writeln!(
        out,
        "twin vs hardware: {} Stage-A trials x {} seeds{}; held-out = odd trials (not seen by the calibration)",
        p.trials.len(),
        p.seeds.len(),
        if p.full_runs { ", 300 s headline and baseline" } else { "" }
    )?;
    writeln!(out, "Stage A, Spearman of per-trial seed means vs hardware [bootstrap 90 % CI]:")?;
    for set in ["held_out", "all"] {
        let sp = &c.stage_a.spearman[set];
        if sp.is_null() {
            continue;
        }
        let ci = &c.stage_a.ci90[set];
        let mut line = format!("  {:<9}({:>2} trials)", set, sp["trials"].as_u64().unwrap_or(0));
        for m in twin::RANKED {
            let r = sp[m].as_f64().unwrap_or(f64::NAN);
            let lo = ci[m][0].as_f64().unwrap_or(f64::NAN);
            let hi = ci[m][1].as_f64().unwrap_or(f64::NAN);
            line += &format!("  {m} {:>6} [{:>6}, {:>6}]", fmt(r), fmt(lo), fmt(hi));
        }
        writeln!(out, "{line}")?;
    }
    if let Some(o) = c.stage_a.mean_relative_error.as_object() {
        let s: Vec<String> = o
            .iter()
            .map(|(k, v)| format!("{k} {:.0} %", v.as_f64().unwrap_or(f64::NAN) * 100.0))
            .collect();
        writeln!(out, "  mean relative error of the seed means: {}", s.join(", "))?;
    }
    writeln!(
        out,
        "{:<48}{:>10}{:>9}{:>20}{:>10}  {:<16}met",
        "target", "twin", "sd", "seed range", "hardware", "rule"
    )?;
    for t in &c.targets {
        let met = match t.met {
            Some(true) => "yes".to_string(),
            Some(false) => format!("NO ({})", t.miss.map_or("-".into(), fmt)),
            None => "-".to_string(),
        };
        writeln!(
            out,
            "{:<48}{:>10}{:>9}{:>20}{:>10}  {:<16}{}",
            t.name,
            fmt(t.twin_mean),
            fmt(t.twin_std),
            format!("[{}, {}]", fmt(t.twin_range.0), fmt(t.twin_range.1)),
            t.hardware.map_or("-".into(), fmt),
            t.tolerance,
            met
        )?;
    }
    for (name, seed, why) in &c.trips {
        writeln!(out, "guard trip: {name}, seed {seed}: {why}")?;
    }
    Ok(())
}
