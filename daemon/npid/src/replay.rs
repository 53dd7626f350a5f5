//! Teacher-forced replay of a published hardware log (DECISIONS.md "npid (fixed)").
//!
//! Measurements (t, q_meas_rad, qd_meas_rad_s) come from the log; every internal evolves on its
//! own from the first row; dt = 1/rate. The log's qd_meas_rad_s is the FILTERED velocity, so the
//! register velocity fed to the controller is recovered by inverting the filter (npid.md B.2):
//! qd_raw,k = (qd_f,k - (1 - a) qd_f,k-1) / a. Pure: the caller reads the file.

use crate::controller::{ControllerParams, Joint, Law, Measurement, Sample};
use crate::error::StepError;
use crate::law::Forcing;
use thiserror::Error;

/// A parsed CSV log: header names and rows of numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct Log {
    pub columns: Vec<String>,
    pub rows: Vec<Vec<f64>>,
}

#[derive(Debug, Clone, PartialEq, Error)]
pub enum LogError {
    #[error("log is empty (no header)")]
    Empty,
    #[error("log has no column `{0}`")]
    MissingColumn(String),
    #[error("row {row}: expected {expected} fields, found {found}")]
    FieldCount { row: usize, expected: usize, found: usize },
    #[error("row {row}, column `{column}`: not a number: {text:?}")]
    NotANumber { row: usize, column: String, text: String },
    #[error("row {row}: {source}")]
    Step { row: usize, source: StepError },
    #[error("--force {0}: not a forceable internal (one of {1})")]
    NotForceable(String, String),
}

impl Log {
    /// Rows are 0-based data rows (the header is not counted). Every field must parse as f64.
    pub fn parse(text: &str) -> Result<Log, LogError> {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let header = lines.next().ok_or(LogError::Empty)?;
        let columns: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
        let mut rows = Vec::new();
        for (row, line) in lines.enumerate() {
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != columns.len() {
                return Err(LogError::FieldCount {
                    row,
                    expected: columns.len(),
                    found: fields.len(),
                });
            }
            let mut values = Vec::with_capacity(fields.len());
            for (col, f) in fields.iter().enumerate() {
                let v: f64 = f.trim().parse().map_err(|_| LogError::NotANumber {
                    row,
                    column: columns[col].clone(),
                    text: f.to_string(),
                })?;
                values.push(v);
            }
            rows.push(values);
        }
        Ok(Log { columns, rows })
    }

    pub fn index(&self, name: &str) -> Result<usize, LogError> {
        self.columns
            .iter()
            .position(|c| c == name)
            .ok_or_else(|| LogError::MissingColumn(name.to_string()))
    }
}

/// Internals `--force` can take from the log.
pub const FORCEABLE: [&str; 4] = ["kappa_delta", "zeta", "psi_hat_norm", "goal_current_raw"];

/// The logged columns this controller reproduces, with how to read each from a [`Sample`].
/// NPID-only columns are skipped for PID laws.
/// Also the column set of our own sample logs (`npid sim`, the logger), which are a superset.
pub type Getter = fn(&Sample, &ControllerParams) -> f64;
pub const COLUMNS: &[(&str, bool, Getter)] = &[
    ("q_ref_rad", false, |s, _| s.reference.q_ref),
    ("qd_ref_rad_s", false, |s, _| s.reference.qd_ref),
    ("qd_meas_rad_s", false, |s, _| s.errors.qd_f),
    ("e_rad", false, |s, _| s.errors.e),
    ("e_dot_rad_s", false, |s, _| s.errors.e_dot),
    ("e_int", false, |s, _| s.errors.e_int),
    ("psi", false, |s, _| s.errors.psi),
    ("psi_dot", false, |s, _| s.errors.psi_dot),
    ("kappa_delta", true, |s, _| s.law.kappa_delta),
    ("nussbaum_n", true, |s, _| s.law.nussbaum_n),
    ("zeta", true, |s, _| s.law.zeta),
    ("zeta_dot", true, |s, _| s.law.zeta_dot),
    ("u_cmd", false, |s, _| s.law.u_cmd),
    ("u_aux", true, |s, _| s.law.u_aux),
    ("u_robust", true, |_, _| 0.0),
    ("u_fric", false, |s, _| s.law.u_fric),
    ("tail_activation", true, |s, _| s.law.tail_activation),
    ("max_control_eff", false, |_, p| p.law.max_control()),
    ("current_from_u_raw", false, |s, _| s.current.current_from_u_raw),
    ("goal_current_raw", false, |s, _| s.current.goal_current_raw),
    ("slew_boost", false, |_, _| 1.0),
    ("max_current_slew_eff_raw_s", false, |_, p| p.deploy.max_current_slew),
    ("psi_hat_norm", true, |s, _| s.law.psi_hat_norm),
];

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Deviation {
    pub max_abs_dev: f64,
    /// 0-based data row of the maximum.
    pub row: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Report {
    pub rows: usize,
    /// (column, deviation) in the order of [`COLUMNS`].
    pub columns: Vec<(&'static str, Deviation)>,
    /// Guard trips seen (the replay clears them and carries on, since the log did).
    pub trips: usize,
    /// The samples the controller produced, one per row.
    pub samples: Vec<Sample>,
}

impl Report {
    pub fn deviation(&self, column: &str) -> Option<Deviation> {
        self.columns.iter().find(|(c, _)| *c == column).map(|(_, d)| *d)
    }
}

/// How the replay takes time stamps from the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum TimeStamps {
    /// The logged t, refined within its print precision (the logs print t to 1 us, which moves
    /// q_ref by up to ~3e-8 rad and psi_dot, a difference over dt = 1/24 s, by ~3e-6): the t in
    /// [t_log - T_PRINT, t_log + T_PRINT] whose reference best matches the logged q_ref and
    /// qd_ref. It cannot move t further than the print rounding, so it cannot hide a wrong
    /// reference. Needs q_ref_rad and qd_ref_rad_s in the log; otherwise the logged t is used.
    #[default]
    Refined,
    /// The logged t as printed.
    Logged,
}

/// Half the print step of the logs' t column (6 decimals), with a little slack.
pub const T_PRINT: f64 = 0.6e-6;

/// Golden-section search of t in [t_log - T_PRINT, t_log + T_PRINT] minimising the squared
/// reference residual; q_ref residuals dominate except near the sine's turning points, where
/// qd_ref carries the information.
fn refine_t(
    reference: &crate::reference::Reference,
    q_c: f64,
    t_log: f64,
    q_ref: f64,
    qd_ref: f64,
) -> f64 {
    let cost = |t: f64| {
        let r = reference.sample(t);
        let (a, b) = (q_c + r.q_ref - q_ref, r.qd_ref - qd_ref);
        a * a + b * b
    };
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut lo, mut hi) = (t_log - T_PRINT, t_log + T_PRINT);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    for _ in 0..40 {
        if f1 < f2 {
            hi = x2;
            x2 = x1;
            f2 = f1;
            x1 = hi - g * (hi - lo);
            f1 = cost(x1);
        } else {
            lo = x1;
            x1 = x2;
            f1 = f2;
            x2 = lo + g * (hi - lo);
            f2 = cost(x2);
        }
    }
    let t = 0.5 * (lo + hi);
    // Keep the printed value when it is as good (e.g. a constant reference).
    if cost(t) < cost(t_log) {
        t
    } else {
        t_log
    }
}

