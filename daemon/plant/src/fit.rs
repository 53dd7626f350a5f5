//! Fitting the joint model ([`crate::model::Joint`]) to published hardware logs.
//!
//! Pure functions: load a log ([`Log::parse`] / [`Log::load`]), cut it into multiple-shooting
//! segments ([`segments`]), simulate one segment open-loop with the logged current
//! ([`simulate_segment`]), score the model ([`evaluate`], [`cost`]), and a small derivative-free
//! minimiser ([`nelder_mead`]) over the few free parameters ([`Free`]). The `fit-plant` binary
//! (src/bin/fit-plant.rs) runs the open-loop fit and writes
//! `config/plant/ned3pro-wrist-openloop.toml`; `npid calibrate` (clients/lab) reuses the
//! segments, the scoring and the minimiser for the closed-loop calibration.
//!
//! Log format: the companion repository's closed-loop CSV (one row per control sample, 24 Hz;
//! columns by header name). Used columns:
//! - `t` (s); `q_meas_rad` = Present Position ticks * 2*pi/4096;
//! - `qd_meas_rad_s` = the LOW-PASS FILTERED Present Velocity, `y_k = (1-a) y_(k-1) + a x_k`
//!   with `a` = the run's `qd_lpf_alpha` and `y_(-1) = 0`; the register velocity is recovered as
//!   `x_k = (y_k - (1-a) y_(k-1))/a` and rounded to whole LSB (0.229 rpm);
//! - `goal_current_raw` (the unrounded goal; the register got `round(goal)`, 2.69 mA units);
//! - `present_current_raw` (Present Current, 2.69 mA units).
//!
//! Timing (as in the runner and in `npid sim`): at row k the registers were read, then the goal
//! of row k was written, and it acted until the read of row k+1. The simulation therefore records
//! the model state at row k, then applies the goal of row k for `t[k+1] - t[k]`.
//!
//! Multiple shooting: the open-loop plant is marginally stable (a free integrator in position),
//! so each segment restarts the model at rest at the logged position of its first row. Segments
//! start on rows where the register velocity is 0 (the joint is stuck in ~60 % of the rows), so
//! "at rest" is the logged state, not an approximation.

use std::path::Path;

use crate::model::{Joint, RAD_PER_TICK, VELOCITY_LSB_RAD_S};
use crate::params::JointParams;

/// Present/Goal Current LSB, A.
pub const CURRENT_A_PER_LSB: f64 = dynamixel::units::CURRENT_A_PER_LSB;

/// One hardware log, reduced to what the fit needs.
#[derive(Debug, Clone)]
pub struct Log {
    /// Sample time, s.
    pub t: Vec<f64>,
    /// Present Position, rad (whole ticks).
    pub q: Vec<f64>,
    /// Present Velocity register recovered from the filtered column, LSB (integers).
    pub vel_lsb: Vec<f64>,
    /// Goal current as computed (unrounded), raw 2.69 mA units.
    pub goal_raw: Vec<f64>,
    /// Present Current, raw 2.69 mA units.
    pub present_current_raw: Vec<f64>,
}

/// Which logged current drives the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Drive {
    /// The Goal Current register, `round(goal_current_raw)` of the same row, held until the next
    /// row (what the device received; the same path as `npid sim`).
    GoalRegister,
    /// Present Current of the NEXT row (the current measured during the interval), held over the
    /// interval; noisy and quantised, for comparison only.
    PresentCurrent,
}

