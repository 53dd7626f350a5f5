//! The twin against the hardware: the data (`Hardware`), the twin's runs of the same
//! experiments (`run_check`), the comparison (`Check`: Spearman of the Stage-A ranking, the 300 s
//! metrics, stick statistics) and the calibration objective (`Objective`) that `npid calibrate`
//! minimises. `npid twin-check` (src/twin_check.rs) prints it.
//!
//! Hardware data (the companion folder, `../shared/data/companion` by default):
//! - the 24 Stage-A trials (`data/optuna_trials/nussbaum_plus_optuna_20260409_trials.csv`, 60 s
//!   each, run once each); their parameter sets are config/trials/plus-optuna-20260409-tNN.toml;
//! - the published 300 s metrics of the headline (`break-c12a-300`) and the direct baseline
//!   (`paper-pure`) in `data/best_results/metrics/`;
//! - the two published log windows (`data/best_results/raw/`: the headline's first 45 s and the
//!   baseline's first 150 s), from which the stick statistics are taken.
//!
//! Stick statistics (on the velocity register, as recovered from the logs, npid.md B.2):
//! - rest fraction: the share of samples whose Present Velocity is 0 LSB;
//! - burst rate: breakaways per minute, a breakaway being a run of non-zero velocity samples
//!   that follows at least [`BURST_MIN_REST_S`] at 0 LSB and moves the joint at least
//!   [`BURST_MIN_TRAVEL_DEG`] (so a one-sample noise flicker or a creep does not count).
//!
//! Split (shared/design/DECISIONS.md): the calibration sees the even-numbered Stage-A trials and
//! the two log windows; the odd-numbered trials and the published 300 s metrics are predictions.

use std::error::Error;
use std::path::{Path, PathBuf};

use dynamixel::Model;
use npid::config::Config;
use npid::metrics::{MetricsContext, RunMetrics};
use plant::fit::{Log as FitLog, HEADLINE_LOG, PURE_LOG};
use plant::JointParams;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::sim;

/// A breakaway needs at least this long at 0 LSB before it, s.
pub const BURST_MIN_REST_S: f64 = 1.0;
/// A breakaway moves the joint at least this far, deg.
pub const BURST_MIN_TRAVEL_DEG: f64 = 1.0;
/// Number of Stage-A trials.
pub const STAGE_A_TRIALS: usize = 24;
/// Stage-A trial length, s.
pub const STAGE_A_SECONDS: f64 = 60.0;
/// Length of the published runs, s.
pub const FULL_RUN_SECONDS: f64 = 300.0;
/// The baseline's published crossing of zeta = pi/2 must be matched within this, s.
pub const CROSSING_TOLERANCE_S: f64 = 15.0;

/// The three Stage-A metrics whose ranking the twin must reproduce (companion names).
pub const RANKED: [&str; 3] = ["mae_deg", "p95_deg", "max_deg"];

fn ranked(m: &RunMetrics) -> [f64; 3] {
    [m.errors.mae_deg, m.errors.p95_deg, m.errors.max_deg]
}

/// Rest fraction and burst rate of one record (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StickStats {
    pub rest_fraction: f64,
    pub burst_rate_per_min: f64,
}

impl StickStats {
    /// `vel_lsb`: Present Velocity registers; `q_rad`: positions of the same samples.
    pub fn of(vel_lsb: &[i32], q_rad: &[f64], rate_hz: f64) -> StickStats {
        let n = vel_lsb.len().min(q_rad.len());
        if n == 0 {
            return StickStats { rest_fraction: f64::NAN, burst_rate_per_min: f64::NAN };
        }
        let rest = vel_lsb[..n].iter().filter(|v| **v == 0).count();
        let min_rest = (BURST_MIN_REST_S * rate_hz).round() as usize;
        let (mut bursts, mut still, mut k) = (0usize, 0usize, 0usize);
        while k < n {
            if vel_lsb[k] == 0 {
                still += 1;
                k += 1;
                continue;
            }
            let start = k;
            while k < n && vel_lsb[k] != 0 {
                k += 1;
            }
            // Travel from the last resting sample to the first resting one after the move.
            let before = q_rad[start.saturating_sub(1)];
            let after = q_rad[k.min(n - 1)];
            if still >= min_rest && (after - before).abs().to_degrees() >= BURST_MIN_TRAVEL_DEG {
                bursts += 1;
            }
            still = 0;
        }
        let minutes = n as f64 / rate_hz / 60.0;
        StickStats {
            rest_fraction: rest as f64 / n as f64,
            burst_rate_per_min: bursts as f64 / minutes,
        }
    }
}

/// One Stage-A trial as the hardware ran it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HardwareTrial {
    pub trial: usize,
    pub mae_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
}

impl HardwareTrial {
    pub fn ranked(&self) -> [f64; 3] {
        [self.mae_deg, self.p95_deg, self.max_deg]
    }
}

