//! What a trial produced and how it is scored: the same for every backend (the twin's runs and
//! the live daemon's state stream end up as an [`npid::metrics::RunMetrics`] scored here), so
//! twin and live values are comparable by construction.

use npid::metrics::{Rejection, RunMetrics, ScoreInputs};

use crate::pyjson::Value;
use crate::sampler::State;
use crate::study::Study;

/// What a trial produced.
#[derive(Debug, Clone)]
pub struct Outcome {
    pub state: State,
    /// The value stored (J, or the penalty); None for a FAIL.
    pub value: Option<f64>,
    /// J before any penalty (None when not computed).
    pub j: Option<f64>,
    pub reason: Option<String>,
    pub metrics: Option<RunMetrics>,
    /// Backend-specific user attributes (live: run id, samples received and lost, timings).
    pub attrs: Vec<(String, Value)>,
}

impl Outcome {
    /// A FAIL with its reason and no metrics.
    pub fn fail(reason: String) -> Outcome {
        Outcome {
            state: State::Fail,
            value: None,
            j: None,
            reason: Some(reason),
            metrics: None,
            attrs: Vec::new(),
        }
    }
}

/// Hard filters first (a rejected or tripped run is a FAIL with the reason: Optuna's TPE then
/// ignores it, as it ignores failed trials), then the soft-limit penalty replaces J when a limit
/// is exceeded (the archive's 1e6 + 100 * excess), else J.
pub fn score(study: &Study, metrics: RunMetrics, trip: Option<String>) -> Outcome {
    let inputs = ScoreInputs::from(&metrics);
    let tuner = &study.objective;
    let j = tuner.score_j(&inputs);
    let mut out = Outcome { j: Some(j), reason: None, ..Outcome::fail(String::new()) };
    if let Some(t) = trip {
        out.reason = Some(format!("guard trip: {t}"));
    } else if let Some(r) = tuner.reject(&inputs) {
        out.reason = Some(match r {
            Rejection::TooFewSamples(n) => format!("rejected: {n} samples < 40"),
            Rejection::SpanRatio(x) => format!("rejected: span ratio {x:.4} outside [0.12, 1.40]"),
            Rejection::MaxError(x) => format!("rejected: max |e| {x:.3} deg > 25"),
            Rejection::P95(x) => format!("rejected: P95 |e| {x:.3} deg > 12"),
        });
    } else if !j.is_finite() {
        out.reason = Some(format!("J is not finite ({j})"));
    } else if let Some(pen) = tuner.penalty(&inputs) {
        out.state = State::Complete;
        out.value = Some(pen);
        out.reason = Some(format!(
            "penalised: soft limit exceeded (zeta_growth {:.4} > {}{})",
            inputs.zeta_growth,
            tuner.zeta_growth_max,
            inputs.tail_p95_deg.map_or(String::new(), |t| format!(
                ", tail P95 {t:.3} vs {}",
                tuner.tail_p95_max_deg
            ))
        ));
    } else {
        out.state = State::Complete;
        out.value = Some(j);
    }
    out.metrics = Some(metrics);
    out
}

/// The metrics stored as user attributes (companion names), one attribute each.
pub fn metric_attrs(m: &RunMetrics) -> Vec<(String, Value)> {
    let mut v = vec![
        ("samples".to_string(), Value::Int(m.samples as i64)),
        ("mae_deg".into(), Value::Float(m.errors.mae_deg)),
        ("rmse_deg".into(), Value::Float(m.errors.rmse_deg)),
        ("p95_deg".into(), Value::Float(m.errors.p95_deg)),
        ("max_deg".into(), Value::Float(m.errors.max_deg)),
        ("u_sat_ratio".into(), Value::Float(m.u_sat_ratio)),
        ("zeta_growth".into(), Value::Float(m.zeta_growth)),
        ("zeta_end".into(), Value::Float(m.zeta_end)),
        ("effort_ratio".into(), Value::Float(m.effort_ratio)),
        ("span_ratio".into(), Value::Float(m.span_ratio)),
        ("u_activity_ratio".into(), Value::Float(m.u_activity_ratio)),
    ];
    if let Some(a) = m.amplitude_ratio {
        v.push(("amplitude_ratio".into(), Value::Float(a)));
    }
    if let Some(p) = m.phase_lag_deg {
        v.push(("phase_lag_deg".into(), Value::Float(p)));
    }
    v
}