impl Log {
    /// Parses the CSV text; `qd_lpf_alpha` is the run's velocity filter coefficient.
    pub fn parse(text: &str, qd_lpf_alpha: f64) -> Result<Log, String> {
        if !(qd_lpf_alpha > 0.0 && qd_lpf_alpha <= 1.0) {
            return Err(format!("qd_lpf_alpha {qd_lpf_alpha} outside (0, 1]"));
        }
        let mut lines = text.lines();
        let header: Vec<&str> =
            lines.next().ok_or("empty log")?.split(',').map(str::trim).collect();
        let col = |name: &str| {
            header.iter().position(|h| *h == name).ok_or(format!("log has no column `{name}`"))
        };
        let (ct, cq, cqd, cg, cpc) = (
            col("t")?,
            col("q_meas_rad")?,
            col("qd_meas_rad_s")?,
            col("goal_current_raw")?,
            col("present_current_raw")?,
        );
        let mut log = Log {
            t: vec![],
            q: vec![],
            vel_lsb: vec![],
            goal_raw: vec![],
            present_current_raw: vec![],
        };
        let mut y_prev = 0.0;
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let f: Vec<&str> = line.split(',').collect();
            let num = |c: usize| -> Result<f64, String> {
                f.get(c)
                    .ok_or(format!("row {}: too few fields", i + 2))?
                    .trim()
                    .parse::<f64>()
                    .map_err(|e| format!("row {}: {e}", i + 2))
            };
            let y = num(cqd)?;
            let x = (y - (1.0 - qd_lpf_alpha) * y_prev) / qd_lpf_alpha;
            y_prev = y;
            log.t.push(num(ct)?);
            log.q.push((num(cq)? / RAD_PER_TICK).round() * RAD_PER_TICK);
            log.vel_lsb.push((x / VELOCITY_LSB_RAD_S).round());
            log.goal_raw.push(num(cg)?);
            log.present_current_raw.push(num(cpc)?);
        }
        if log.t.len() < 2 {
            return Err("log has fewer than two rows".into());
        }
        Ok(log)
    }

    /// Reads and parses a log file; errors name the path.
    pub fn load(path: impl AsRef<Path>, qd_lpf_alpha: f64) -> Result<Log, String> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Log::parse(&text, qd_lpf_alpha).map_err(|e| format!("{}: {e}", path.display()))
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The current (A) applied from row k to row k+1.
    pub fn current_a(&self, k: usize, drive: Drive) -> f64 {
        match drive {
            Drive::GoalRegister => self.goal_raw[k].round() * CURRENT_A_PER_LSB,
            Drive::PresentCurrent => {
                self.present_current_raw[(k + 1).min(self.len() - 1)] * CURRENT_A_PER_LSB
            }
        }
    }
}

/// Rows `[start, end)` simulated from rest at the logged position of `start`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Segment {
    pub start: usize,
    pub end: usize,
}

/// Cuts the log into consecutive segments of about `seconds` each: each starts on the first row
/// at or after the nominal boundary with a zero register velocity (at rest), and ends where the
/// next one starts (the last one at the end of the log). Segments shorter than a second are
/// merged into the previous one.
pub fn segments(log: &Log, seconds: f64) -> Vec<Segment> {
    let n = log.len();
    let rate = (n - 1) as f64 / (log.t[n - 1] - log.t[0]);
    let nominal = ((seconds * rate).round() as usize).max(2);
    let min_len = (rate.round() as usize).max(2);
    let mut starts = vec![];
    let mut k = 0;
    while k < n {
        while k < n && log.vel_lsb[k] != 0.0 {
            k += 1;
        }
        if k + min_len >= n {
            break;
        }
        starts.push(k);
        k += nominal;
    }
    let mut segs: Vec<Segment> = vec![];
    for (i, &s) in starts.iter().enumerate() {
        let e = starts.get(i + 1).copied().unwrap_or(n);
        segs.push(Segment { start: s, end: e });
    }
    segs
}

/// The model's output angle (rad) and speed (rad/s) at each row of `seg`, noise-free, started at
/// rest at the logged position of the first row and driven by the logged current. The plant is
/// advanced in 1 ms chunks, as the virtual device does (each chunk in the model's internal steps).
pub fn simulate_segment(
    params: &JointParams,
    log: &Log,
    seg: Segment,
    drive: Drive,
    out: &mut Vec<(f64, f64)>,
) {
    out.clear();
    let p = JointParams { position_noise_ticks: 0.0, velocity_noise_lsb: 0.0, ..params.clone() };
    let mut j = Joint::new(p, 0, log.q[seg.start]);
    for k in seg.start..seg.end {
        out.push((j.true_position_rad(), j.true_velocity_rad_s()));
        if k + 1 >= log.len() {
            break;
        }
        j.set_current_command(log.current_a(k, drive));
        let mut left = log.t[k + 1] - log.t[k];
        while left > 1e-12 {
            let step = left.min(1e-3);
            j.advance(step);
            left -= step;
        }
    }
}