/// Published 300 s metrics of one run (companion names).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PublishedRun {
    pub mae_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
    pub u_sat_ratio: f64,
    pub zeta_growth: f64,
    /// First crossing of zeta = pi/2, s (None: never).
    pub cross_pi_2: Option<f64>,
}

/// What a published log window shows (the calibration's closed-loop targets).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogWindow {
    pub seconds: f64,
    pub stick: StickStats,
    pub mae_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
    /// Largest |Goal Current| written in the window, raw LSB.
    pub peak_goal_raw: f64,
    /// zeta at the end of the window minus zeta0.
    pub zeta_growth: f64,
}

/// Everything the comparison needs from the hardware.
#[derive(Debug, Clone)]
pub struct Hardware {
    pub trials: Vec<HardwareTrial>,
    pub headline: PublishedRun,
    pub baseline: PublishedRun,
    pub headline_window: LogWindow,
    pub baseline_window: LogWindow,
    /// The logs as the open-loop fit reads them (short-horizon prediction).
    pub headline_log: FitLog,
    pub baseline_log: FitLog,
}

/// The controller configs of the compared experiments.
#[derive(Debug, Clone)]
pub struct Configs {
    /// Stage-A trial configs, by trial number.
    pub trials: Vec<Config>,
    pub headline: Config,
    pub baseline: Config,
}

impl Configs {
    /// From the repository's config folder.
    pub fn load(dir: &Path) -> Result<Configs, Box<dyn Error>> {
        let load = |p: PathBuf| Config::load(&p).map_err(|e| format!("{}: {e}", p.display()));
        let trials = (0..STAGE_A_TRIALS)
            .map(|k| load(dir.join(format!("trials/plus-optuna-20260409-t{k:02}.toml"))))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Configs {
            trials,
            headline: load(dir.join("headline.toml"))?,
            baseline: load(dir.join("paper-pure.toml"))?,
        })
    }
}

fn read(path: &Path) -> Result<String, String> {
    std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))
}

/// The Stage-A table: the fields before the quoted params_json (the last column) are plain.
fn parse_stage_a(text: &str, origin: &str) -> Result<Vec<HardwareTrial>, String> {
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or(format!("{origin}: empty"))?.split(',').collect();
    let col = |name: &str| {
        header.iter().position(|h| h.trim() == name).ok_or(format!("{origin}: no column {name}"))
    };
    let (ct, cm, cp, cx) = (
        col("trial_number")?,
        col("mean_abs_e_deg")?,
        col("p95_abs_e_deg")?,
        col("max_abs_e_deg")?,
    );
    let mut out = Vec::new();
    for (i, line) in lines.enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let plain = line.split('"').next().unwrap_or("");
        let f: Vec<&str> = plain.split(',').collect();
        let num = |c: usize| -> Result<f64, String> {
            f.get(c)
                .and_then(|s| s.trim().parse::<f64>().ok())
                .ok_or(format!("{origin}: row {}: column {c} is not a number", i + 2))
        };
        out.push(HardwareTrial {
            trial: num(ct)? as usize,
            mae_deg: num(cm)?,
            p95_deg: num(cp)?,
            max_deg: num(cx)?,
        });
    }
    out.sort_by_key(|t| t.trial);
    if out.len() != STAGE_A_TRIALS || out.iter().enumerate().any(|(k, t)| t.trial != k) {
        return Err(format!("{origin}: expected trials 0..{STAGE_A_TRIALS}"));
    }
    Ok(out)
}

fn parse_published(text: &str, origin: &str) -> Result<PublishedRun, String> {
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("{origin}: {e}"))?;
    let num = |k: &str| v[k].as_f64().ok_or(format!("{origin}: no number `{k}`"));
    Ok(PublishedRun {
        mae_deg: num("mae_deg")?,
        p95_deg: num("p95_deg")?,
        max_deg: num("max_deg")?,
        u_sat_ratio: num("u_sat_ratio")?,
        zeta_growth: num("zeta_growth")?,
        cross_pi_2: v["cross"]["z=pi/2"].as_f64(),
    })
}