/// Replays `log` through a fresh joint built from `params` with refined time stamps; see
/// [`replay_with`].
pub fn replay(params: &ControllerParams, log: &Log, force: &[String]) -> Result<Report, LogError> {
    replay_with(params, log, force, TimeStamps::Refined)
}

/// Replays `log` through a fresh joint built from `params`. `force` names internals taken from
/// the log (see [`FORCEABLE`]); forced columns are not compared.
pub fn replay_with(
    params: &ControllerParams,
    log: &Log,
    force: &[String],
    stamps: TimeStamps,
) -> Result<Report, LogError> {
    let it = log.index("t")?;
    let iq = log.index("q_meas_rad")?;
    let iqd = log.index("qd_meas_rad_s")?;
    let ii = log.index("present_current_raw").ok();
    let mut forced = [None; FORCEABLE.len()];
    for name in force {
        let k = FORCEABLE
            .iter()
            .position(|f| f == name)
            .ok_or_else(|| LogError::NotForceable(name.clone(), FORCEABLE.join(", ")))?;
        forced[k] = Some(log.index(name)?);
    }
    let is_npid = matches!(params.law, Law::Npid(_));
    let compared: Vec<(usize, usize)> = COLUMNS
        .iter()
        .enumerate()
        .filter(|(_, (name, npid_only, _))| {
            (is_npid || !npid_only) && !force.iter().any(|f| f == name)
        })
        .filter_map(|(k, (name, _, _))| log.index(name).ok().map(|col| (k, col)))
        .collect();
    let a = params.tracking.qd_lpf_alpha;
    let refs = match stamps {
        TimeStamps::Refined => log.index("q_ref_rad").ok().zip(log.index("qd_ref_rad_s").ok()),
        TimeStamps::Logged => None,
    };
    let q_c = match (log.rows.first(), params.centre) {
        (_, crate::controller::Centre::Fixed(c)) => c,
        (Some(r), crate::controller::Centre::Lock) => r[iq],
        (None, _) => 0.0,
    };
    let mut joint = Joint::new(params.clone());
    let mut devs = vec![Deviation { max_abs_dev: 0.0, row: 0 }; compared.len()];
    let mut samples = Vec::with_capacity(log.rows.len());
    let mut trips = 0;
    let mut qd_f_prev = 0.0;
    for (row, r) in log.rows.iter().enumerate() {
        let qd_f = r[iqd];
        let qd_raw = (qd_f - (1.0 - a) * qd_f_prev) / a;
        qd_f_prev = qd_f;
        let t = match refs {
            Some((ir, ird)) if r.iter().all(|v| v.is_finite()) => {
                refine_t(&params.reference, q_c, r[it], r[ir], r[ird])
            }
            _ => r[it],
        };
        let m = Measurement { t, q: r[iq], qd_raw, present_current_raw: ii.map(|i| r[i]) };
        let get = |k: Option<usize>| k.map(|c| r[c]);
        let f = Forcing {
            kappa_delta: get(forced[0]),
            zeta: get(forced[1]),
            psi_hat_norm: get(forced[2]),
            goal_current_raw: get(forced[3]),
        };
        let s = joint.step_forced(&m, &f).map_err(|source| LogError::Step { row, source })?;
        if s.trip.is_some() {
            trips += 1;
            joint.clear_trip();
        }
        for ((k, col), d) in compared.iter().zip(devs.iter_mut()) {
            let dev = ((COLUMNS[*k].2)(&s, params) - r[*col]).abs();
            // NaN compares false: make it the worst deviation instead of hiding it.
            if dev > d.max_abs_dev || dev.is_nan() && !d.max_abs_dev.is_nan() {
                *d = Deviation { max_abs_dev: dev, row };
            }
        }
        samples.push(s);
    }
    Ok(Report {
        rows: log.rows.len(),
        columns: compared.iter().map(|(k, _)| COLUMNS[*k].0).zip(devs).collect(),
        trips,
        samples,
    })
}