/// Fit quality over a set of segments.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quality {
    /// Position RMSE, rad.
    pub pos_rmse_rad: f64,
    /// Velocity RMSE against the Present Velocity register, rad/s.
    pub vel_rmse_rad_s: f64,
    /// Largest position error, rad.
    pub pos_max_rad: f64,
    /// Rows compared.
    pub rows: usize,
}

impl Quality {
    pub fn pos_rmse_deg(&self) -> f64 {
        self.pos_rmse_rad.to_degrees()
    }
}

/// Simulates every segment and compares with the log (the first row of a segment, where the
/// model is set to the log, is not counted).
pub fn evaluate(params: &JointParams, log: &Log, segs: &[Segment], drive: Drive) -> Quality {
    let mut buf = Vec::with_capacity(256);
    let (mut sq, mut sv, mut mx, mut n) = (0.0, 0.0, 0.0f64, 0usize);
    for &s in segs {
        simulate_segment(params, log, s, drive, &mut buf);
        for (i, &(q, v)) in buf.iter().enumerate().skip(1) {
            let k = s.start + i;
            let dq = q - log.q[k];
            let dv = v - log.vel_lsb[k] * VELOCITY_LSB_RAD_S;
            sq += dq * dq;
            sv += dv * dv;
            mx = mx.max(dq.abs());
            n += 1;
        }
    }
    let n1 = n.max(1) as f64;
    Quality {
        pos_rmse_rad: (sq / n1).sqrt(),
        vel_rmse_rad_s: (sv / n1).sqrt(),
        pos_max_rad: mx,
        rows: n,
    }
}

/// Scale of a position error in the cost, rad (1 deg).
pub const COST_POS_SCALE_RAD: f64 = std::f64::consts::PI / 180.0;
/// Scale of a velocity error in the cost, rad/s (the register velocity is spiky: 10 LSB).
pub const COST_VEL_SCALE_RAD_S: f64 = 10.0 * VELOCITY_LSB_RAD_S;

/// The fit's cost: (pos RMSE / 1 deg)^2 + (vel RMSE / 10 LSB)^2.
pub fn cost(q: &Quality) -> f64 {
    cost_with(q, COST_POS_SCALE_RAD, COST_VEL_SCALE_RAD_S)
}

/// The cost with other scales: (pos RMSE / pos_scale)^2 + (vel RMSE / vel_scale)^2.
pub fn cost_with(q: &Quality, pos_scale_rad: f64, vel_scale_rad_s: f64) -> f64 {
    (q.pos_rmse_rad / pos_scale_rad).powi(2) + (q.vel_rmse_rad_s / vel_scale_rad_s).powi(2)
}

/// The free parameters of the fit and their transformed coordinates (logs of positive values,
/// so the optimiser is unconstrained). The torque constant stays at the datasheet value, the
/// link inertia is folded into the reflected one (only the sum is identifiable), backlash and
/// the rail are datasheet values.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Free {
    /// Total inertia (written as reflected inertia, link inertia 0), log.
    Inertia,
    /// Coulomb friction, log.
    Coulomb,
    /// Static minus Coulomb friction, log.
    StaticExcess,
    /// Stribeck velocity, log.
    StribeckVelocity,
    /// Viscous friction, log.
    Viscous,
    /// Gravity torque m*g*l, log.
    Gravity,
    /// Gravity down angle, rad (linear).
    GravityDown,
    /// Current dead band, log.
    Deadband,
    /// Current-loop lag, log.
    Lag,
    /// Frictional ageing time constant, log.
    StaticRise,
    /// Transmission backlash, log (the datasheet's 0.25 deg is the servo alone; the joint adds
    /// its own play).
    Backlash,
}

pub const ALL_FREE: [Free; 11] = [
    Free::Inertia,
    Free::Coulomb,
    Free::StaticExcess,
    Free::StribeckVelocity,
    Free::Viscous,
    Free::Gravity,
    Free::GravityDown,
    Free::Deadband,
    Free::Lag,
    Free::StaticRise,
    Free::Backlash,
];

/// What the fit frees by default: everything but the current-loop lag (a 1 ms-scale lag is not
/// identifiable from 24 Hz samples; freed, it runs to its 0.1 s bound as a stand-in low-pass and
/// trades off against the inertia, at the same cost).
pub const DEFAULT_FREE: [Free; 8] = [
    Free::Inertia,
    Free::Coulomb,
    Free::StaticExcess,
    Free::StribeckVelocity,
    Free::Viscous,
    Free::Gravity,
    Free::GravityDown,
    Free::Deadband,
];