/// The statistics of a published log window: stick statistics from the recovered velocity
/// register, the errors and zeta from the controller's own columns (replayed, so the same
/// metric code as the twin's runs).
fn log_window(cfg: &Config, path: &Path, alpha: f64) -> Result<(LogWindow, FitLog), String> {
    let text = read(path)?;
    let fit = FitLog::parse(&text, alpha).map_err(|e| format!("{}: {e}", path.display()))?;
    let log = npid::replay::Log::parse(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let r = npid::replay::replay(&cfg.to_params(), &log, &[])
        .map_err(|e| format!("{}: {e}", path.display()))?;
    let m = RunMetrics::compute(&r.samples, &cfg.metrics_context());
    let vel: Vec<i32> = fit.vel_lsb.iter().map(|v| v.round() as i32).collect();
    let peak_goal_raw = fit.goal_raw.iter().fold(0.0f64, |a, g| a.max(g.round().abs()));
    Ok((
        LogWindow {
            seconds: fit.len() as f64 / cfg.run.rate,
            stick: StickStats::of(&vel, &fit.q, cfg.run.rate),
            mae_deg: m.errors.mae_deg,
            p95_deg: m.errors.p95_deg,
            max_deg: m.errors.max_deg,
            peak_goal_raw,
            zeta_growth: m.zeta_growth,
        },
        fit,
    ))
}

impl Hardware {
    /// From the companion folder; `cfgs` replays the two logs.
    pub fn load(companion: &Path, cfgs: &Configs) -> Result<Hardware, Box<dyn Error>> {
        let data = companion.join("data");
        let trials_path = data.join("optuna_trials/nussbaum_plus_optuna_20260409_trials.csv");
        let trials = parse_stage_a(&read(&trials_path)?, &trials_path.display().to_string())?;
        let metrics = data.join("best_results/metrics");
        let published = |name: &str| {
            let p = metrics.join(name);
            parse_published(&read(&p)?, &p.display().to_string())
        };
        let raw = data.join("best_results/raw");
        let (headline_window, headline_log) =
            log_window(&cfgs.headline, &raw.join(HEADLINE_LOG.0), HEADLINE_LOG.1)?;
        let (baseline_window, baseline_log) =
            log_window(&cfgs.baseline, &raw.join(PURE_LOG.0), PURE_LOG.1)?;
        Ok(Hardware {
            trials,
            headline: published("break-c12a-300_metrics.json")?,
            baseline: published("paper-pure_metrics.json")?,
            headline_window,
            baseline_window,
            headline_log,
            baseline_log,
        })
    }
}

/// One twin run, reduced.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TwinRun {
    pub seed: u64,
    pub metrics: RunMetrics,
    /// Stick statistics over the whole run.
    pub stick: StickStats,
    /// Stick statistics over the first `window_s` (the hardware log's window), if asked for.
    pub window: Option<LogWindowTwin>,
    pub trip: Option<String>,
}

/// The twin's counterpart of [`LogWindow`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LogWindowTwin {
    pub stick: StickStats,
    pub mae_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
    pub peak_goal_raw: f64,
    pub zeta_growth: f64,
}

/// Runs `cfg` on the twin for `seconds` with `seed` (the same closed loop as `npid sim`, its
/// default start); `window_s` also reduces the first part of the run.
pub fn run_once(
    cfg: &Config,
    plant_params: &JointParams,
    seed: u64,
    seconds: f64,
    window_s: Option<f64>,
) -> Result<TwinRun, Box<dyn Error>> {
    let initial = sim::default_initial_deg(cfg, plant_params, seed);
    let r = sim::simulate(cfg, plant_params.clone(), Model::Xm430W350, 6, seed, seconds, initial)?;
    let ctx: MetricsContext = cfg.metrics_context();
    let vel: Vec<i32> = r.registers.iter().map(|p| p.velocity).collect();
    let q: Vec<f64> = r.registers.iter().map(|p| p.position_rad()).collect();
    let rate = cfg.run.rate;
    let window = window_s.map(|w| {
        let n = ((w * rate).round() as usize).min(r.samples.len());
        let m = RunMetrics::compute(&r.samples[..n], &ctx);
        LogWindowTwin {
            stick: StickStats::of(&vel[..n], &q[..n], rate),
            mae_deg: m.errors.mae_deg,
            p95_deg: m.errors.p95_deg,
            max_deg: m.errors.max_deg,
            peak_goal_raw: r.goal_registers[..n].iter().fold(0.0, |a, g| a.max(g.abs() as f64)),
            zeta_growth: m.zeta_growth,
        }
    });
    Ok(TwinRun {
        seed,
        metrics: RunMetrics::compute(&r.samples, &ctx),
        stick: StickStats::of(&vel, &q, rate),
        window,
        trip: r.trip,
    })
}

/// Runs `jobs` on up to `threads` threads, keeping their order.
fn parallel<T: Sync, R: Send>(
    jobs: Vec<T>,
    threads: usize,
    f: impl Fn(&T) -> Result<R, String> + Sync,
) -> Result<Vec<R>, String> {
    let threads = threads.max(1).min(jobs.len().max(1));
    let chunk = jobs.len().div_ceil(threads).max(1);
    let f = &f;
    std::thread::scope(|s| {
        let handles: Vec<_> = jobs
            .chunks(chunk)
            .map(|c| s.spawn(move || c.iter().map(f).collect::<Result<Vec<R>, String>>()))
            .collect();
        let mut out = Vec::with_capacity(jobs.len());
        for h in handles {
            out.extend(h.join().map_err(|_| "a twin run panicked".to_string())??);
        }
        Ok(out)
    })
}

/// Spearman's rho ([`npid::metrics::spearman`]), NaN where it is undefined (the bootstrap skips those).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    npid::metrics::spearman(a, b).unwrap_or(f64::NAN)
}

