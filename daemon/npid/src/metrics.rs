//! Run metrics (npid.md D; paper Sec. 3.7) and the tuner's hard filters and score J (eq. 21).
//! Offline: these allocate and sort, and are never called from the loop. Errors in degrees; JSON
//! field names follow the companion metrics files (mae_deg, rmse_deg, p95_deg, max_deg,
//! u_sat_ratio, zeta_growth, cross, ...).

use crate::controller::Sample;
use crate::units::deg;
use serde::Serialize;
use std::collections::BTreeMap;
use std::f64::consts::PI;

/// The zeta levels whose first crossing time is reported, with the companion's JSON keys.
pub const ZETA_CROSSINGS: [(&str, f64); 4] =
    [("z=1.0", 1.0), ("z=1.2", 1.2), ("z=1.4", 1.4), ("z=pi/2", PI / 2.0)];

/// Percentile with linear interpolation between order statistics (numpy's default), p in [0, 100].
pub fn percentile(values: &[f64], p: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let pos = p / 100.0 * (v.len() - 1) as f64;
    let (i, frac) = (pos.floor() as usize, pos.fract());
    if i + 1 < v.len() {
        v[i] + frac * (v[i + 1] - v[i])
    } else {
        v[i]
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    if n == 0 {
        f64::NAN
    } else {
        s / n as f64
    }
}

/// Error statistics (deg) of a slice of errors (rad).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ErrorStats {
    pub mae_deg: f64,
    pub rmse_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
    pub min_abs_deg: f64,
}

impl ErrorStats {
    pub fn of(e_rad: &[f64]) -> ErrorStats {
        let a: Vec<f64> = e_rad.iter().map(|e| deg(e.abs())).collect();
        ErrorStats {
            mae_deg: mean(a.iter().copied()),
            rmse_deg: mean(a.iter().map(|x| x * x)).sqrt(),
            p95_deg: percentile(&a, 95.0),
            max_deg: a.iter().copied().fold(f64::NAN, f64::max),
            min_abs_deg: a.iter().copied().fold(f64::NAN, f64::min),
        }
    }
}

/// Step-run additions (Table 5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepMetrics {
    /// Signed error at the last sample (deg).
    pub final_error_deg: f64,
    /// |e| statistics from 1.5 s after the step start.
    pub post_1p5_mae_deg: f64,
    pub post_1p5_p95_deg: f64,
    /// |e| statistics over the last `tail_sec` of the run.
    pub tail_mae_deg: f64,
    pub tail_p95_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunMetrics {
    pub samples: usize,
    pub duration_s: f64,
    #[serde(flatten)]
    pub errors: ErrorStats,
    pub zeta_start: f64,
    pub zeta_end: f64,
    pub zeta_growth: f64,
    pub zeta_dot_mean: f64,
    pub zeta_dot_p95: f64,
    pub u_sat_ratio: f64,
    /// First time (s, run clock) zeta reaches each level; null if never.
    pub cross: BTreeMap<&'static str, Option<f64>>,
    /// mean |goal current| / max_current_raw.
    pub effort_ratio: f64,
    /// mean |u_cmd| / max_control: the tuner's "u activity".
    pub u_activity_ratio: f64,
    pub u_abs_max: f64,
    /// Achieved / commanded motion span (max - min of q over max - min of q_ref).
    pub span_ratio: f64,
    /// Fitted first-harmonic amplitude of q over that of q_ref at the reference frequency.
    pub amplitude_ratio: Option<f64>,
    /// Phase of q_ref minus phase of q at the reference frequency (deg; positive = q lags).
    pub phase_lag_deg: Option<f64>,
    /// Pearson correlation of q and q_ref.
    pub correlation: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step: Option<StepMetrics>,
}

/// What the metrics need beyond the samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsContext {
    pub max_control: f64,
    pub max_current_raw: f64,
    /// Sine frequency (Hz) for amplitude ratio and phase lag; None for steps.
    pub frequency_hz: Option<f64>,
    /// Step start (s) for step metrics; None for sine runs.
    pub step_start_sec: Option<f64>,
    /// Length of the "tail" window for step metrics (s).
    pub tail_sec: f64,
}

/// Amplitude and phase of the first harmonic of x(t) at w (least squares on sin/cos, mean removed).
fn harmonic(t: &[f64], x: &[f64], w: f64) -> (f64, f64) {
    let m = mean(x.iter().copied());
    let (mut ss, mut cc, mut sc, mut xs, mut xc) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (&ti, &xi) in t.iter().zip(x) {
        let (s, c) = (w * ti).sin_cos();
        ss += s * s;
        cc += c * c;
        sc += s * c;
        xs += (xi - m) * s;
        xc += (xi - m) * c;
    }
    let det = ss * cc - sc * sc;
    let a = (xs * cc - xc * sc) / det;
    let b = (xc * ss - xs * sc) / det;
    ((a * a + b * b).sqrt(), b.atan2(a))
}

fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let (mx, my) = (mean(x.iter().copied()), mean(y.iter().copied()));
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in x.iter().zip(y) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    sxy / (sxx * syy).sqrt()
}

fn span(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
        - v.iter().copied().fold(f64::INFINITY, f64::min)
}

impl RunMetrics {
    pub fn compute(s: &[Sample], ctx: &MetricsContext) -> RunMetrics {
        // Times are the run clock (the logs' t, which starts at ~0), as in the companion's `cross`.
        let t0 = s.first().map_or(0.0, |x| x.t);
        let t: Vec<f64> = s.iter().map(|x| x.t).collect();
        let e: Vec<f64> = s.iter().map(|x| x.errors.e).collect();
        let q: Vec<f64> = s.iter().map(|x| x.q).collect();
        let q_ref: Vec<f64> = s.iter().map(|x| x.reference.q_ref).collect();
        let zeta: Vec<f64> = s.iter().map(|x| x.law.zeta).collect();
        let zeta_dot: Vec<f64> = s.iter().map(|x| x.law.zeta_dot).collect();
        let n = s.len().max(1) as f64;
        let mut cross = BTreeMap::new();
        for (key, level) in ZETA_CROSSINGS {
            cross.insert(key, zeta.iter().position(|&z| z >= level).map(|i| t[i]));
        }
        let (amplitude_ratio, phase_lag_deg) = match ctx.frequency_hz {
            Some(f) if f > 0.0 && s.len() > 2 => {
                let w = 2.0 * PI * f;
                let (aq, pq) = harmonic(&t, &q, w);
                let (ar, pr) = harmonic(&t, &q_ref, w);
                let lag = (pr - pq + PI).rem_euclid(2.0 * PI) - PI;
                (Some(aq / ar), Some(deg(lag)))
            }
            _ => (None, None),
        };
        let step = ctx.step_start_sec.map(|ts| {
            let post: Vec<f64> =
                t.iter().zip(&e).filter(|(ti, _)| **ti >= ts + 1.5).map(|(_, e)| *e).collect();
            let t_end = t.last().copied().unwrap_or(0.0);
            let tail: Vec<f64> = t
                .iter()
                .zip(&e)
                .filter(|(ti, _)| **ti >= t_end - ctx.tail_sec)
                .map(|(_, e)| *e)
                .collect();
            let (p, tl) = (ErrorStats::of(&post), ErrorStats::of(&tail));
            StepMetrics {
                final_error_deg: e.last().map_or(f64::NAN, |e| deg(*e)),
                post_1p5_mae_deg: p.mae_deg,
                post_1p5_p95_deg: p.p95_deg,
                tail_mae_deg: tl.mae_deg,
                tail_p95_deg: tl.p95_deg,
            }
        });
        let zeta_start = zeta.first().copied().unwrap_or(f64::NAN);
        let zeta_end = zeta.last().copied().unwrap_or(f64::NAN);
        RunMetrics {
            samples: s.len(),
            duration_s: t.last().map_or(0.0, |t| t - t0),
            errors: ErrorStats::of(&e),
            zeta_start,
            zeta_end,
            zeta_growth: zeta_end - zeta_start,
            zeta_dot_mean: mean(zeta_dot.iter().copied()),
            zeta_dot_p95: percentile(&zeta_dot, 95.0),
            u_sat_ratio: s.iter().filter(|x| x.law.saturated).count() as f64 / n,
            cross,
            effort_ratio: mean(s.iter().map(|x| x.current.goal_current_raw.abs()))
                / ctx.max_current_raw,
            u_activity_ratio: mean(s.iter().map(|x| x.law.u_cmd.abs())) / ctx.max_control,
            u_abs_max: s.iter().map(|x| x.law.u_cmd.abs()).fold(0.0, f64::max),
            span_ratio: span(&q) / span(&q_ref),
            amplitude_ratio,
            phase_lag_deg,
            correlation: pearson(&q, &q_ref),
            step,
        }
    }
}

/// The tuner's score (paper Sec. 3.6, eq. 21) and its hard filters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tuner {
    /// Minimum u activity ratio below which Pi_u penalises (not published; 0 disables Pi_u).
    pub r_u_min: f64,
    /// |zeta| bound of Pi_zeta.
    pub zeta_abs_max: f64,
    /// Soft limits the archive penalised with 1e6 + 100 * excess (npid.md D).
    pub zeta_growth_max: f64,
    pub tail_p95_max_deg: f64,
}

impl Default for Tuner {
    fn default() -> Self {
        Tuner { r_u_min: 0.0, zeta_abs_max: 20.0, zeta_growth_max: 0.18, tail_p95_max_deg: 8.0 }
    }
}

/// Why a run was rejected outright.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rejection {
    TooFewSamples(usize),
    SpanRatio(f64),
    MaxError(f64),
    P95(f64),
}