impl Free {
    pub fn name(self) -> &'static str {
        match self {
            Free::Inertia => "reflected_inertia_kg_m2",
            Free::Coulomb => "coulomb_friction_n_m",
            Free::StaticExcess => "static_friction_n_m",
            Free::StribeckVelocity => "stribeck_velocity_rad_s",
            Free::Viscous => "viscous_friction_n_m_s_per_rad",
            Free::Gravity => "gravity_torque_n_m",
            Free::GravityDown => "gravity_down_angle_rad",
            Free::Deadband => "current_deadband_a",
            Free::Lag => "current_lag_s",
            Free::StaticRise => "static_friction_rise_s",
            Free::Backlash => "backlash_rad",
        }
    }

    /// The coordinate of this parameter in `p`.
    pub fn get(self, p: &JointParams) -> f64 {
        let ln = |v: f64| v.max(1e-12).ln();
        match self {
            Free::Inertia => ln(p.total_inertia_kg_m2()),
            Free::Coulomb => ln(p.coulomb_friction_n_m),
            Free::StaticExcess => ln(p.static_friction_n_m - p.coulomb_friction_n_m),
            Free::StribeckVelocity => ln(p.stribeck_velocity_rad_s),
            Free::Viscous => ln(p.viscous_friction_n_m_s_per_rad),
            Free::Gravity => ln(p.gravity_torque_n_m),
            Free::GravityDown => p.gravity_down_angle_rad,
            Free::Deadband => ln(p.current_deadband_a),
            Free::Lag => ln(p.current_lag_s),
            Free::StaticRise => ln(p.static_friction_rise_s),
            Free::Backlash => ln(p.backlash_rad),
        }
    }

    /// Sets this parameter from its coordinate `x` (clamped into the parameter's valid range).
    pub fn set(self, p: &mut JointParams, x: f64) {
        let e = |lo: f64, hi: f64| x.min(700.0).exp().clamp(lo, hi);
        match self {
            Free::Inertia => {
                p.reflected_inertia_kg_m2 = e(1e-5, 1.0);
                p.link_inertia_kg_m2 = 0.0;
            }
            Free::Coulomb => p.coulomb_friction_n_m = e(1e-6, 1.0),
            // Applied after Coulomb (ALL_FREE order) so the excess is added to the new value.
            Free::StaticExcess => p.static_friction_n_m = p.coulomb_friction_n_m + e(1e-6, 2.0),
            Free::StribeckVelocity => p.stribeck_velocity_rad_s = e(1e-4, 10.0),
            Free::Viscous => p.viscous_friction_n_m_s_per_rad = e(1e-7, 10.0),
            Free::Gravity => p.gravity_torque_n_m = e(1e-6, 20.0),
            Free::GravityDown => {
                p.gravity_down_angle_rad = x.clamp(-std::f64::consts::TAU, std::f64::consts::TAU)
            }
            Free::Deadband => p.current_deadband_a = e(1e-7, 0.5),
            Free::Lag => p.current_lag_s = e(1e-5, 0.1),
            Free::StaticRise => p.static_friction_rise_s = e(1e-4, 10.0),
            Free::Backlash => p.backlash_rad = e(1e-5, 0.1),
        }
    }
}

/// `base` with the free parameters set from `x` (in the order of `free`, which must follow
/// [`ALL_FREE`]'s order for Coulomb before StaticExcess).
pub fn apply(base: &JointParams, free: &[Free], x: &[f64]) -> JointParams {
    let mut p = base.clone();
    // Coulomb first, so that the static excess is added to the fitted Coulomb value.
    let mut order: Vec<usize> = (0..free.len()).collect();
    order.sort_by_key(|&i| ALL_FREE.iter().position(|f| *f == free[i]).unwrap_or(usize::MAX));
    let excess = free.iter().position(|f| *f == Free::StaticExcess);
    let static_excess_base = base.static_friction_n_m - base.coulomb_friction_n_m;
    for i in order {
        free[i].set(&mut p, x[i]);
    }
    if excess.is_none() {
        p.static_friction_n_m = p.coulomb_friction_n_m + static_excess_base.max(0.0);
    }
    p
}