/// 90 % percentile-bootstrap interval of Spearman's rho over pairs (resampled with replacement,
/// `n` resamples, fixed seed so a report is reproducible). Resamples with a constant side are
/// skipped.
pub fn spearman_ci90(a: &[f64], b: &[f64], n: usize, seed: u64) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let m = a.len();
    let mut rhos = Vec::with_capacity(n);
    let (mut xa, mut xb) = (vec![0.0; m], vec![0.0; m]);
    for _ in 0..n {
        for k in 0..m {
            let i = rng.random_range(0..m);
            xa[k] = a[i];
            xb[k] = b[i];
        }
        let r = spearman(&xa, &xb);
        if r.is_finite() {
            rhos.push(r);
        }
    }
    (npid::metrics::percentile(&rhos, 5.0), npid::metrics::percentile(&rhos, 95.0))
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = if v.len() > 1 {
        v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0)
    } else {
        0.0
    };
    (m, var.sqrt())
}

/// The twin's runs of one Stage-A trial.
#[derive(Debug, Clone, Serialize)]
pub struct TrialRuns {
    pub trial: usize,
    pub held_out: bool,
    pub runs: Vec<TwinRun>,
}

impl TrialRuns {
    /// Seed means of the three ranked metrics.
    pub fn means(&self) -> [f64; 3] {
        let mut m = [0.0; 3];
        for r in &self.runs {
            for (a, b) in m.iter_mut().zip(ranked(&r.metrics)) {
                *a += b / self.runs.len() as f64;
            }
        }
        m
    }
}

/// All twin runs of a check.
#[derive(Debug, Clone, Serialize)]
pub struct TwinRuns {
    pub trials: Vec<TrialRuns>,
    pub headline: Vec<TwinRun>,
    pub baseline: Vec<TwinRun>,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct Plan {
    pub trials: Vec<usize>,
    pub seeds: Vec<u64>,
    /// Also the 300 s headline and baseline runs.
    pub full_runs: bool,
    /// Length of the headline/baseline runs, s (300 for the check).
    pub full_seconds: f64,
    pub threads: usize,
}

/// Runs the plan on the twin.
pub fn run_check(
    plan: &Plan,
    cfgs: &Configs,
    hw: &Hardware,
    plant_params: &JointParams,
) -> Result<TwinRuns, Box<dyn Error>> {
    #[derive(Clone, Copy)]
    enum Job {
        Trial(usize, u64),
        Headline(u64),
        Baseline(u64),
    }
    let mut jobs: Vec<Job> = Vec::new();
    // The long runs first, so the threads finish together.
    if plan.full_runs {
        for &s in &plan.seeds {
            jobs.push(Job::Headline(s));
            jobs.push(Job::Baseline(s));
        }
    }
    for &t in &plan.trials {
        if t >= STAGE_A_TRIALS {
            return Err(format!("trial {t}: Stage A has trials 0..{}", STAGE_A_TRIALS - 1).into());
        }
        for &s in &plan.seeds {
            jobs.push(Job::Trial(t, s));
        }
    }
    let results = parallel(jobs.clone(), plan.threads, |j| {
        let r = match *j {
            Job::Trial(t, s) => run_once(&cfgs.trials[t], plant_params, s, STAGE_A_SECONDS, None),
            Job::Headline(s) => run_once(
                &cfgs.headline,
                plant_params,
                s,
                plan.full_seconds,
                Some(hw.headline_window.seconds),
            ),
            Job::Baseline(s) => run_once(
                &cfgs.baseline,
                plant_params,
                s,
                plan.full_seconds,
                Some(hw.baseline_window.seconds),
            ),
        };
        r.map_err(|e| e.to_string())
    })?;
    let mut out = TwinRuns {
        trials: plan
            .trials
            .iter()
            .map(|&t| TrialRuns { trial: t, held_out: t % 2 == 1, runs: Vec::new() })
            .collect(),
        headline: Vec::new(),
        baseline: Vec::new(),
    };
    for (j, r) in jobs.into_iter().zip(results) {
        match j {
            Job::Trial(t, _) => {
                let k = plan.trials.iter().position(|x| *x == t).expect("planned trial");
                out.trials[k].runs.push(r);
            }
            Job::Headline(_) => out.headline.push(r),
            Job::Baseline(_) => out.baseline.push(r),
        }
    }
    Ok(out)
}

/// Spearman of the three ranked metrics over a set of trials.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Ranking {
    pub trials: usize,
    pub mae_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
}

impl Ranking {
    fn get(&self, i: usize) -> f64 {
        [self.mae_deg, self.p95_deg, self.max_deg][i]
    }
}

/// 90 % intervals of the three rhos.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct RankingCi {
    pub mae_deg: (f64, f64),
    pub p95_deg: (f64, f64),
    pub max_deg: (f64, f64),
}