/// The metric values the score uses (so archived trials can be scored without their samples).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScoreInputs {
    pub samples: usize,
    pub mae_deg: f64,
    pub rmse_deg: f64,
    pub p95_deg: f64,
    pub max_deg: f64,
    pub sat_ratio: f64,
    pub effort_ratio: f64,
    pub span_ratio: f64,
    pub u_activity_ratio: f64,
    pub zeta_abs_max: f64,
    pub u_max: f64,
    pub zeta_growth: f64,
    pub tail_p95_deg: Option<f64>,
}

impl From<&RunMetrics> for ScoreInputs {
    fn from(m: &RunMetrics) -> Self {
        ScoreInputs {
            samples: m.samples,
            mae_deg: m.errors.mae_deg,
            rmse_deg: m.errors.rmse_deg,
            p95_deg: m.errors.p95_deg,
            max_deg: m.errors.max_deg,
            sat_ratio: m.u_sat_ratio,
            effort_ratio: m.effort_ratio,
            span_ratio: m.span_ratio,
            u_activity_ratio: m.u_activity_ratio,
            zeta_abs_max: m.zeta_start.abs().max(m.zeta_end.abs()),
            u_max: m.u_abs_max,
            zeta_growth: m.zeta_growth,
            tail_p95_deg: m.step.map(|s| s.tail_p95_deg),
        }
    }
}

impl Tuner {
    /// Hard rejection (Sec. 3.6): fewer than 40 samples, span ratio outside [0.12, 1.40],
    /// max |e| > 25 deg, P95 > 12 deg.
    pub fn reject(&self, m: &ScoreInputs) -> Option<Rejection> {
        if m.samples < 40 {
            Some(Rejection::TooFewSamples(m.samples))
        } else if !(0.12..=1.40).contains(&m.span_ratio) {
            Some(Rejection::SpanRatio(m.span_ratio))
        } else if m.max_deg > 25.0 {
            Some(Rejection::MaxError(m.max_deg))
        } else if m.p95_deg > 12.0 {
            Some(Rejection::P95(m.p95_deg))
        } else {
            None
        }
    }

    /// Eq. (21), minimised:
    /// J = 1.0 MAE + 0.6 RMSE + 0.2 P95 + 0.03 e_max + 1.5 (10 r_sat) + 0.1 (5 r_eff)
    ///   + 0.8 (10 |1 - r_span|) + 0.8 (10 Pi_u) + 0.1 Pi_zeta + 0.05 u_max.
    pub fn score_j(&self, m: &ScoreInputs) -> f64 {
        let pi_u = (self.r_u_min - m.u_activity_ratio).max(0.0);
        let pi_zeta = (m.zeta_abs_max - self.zeta_abs_max).max(0.0);
        1.0 * m.mae_deg
            + 0.6 * m.rmse_deg
            + 0.2 * m.p95_deg
            + 0.03 * m.max_deg
            + 1.5 * (10.0 * m.sat_ratio)
            + 0.1 * (5.0 * m.effort_ratio)
            + 0.8 * (10.0 * (1.0 - m.span_ratio).abs())
            + 0.8 * (10.0 * pi_u)
            + 0.1 * pi_zeta
            + 0.05 * m.u_max
    }

    /// The archive's penalty for soft-limit violations: Some(1e6 + 100 * total excess), or None
    /// when within limits. Checked against the 24-trial archive (trials 0, 15, 20).
    pub fn penalty(&self, m: &ScoreInputs) -> Option<f64> {
        let excess = (m.zeta_growth - self.zeta_growth_max).max(0.0)
            + m.tail_p95_deg.map_or(0.0, |p| (p - self.tail_p95_max_deg).max(0.0));
        (excess > 0.0).then_some(1.0e6 + 100.0 * excess)
    }
}

/// Ranks 1..n of `v` (ascending: 1 = smallest = best J), ties get their average rank.
pub fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = avg;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rho: the Pearson correlation of the ranks (ties averaged, as scipy's
/// `spearmanr`). None for fewer than two pairs or when one side has a single rank.
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    assert_eq!(x.len(), y.len(), "spearman of unequal lengths");
    if x.len() < 2 {
        return None;
    }
    let (rx, ry) = (ranks(x), ranks(y));
    let n = rx.len() as f64;
    let (mx, my) = (rx.iter().sum::<f64>() / n, ry.iter().sum::<f64>() / n);
    let (mut sxy, mut sxx, mut syy) = (0.0, 0.0, 0.0);
    for (a, b) in rx.iter().zip(&ry) {
        sxy += (a - mx) * (b - my);
        sxx += (a - mx) * (a - mx);
        syy += (b - my) * (b - my);
    }
    (sxx > 0.0 && syy > 0.0).then(|| sxy / (sxx * syy).sqrt())
}