/// The coordinates of `p` for `free`.
pub fn coordinates(p: &JointParams, free: &[Free]) -> Vec<f64> {
    free.iter().map(|f| f.get(p)).collect()
}

/// Nelder-Mead simplex minimisation of `f` from `x0` with initial steps `step`; stops after
/// `max_evals` evaluations or when the simplex's cost spread falls below `ftol`. Returns the best
/// point and its cost. Deterministic.
pub fn nelder_mead(
    f: impl FnMut(&[f64]) -> f64,
    x0: &[f64],
    step: &[f64],
    max_evals: usize,
    ftol: f64,
) -> (Vec<f64>, f64) {
    let m = minimise(f, x0, step, max_evals, ftol);
    (m.x, m.cost)
}

/// The outcome of [`minimise`].
#[derive(Debug, Clone, PartialEq)]
pub struct Minimum {
    pub x: Vec<f64>,
    pub cost: f64,
    pub evals: usize,
    /// The simplex's cost spread fell below `ftol` (false: stopped by `max_evals`, so `x` is
    /// only the best point seen, not a minimum).
    pub converged: bool,
}

/// [`nelder_mead`], also saying whether it converged and how many evaluations it used.
pub fn minimise(
    mut f: impl FnMut(&[f64]) -> f64,
    x0: &[f64],
    step: &[f64],
    max_evals: usize,
    ftol: f64,
) -> Minimum {
    let mut converged = false;
    let n = x0.len();
    let mut pts: Vec<Vec<f64>> = vec![x0.to_vec()];
    for i in 0..n {
        let mut x = x0.to_vec();
        x[i] += step[i];
        pts.push(x);
    }
    let mut fs: Vec<f64> = pts.iter().map(|x| f(x)).collect();
    let mut evals = n + 1;
    while evals < max_evals {
        let mut idx: Vec<usize> = (0..=n).collect();
        idx.sort_by(|&a, &b| fs[a].total_cmp(&fs[b]));
        pts = idx.iter().map(|&i| pts[i].clone()).collect();
        fs = idx.iter().map(|&i| fs[i]).collect();
        if (fs[n] - fs[0]).abs() <= ftol * (1.0 + fs[0].abs()) {
            converged = true;
            break;
        }
        let centroid: Vec<f64> =
            (0..n).map(|d| pts[..n].iter().map(|p| p[d]).sum::<f64>() / n as f64).collect();
        let along = |t: f64| -> Vec<f64> {
            (0..n).map(|d| centroid[d] + t * (pts[n][d] - centroid[d])).collect()
        };
        let xr = along(-1.0);
        let fr = f(&xr);
        evals += 1;
        if fr < fs[0] {
            let xe = along(-2.0);
            let fe = f(&xe);
            evals += 1;
            if fe < fr {
                pts[n] = xe;
                fs[n] = fe;
            } else {
                pts[n] = xr;
                fs[n] = fr;
            }
        } else if fr < fs[n - 1] {
            pts[n] = xr;
            fs[n] = fr;
        } else {
            let (xc, fc) = if fr < fs[n] {
                let x = along(-0.5);
                let v = f(&x);
                (x, v)
            } else {
                let x = along(0.5);
                let v = f(&x);
                (x, v)
            };
            evals += 1;
            if fc < fs[n].min(fr) {
                pts[n] = xc;
                fs[n] = fc;
            } else {
                // shrink towards the best
                for i in 1..=n {
                    pts[i] = (0..n).map(|d| pts[0][d] + 0.5 * (pts[i][d] - pts[0][d])).collect();
                    fs[i] = f(&pts[i]);
                }
                evals += n;
            }
        }
    }
    let best = (0..=n).min_by(|&a, &b| fs[a].total_cmp(&fs[b])).unwrap_or(0);
    Minimum { x: pts[best].clone(), cost: fs[best], evals, converged }
}

/// Paths and filter coefficients of the two published logs, relative to the companion data
/// folder (`shared/data/companion/data/best_results/raw`).
pub const HEADLINE_LOG: (&str, f64) = ("nuss_break_c12a_300.csv", 0.1383932134);
pub const PURE_LOG: (&str, f64) = ("nussbaum_compare_pure_300.csv", 0.1014495263);

/// Multiple-shooting segment length used by the fit and the test, s.
pub const SEGMENT_S: f64 = 3.0;