/// Spearman on per-trial seed means of the trials `pick` selects, with per-seed rhos (for the
/// spread) and the bootstrap interval.
fn ranking(
    twin: &[TrialRuns],
    hw: &[HardwareTrial],
    pick: impl Fn(&TrialRuns) -> bool,
) -> Option<(Ranking, [f64; 3], RankingCi)> {
    let sel: Vec<&TrialRuns> = twin.iter().filter(|t| pick(t)).collect();
    if sel.len() < 3 {
        return None;
    }
    let mut rho = [0.0; 3];
    let mut sd = [0.0; 3];
    let mut ci = [(0.0, 0.0); 3];
    let seeds = sel[0].runs.len();
    for i in 0..3 {
        let a: Vec<f64> = sel.iter().map(|t| t.means()[i]).collect();
        let b: Vec<f64> = sel.iter().map(|t| hw[t.trial].ranked()[i]).collect();
        rho[i] = spearman(&a, &b);
        ci[i] = spearman_ci90(&a, &b, 2000, 90);
        let per_seed: Vec<f64> = (0..seeds)
            .map(|s| {
                let a: Vec<f64> = sel.iter().map(|t| ranked(&t.runs[s].metrics)[i]).collect();
                spearman(&a, &b)
            })
            .collect();
        sd[i] = mean_std(&per_seed).1;
    }
    Some((
        Ranking { trials: sel.len(), mae_deg: rho[0], p95_deg: rho[1], max_deg: rho[2] },
        sd,
        RankingCi { mae_deg: ci[0], p95_deg: ci[1], max_deg: ci[2] },
    ))
}

/// One row of the comparison.
#[derive(Debug, Clone, Serialize)]
pub struct Target {
    pub name: String,
    pub twin_mean: f64,
    pub twin_std: f64,
    /// Seed range of the twin (min, max).
    pub twin_range: (f64, f64),
    pub hardware: Option<f64>,
    /// The rule, in words (e.g. "within 15 %", "in seed range", ">= 0.7").
    pub tolerance: String,
    /// None: reported only, no target.
    pub met: Option<bool>,
    /// How far off, in the rule's terms (relative error, distance to the range, ...).
    pub miss: Option<f64>,
}

#[derive(Debug, Clone, Copy)]
enum Rule {
    Relative(f64),
    Absolute(f64),
    Factor(f64),
    InRange,
    AtLeast(f64),
    Report,
}

fn target(name: &str, twin: &[f64], hardware: Option<f64>, rule: Rule) -> Target {
    let finite: Vec<f64> = twin.iter().copied().filter(|x| x.is_finite()).collect();
    let (m, s) = if finite.is_empty() { (f64::NAN, f64::NAN) } else { mean_std(&finite) };
    let lo = finite.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = finite.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (tolerance, met, miss) = match (rule, hardware) {
        (Rule::Relative(r), Some(h)) => {
            let e = (m - h) / h;
            (format!("within {:.0} %", r * 100.0), Some(e.abs() <= r), Some(e))
        }
        (Rule::Absolute(a), Some(h)) => {
            (format!("within {a}"), Some((m - h).abs() <= a), Some(m - h))
        }
        (Rule::Factor(f), Some(h)) => {
            let ratio = m / h;
            (format!("factor {f}"), Some(ratio <= f && ratio >= 1.0 / f), Some(ratio))
        }
        (Rule::InRange, Some(h)) => {
            let d = if h < lo {
                h - lo
            } else if h > hi {
                h - hi
            } else {
                0.0
            };
            ("in seed range".to_string(), Some(d == 0.0 && lo.is_finite()), Some(d))
        }
        (Rule::AtLeast(x), _) => (format!(">= {x}"), Some(m >= x), Some(m - x)),
        _ => ("reported".to_string(), None, None),
    };
    Target {
        name: name.to_string(),
        twin_mean: m,
        twin_std: s,
        twin_range: (lo, hi),
        hardware,
        tolerance,
        met,
        miss,
    }
}

/// The full comparison.
#[derive(Debug, Clone, Serialize)]
pub struct Check {
    pub targets: Vec<Target>,
    pub stage_a: StageA,
    /// Runs stopped by a guard trip (name, seed, reason).
    pub trips: Vec<(String, u64, String)>,
}

#[derive(Debug, Clone, Serialize)]
pub struct StageA {
    /// held_out (odd trials), all (every trial run).
    pub spearman: serde_json::Value,
    pub ci90: serde_json::Value,
    /// Mean relative error of the seed means against the hardware, per metric.
    pub mean_relative_error: serde_json::Value,
    pub trials: Vec<serde_json::Value>,
}

/// Compares the twin's runs with the hardware.
pub fn compare(twin: &TwinRuns, hw: &Hardware) -> Check {
    let mut targets = Vec::new();
    let mut sp = serde_json::Map::new();
    let mut ci = serde_json::Map::new();
    type Pick = Box<dyn Fn(&TrialRuns) -> bool>;
    let sets: [(&str, Pick); 2] = [
        ("held_out", Box::new(|t: &TrialRuns| t.held_out)),
        ("all", Box::new(|_: &TrialRuns| true)),
    ];
    for (label, pick) in sets.iter() {
        if let Some((r, sd, c)) = ranking(&twin.trials, &hw.trials, pick) {
            sp.insert(label.to_string(), serde_json::to_value(r).unwrap_or_default());
            ci.insert(label.to_string(), serde_json::to_value(c).unwrap_or_default());
            for (i, name) in RANKED.iter().enumerate() {
                let floor = if i == 0 { 0.7 } else { 0.5 };
                let mut t = target(
                    &format!("stage_a.spearman.{name} ({label}, {} trials)", r.trials),
                    &[r.get(i)],
                    None,
                    Rule::AtLeast(floor),
                );
                t.twin_std = sd[i];
                targets.push(t);
            }
        }
    }
    let mut rel = serde_json::Map::new();
    for (i, name) in RANKED.iter().enumerate() {
        let e: Vec<f64> = twin
            .trials
            .iter()
            .map(|t| {
                ((t.means()[i] - hw.trials[t.trial].ranked()[i]) / hw.trials[t.trial].ranked()[i])
                    .abs()
            })
            .collect();
        if !e.is_empty() {
            rel.insert(name.to_string(), serde_json::json!(mean_std(&e).0));
        }
    }
    let trials = twin
        .trials
        .iter()
        .map(|t| {
            let m = t.means();
            let h = hw.trials[t.trial];
            serde_json::json!({
                "trial": t.trial, "held_out": t.held_out,
                "twin": {"mae_deg": m[0], "p95_deg": m[1], "max_deg": m[2]},
                "hardware": {"mae_deg": h.mae_deg, "p95_deg": h.p95_deg, "max_deg": h.max_deg},
            })
        })
        .collect();
    let mut trips = Vec::new();
    for t in &twin.trials {
        for r in &t.runs {
            if let Some(x) = &r.trip {
                trips.push((format!("trial {}", t.trial), r.seed, x.clone()));
            }
        }
    }
    for (name, runs, hwr, hww) in [
        ("headline", &twin.headline, &hw.headline, &hw.headline_window),
        ("baseline", &twin.baseline, &hw.baseline, &hw.baseline_window),
    ] {
        if runs.is_empty() {
            continue;
        }
        for r in runs.iter() {
            if let Some(x) = &r.trip {
                trips.push((name.to_string(), r.seed, x.clone()));
            }
        }
        let f = |g: &dyn Fn(&TwinRun) -> f64| runs.iter().map(g).collect::<Vec<f64>>();
        let n = |k: &str| format!("{name}.{k}");
        let headline = name == "headline";
        let tol = if headline { 0.15 } else { 0.25 };
        targets.push(target(
            &n("mae_deg"),
            &f(&|r| r.metrics.errors.mae_deg),
            Some(hwr.mae_deg),
            Rule::Relative(tol),
        ));
        targets.push(target(
            &n("p95_deg"),
            &f(&|r| r.metrics.errors.p95_deg),
            Some(hwr.p95_deg),
            if headline { Rule::Relative(0.15) } else { Rule::Report },
        ));
        targets.push(target(
            &n("max_deg"),
            &f(&|r| r.metrics.errors.max_deg),
            Some(hwr.max_deg),
            Rule::InRange,
        ));
        targets.push(target(
            &n("u_sat_ratio"),
            &f(&|r| r.metrics.u_sat_ratio),
            Some(hwr.u_sat_ratio),
            Rule::InRange,
        ));
        targets.push(target(
            &n("zeta_growth"),
            &f(&|r| r.metrics.zeta_growth),
            Some(hwr.zeta_growth),
            if headline { Rule::Relative(0.25) } else { Rule::Report },
        ));
        // A run that never crosses counts at its end (the crossing is at least that late).
        let cross = f(&|r| r.metrics.cross["z=pi/2"].unwrap_or(f64::INFINITY));
        let cross: Vec<f64> = cross.iter().map(|c| c.min(FULL_RUN_SECONDS)).collect();
        targets.push(target(
            &n("cross.z=pi/2"),
            &cross,
            hwr.cross_pi_2,
            if headline { Rule::Report } else { Rule::Absolute(CROSSING_TOLERANCE_S) },
        ));
        let w = |g: &dyn Fn(&LogWindowTwin) -> f64| {
            runs.iter().filter_map(|r| r.window.as_ref().map(g)).collect::<Vec<f64>>()
        };
        let label = format!("first {:.0} s", hww.seconds);
        targets.push(target(
            &format!("{name}.rest_fraction ({label})"),
            &w(&|x| x.stick.rest_fraction),
            Some(hww.stick.rest_fraction),
            Rule::Absolute(0.10),
        ));
        targets.push(target(
            &format!("{name}.burst_rate_per_min ({label})"),
            &w(&|x| x.stick.burst_rate_per_min),
            Some(hww.stick.burst_rate_per_min),
            Rule::Report,
        ));
    }
    // Saturation is compared as a ratio too (the factor-2 rule), reported only.
    for (name, runs, hwr) in
        [("headline", &twin.headline, &hw.headline), ("baseline", &twin.baseline, &hw.baseline)]
    {
        if !runs.is_empty() {
            let v: Vec<f64> = runs.iter().map(|r| r.metrics.u_sat_ratio).collect();
            let rule = if name == "headline" { Rule::Factor(2.0) } else { Rule::Relative(0.25) };
            targets.push(target(
                &format!("{name}.u_sat_ratio (mean)"),
                &v,
                Some(hwr.u_sat_ratio),
                rule,
            ));
        }
    }
    Check {
        targets,
        stage_a: StageA {
            spearman: serde_json::Value::Object(sp),
            ci90: serde_json::Value::Object(ci),
            mean_relative_error: serde_json::Value::Object(rel),
            trials,
        },
        trips,
    }
}

/// The calibration objective: closed loop on the fit trials and the log windows, open loop
/// (short horizon) on the logs. Lower is better; every term is dimensionless.
pub struct Objective<'a> {
    pub cfgs: &'a Configs,
    pub hw: &'a Hardware,
    pub fit_trials: Vec<usize>,
    pub seeds: Vec<u64>,
    pub threads: usize,
    /// Open-loop segments of the two logs (short-horizon prediction).
    pub segments: (Vec<plant::fit::Segment>, Vec<plant::fit::Segment>),
}

/// The terms of one evaluation, for the calibration's report.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Terms {
    pub level: f64,
    pub rank: f64,
    pub windows: f64,
    pub stick: f64,
    pub open_loop: f64,
    /// Share of the closed-loop runs a guard stopped (the hardware runs never tripped).
    pub trips: f64,
    pub total: f64,
}

fn ln_ratio(a: f64, b: f64) -> f64 {
    let r = (a.max(1e-9) / b.max(1e-9)).ln();
    if r.is_finite() {
        r
    } else {
        10.0
    }
}

impl Objective<'_> {
    pub fn new<'a>(
        cfgs: &'a Configs,
        hw: &'a Hardware,
        seeds: Vec<u64>,
        threads: usize,
        segment_s: f64,
    ) -> Objective<'a> {
        Objective {
            cfgs,
            hw,
            fit_trials: (0..STAGE_A_TRIALS).filter(|t| t % 2 == 0).collect(),
            seeds,
            threads,
            segments: (
                plant::fit::segments(&hw.headline_log, segment_s),
                plant::fit::segments(&hw.baseline_log, segment_s),
            ),
        }
    }

    /// Evaluates `p`. Runs that fail (e.g. a pre-centring the joint cannot finish) cost a lot
    /// instead of stopping the search.
    pub fn terms(&self, p: &JointParams) -> Terms {
        let plan = Plan {
            trials: self.fit_trials.clone(),
            seeds: self.seeds.clone(),
            full_runs: true,
            // The log windows only: what the twin is fitted to.
            full_seconds: self.hw.baseline_window.seconds,
            threads: self.threads,
        };
        let runs = match run_check(&plan, self.cfgs, self.hw, p) {
            Ok(r) => r,
            Err(_) => return Terms { total: 1e3, ..Terms::default() },
        };
        // Levels: log ratio of seed means to hardware, per trial and metric (max weighs half:
        // a single event, noisy by nature).
        let mut level = 0.0;
        for t in &runs.trials {
            let m = t.means();
            let h = self.hw.trials[t.trial].ranked();
            for i in 0..3 {
                let w = if i == 2 { 0.5 } else { 1.0 };
                level += w * ln_ratio(m[i], h[i]).powi(2);
            }
        }
        level /= runs.trials.len() as f64;
        // Ranking: 1 - rho per metric; the mean error's ranking counts double (it is what a
        // tuner on the twin mostly optimises, and its target is the strictest).
        let mut rank = 0.0;
        if let Some((r, _, _)) = ranking(&runs.trials, &self.hw.trials, |_| true) {
            for (i, w) in [2.0, 1.0, 1.0].into_iter().enumerate() {
                let rho = r.get(i);
                rank += w * if rho.is_finite() { 1.0 - rho } else { 2.0 };
            }
        }
        // Log windows: errors, zeta, peak current, stick statistics.
        let (mut windows, mut stick) = (0.0, 0.0);
        for (runs, hw) in
            [(&runs.headline, &self.hw.headline_window), (&runs.baseline, &self.hw.baseline_window)]
        {
            let n = runs.len() as f64;
            for r in runs.iter() {
                let Some(w) = &r.window else { continue };
                windows += (ln_ratio(w.mae_deg, hw.mae_deg).powi(2)
                    + ln_ratio(w.p95_deg, hw.p95_deg).powi(2)
                    + 0.5 * ln_ratio(w.max_deg, hw.max_deg).powi(2)
                    + 0.5 * ln_ratio(w.peak_goal_raw, hw.peak_goal_raw).powi(2)
                    + ln_ratio(w.zeta_growth, hw.zeta_growth).powi(2))
                    / n;
                // Rest fraction in units of 0.05; burst rate as a log ratio (+1/min floor).
                stick += (((w.stick.rest_fraction - hw.stick.rest_fraction) / 0.05).powi(2)
                    + ln_ratio(
                        w.stick.burst_rate_per_min + 1.0,
                        hw.stick.burst_rate_per_min + 1.0,
                    )
                    .powi(2))
                    / n;
            }
        }
        // Short horizon: open-loop position error of the logs' segments, in units of 1 deg.
        let ql = |log: &FitLog, segs: &[plant::fit::Segment]| {
            let q = plant::fit::evaluate(p, log, segs, plant::fit::Drive::GoalRegister);
            (q.pos_rmse_deg() / 1.0).powi(2)
        };
        let open_loop = 0.5
            * (ql(&self.hw.headline_log, &self.segments.0)
                + ql(&self.hw.baseline_log, &self.segments.1));
        let all: Vec<&TwinRun> = runs
            .trials
            .iter()
            .flat_map(|t| t.runs.iter())
            .chain(runs.headline.iter())
            .chain(runs.baseline.iter())
            .collect();
        let trips = all.iter().filter(|r| r.trip.is_some()).count() as f64 / all.len() as f64;
        let total = level + rank + 0.5 * windows + 0.25 * stick + 0.1 * open_loop + 10.0 * trips;
        Terms { level, rank, windows, stick, open_loop, trips, total }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spearman_by_hand_with_ties() {
        // Same order: 1; reversed: -1.
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 30.0, 40.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        // Ties get the average rank: ranks (1.5, 1.5, 3) vs (1, 2, 3) -> r = 0.8660254.
        assert!((spearman(&[5.0, 5.0, 9.0], &[1.0, 2.0, 3.0]) - 0.75f64.sqrt()).abs() < 1e-12);
        // One swap of neighbours in five: 1 - 6*2/(5*24) = 0.9.
        assert!(
            (spearman(&[1.0, 2.0, 3.0, 4.0, 5.0], &[1.0, 3.0, 2.0, 4.0, 5.0]) - 0.9).abs() < 1e-12
        );
        assert!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_nan());
    }

    #[test]
    fn bootstrap_interval_brackets_the_estimate() {
        let a: Vec<f64> = (0..24).map(|k| k as f64).collect();
        let b: Vec<f64> =
            (0..24).map(|k| (k as f64) + if k % 3 == 0 { 6.0 } else { 0.0 }).collect();
        let r = spearman(&a, &b);
        let (lo, hi) = spearman_ci90(&a, &b, 500, 1);
        assert!(lo <= r && r <= hi && lo < hi, "{lo} {r} {hi}");
        assert_eq!(spearman_ci90(&a, &b, 500, 1), (lo, hi), "reproducible");
    }

    #[test]
    fn stick_statistics_count_rest_and_breakaways() {
        let rate = 24.0;
        let d = 1f64.to_radians();
        // 30 samples at rest, a 4-sample move of 2 deg (a breakaway), 10 at rest (too short
        // before the next move), a 2-sample move of 2 deg (not counted), 30 at rest, a flicker
        // of 1 sample that moves 0.1 deg (not counted).
        let mut v = vec![0; 30];
        let mut q = vec![0.0; 30];
        v.extend([3, 5, 5, 3]);
        q.extend([0.5 * d, 1.0 * d, 1.5 * d, 2.0 * d]);
        v.extend([0; 10]);
        q.extend([2.0 * d; 10]);
        v.extend([-4, -4]);
        q.extend([1.0 * d, 0.0]);
        v.extend([0; 30]);
        q.extend([0.0; 30]);
        v.push(1);
        q.push(0.1 * d);
        v.push(0);
        q.push(0.1 * d);
        let s = StickStats::of(&v, &q, rate);
        let n = v.len() as f64;
        assert!((s.rest_fraction - 71.0 / n).abs() < 1e-12, "{s:?}");
        assert!((s.burst_rate_per_min - 1.0 / (n / rate / 60.0)).abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn hardware_window_statistics() {
        let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
        let cfgs = Configs::load(&root.join("config")).unwrap();
        let hw = Hardware::load(&root.join("../shared/data/companion"), &cfgs).unwrap();
        // The numbers: 59 % and 62 % of the samples at 0 LSB.
        assert!((hw.headline_window.stick.rest_fraction - 0.5917).abs() < 1e-3);
        assert!((hw.baseline_window.stick.rest_fraction - 0.6203).abs() < 1e-3);
        assert_eq!(hw.headline_window.seconds, 45.0);
        assert_eq!(hw.baseline_window.seconds, 150.0);
        assert!(hw.headline_window.stick.burst_rate_per_min > 4.0);
        assert_eq!(hw.trials.len(), STAGE_A_TRIALS);
        assert!((hw.trials[22].mae_deg - 1.292056730560464).abs() < 1e-12);
        assert!((hw.baseline.cross_pi_2.unwrap() - 164.625151).abs() < 1e-9);
        assert!((hw.headline.max_deg - 6.53).abs() < 0.01);
    }
}
