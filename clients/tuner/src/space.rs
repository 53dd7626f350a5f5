//! Search-space distributions with Optuna's semantics and JSON form (`distribution_to_json`:
//! `{"name": "FloatDistribution", "attributes": {...}}`), and the internal representation
//! Optuna stores (floats as themselves, ints as floats, categoricals as the choice index).

use crate::pyjson::{self, Value};

#[derive(Debug, Clone, PartialEq)]
pub enum Distribution {
    Float { low: f64, high: f64, log: bool, step: Option<f64> },
    Int { low: i64, high: i64, log: bool, step: i64 },
    Categorical { choices: Vec<Value> },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpaceError {
    #[error("`{key}`: low = {low} > high = {high}")]
    LowAboveHigh { key: String, low: String, high: String },
    #[error("`{key}`: log = true needs low > 0 (low = {low})")]
    LogLow { key: String, low: String },
    #[error("`{key}`: step = {step} must be > 0")]
    Step { key: String, step: String },
    #[error("`{key}`: log and step cannot be combined for a float (as in Optuna)")]
    LogStep { key: String },
    #[error(
        "`{key}`: high - low = {span} is not a multiple of step = {step} (Optuna would lower \
         high silently; fix the bounds)"
    )]
    StepNotMultiple { key: String, span: String, step: String },
    #[error("`{key}`: a categorical needs at least one choice")]
    NoChoices { key: String },
    #[error("`{key}`: bounds must be finite")]
    NotFinite { key: String },
    #[error("distribution JSON {json:?}: {message}")]
    Json { json: String, message: String },
}

impl Distribution {
    /// Checks what Optuna checks, and refuses what Optuna would silently adjust.
    pub fn validate(&self, key: &str) -> Result<(), SpaceError> {
        let k = || key.to_string();
        match *self {
            Distribution::Float { low, high, log, step } => {
                if !low.is_finite() || !high.is_finite() {
                    return Err(SpaceError::NotFinite { key: k() });
                }
                if low > high {
                    return Err(SpaceError::LowAboveHigh {
                        key: k(),
                        low: low.to_string(),
                        high: high.to_string(),
                    });
                }
                if log && low <= 0.0 {
                    return Err(SpaceError::LogLow { key: k(), low: low.to_string() });
                }
                if let Some(s) = step {
                    if log {
                        return Err(SpaceError::LogStep { key: k() });
                    }
                    if !(s > 0.0 && s.is_finite()) {
                        return Err(SpaceError::Step { key: k(), step: s.to_string() });
                    }
                    let n = (high - low) / s;
                    if (n - n.round()).abs() > 1e-9 * n.abs().max(1.0) {
                        return Err(SpaceError::StepNotMultiple {
                            key: k(),
                            span: (high - low).to_string(),
                            step: s.to_string(),
                        });
                    }
                }
                Ok(())
            }
            Distribution::Int { low, high, log, step } => {
                if low > high {
                    return Err(SpaceError::LowAboveHigh {
                        key: k(),
                        low: low.to_string(),
                        high: high.to_string(),
                    });
                }
                if log && low <= 0 {
                    return Err(SpaceError::LogLow { key: k(), low: low.to_string() });
                }
                if step <= 0 {
                    return Err(SpaceError::Step { key: k(), step: step.to_string() });
                }
                if (high - low) % step != 0 {
                    return Err(SpaceError::StepNotMultiple {
                        key: k(),
                        span: (high - low).to_string(),
                        step: step.to_string(),
                    });
                }
                Ok(())
            }
            Distribution::Categorical { ref choices } => {
                if choices.is_empty() {
                    Err(SpaceError::NoChoices { key: k() })
                } else {
                    Ok(())
                }
            }
        }
    }

    /// Optuna's `single()`: a distribution with one possible value is not sampled.
    pub fn single(&self) -> bool {
        match *self {
            Distribution::Float { low, high, step, .. } => {
                low == high || step.is_some_and(|s| high - low < s)
            }
            Distribution::Int { low, high, step, .. } => low == high || high - low < step,
            Distribution::Categorical { ref choices } => choices.len() == 1,
        }
    }

    /// Whether an internal value belongs to the distribution.
    pub fn contains(&self, internal: f64) -> bool {
        match *self {
            Distribution::Float { low, high, step, .. } => {
                if !(low <= internal && internal <= high) {
                    return false;
                }
                match step {
                    None => true,
                    Some(s) => {
                        let k = (internal - low) / s;
                        (k - k.round()).abs() < 1e-8
                    }
                }
            }
            Distribution::Int { low, high, step, .. } => {
                internal.fract() == 0.0
                    && (low as f64) <= internal
                    && internal <= high as f64
                    && (internal as i64 - low) % step == 0
            }
            Distribution::Categorical { ref choices } => {
                internal.fract() == 0.0 && internal >= 0.0 && (internal as usize) < choices.len()
            }
        }
    }

    /// External value (what the objective sees) from the internal float.
    pub fn to_external(&self, internal: f64) -> Value {
        match self {
            Distribution::Float { .. } => Value::Float(internal),
            // Python's int() truncates toward zero.
            Distribution::Int { .. } => Value::Int(internal.trunc() as i64),
            Distribution::Categorical { choices } => {
                choices.get(internal as usize).cloned().unwrap_or(Value::Null)
            }
        }
    }

    /// Internal float from an external value; None if it does not fit the distribution's type.
    pub fn to_internal(&self, external: &Value) -> Option<f64> {
        match self {
            Distribution::Float { .. } => external.as_f64(),
            Distribution::Int { .. } => match external {
                Value::Int(i) => Some(*i as f64),
                // Companion archives store integers as floats (e.g. 11.0).
                Value::Float(f) if f.fract() == 0.0 => Some(*f),
                _ => None,
            },
            Distribution::Categorical { choices } => {
                choices.iter().position(|c| c == external).map(|i| i as f64)
            }
        }
    }

    /// Optuna's `distribution_to_json` (json.dumps with default separators, attributes in the
    /// order of the Python object's __dict__).
    pub fn to_json(&self) -> String {
        let (name, attrs) = match self {
            Distribution::Float { low, high, log, step } => (
                "FloatDistribution",
                Value::object(vec![
                    ("step", step.map_or(Value::Null, Value::Float)),
                    ("low", Value::Float(*low)),
                    ("high", Value::Float(*high)),
                    ("log", Value::Bool(*log)),
                ]),
            ),
            Distribution::Int { low, high, log, step } => (
                "IntDistribution",
                Value::object(vec![
                    ("log", Value::Bool(*log)),
                    ("step", Value::Int(*step)),
                    ("low", Value::Int(*low)),
                    ("high", Value::Int(*high)),
                ]),
            ),
            Distribution::Categorical { choices } => (
                "CategoricalDistribution",
                Value::object(vec![("choices", Value::Array(choices.clone()))]),
            ),
        };
        Value::object(vec![("name", Value::str(name)), ("attributes", attrs)]).to_json_spaced()
    }

    /// Optuna's `json_to_distribution`, including the deprecated classes older journals hold.
    pub fn from_json(json: &str) -> Result<Distribution, SpaceError> {
        let bad = |m: &str| SpaceError::Json { json: json.to_string(), message: m.to_string() };
        let v = pyjson::parse(json).map_err(|e| bad(&e.to_string()))?;
        let name = v.get("name").and_then(Value::as_str).ok_or_else(|| bad("no name"))?;
        let a = v.get("attributes").ok_or_else(|| bad("no attributes"))?;
        let f = |k: &str| a.get(k).and_then(Value::as_f64).ok_or_else(|| bad(&format!("no {k}")));
        let i = |k: &str| {
            a.get(k)
                .and_then(Value::as_f64)
                .map(|x| x as i64)
                .ok_or_else(|| bad(&format!("no {k}")))
        };
        let b = |k: &str| matches!(a.get(k), Some(Value::Bool(true)));
        let d = match name {
            "FloatDistribution" => Distribution::Float {
                low: f("low")?,
                high: f("high")?,
                log: b("log"),
                step: a.get("step").and_then(Value::as_f64),
            },
            "UniformDistribution" => {
                Distribution::Float { low: f("low")?, high: f("high")?, log: false, step: None }
            }
            "LogUniformDistribution" => {
                Distribution::Float { low: f("low")?, high: f("high")?, log: true, step: None }
            }
            "DiscreteUniformDistribution" => Distribution::Float {
                low: f("low")?,
                high: f("high")?,
                log: false,
                step: Some(f("q")?),
            },
            "IntDistribution" => Distribution::Int {
                low: i("low")?,
                high: i("high")?,
                log: b("log"),
                step: a.get("step").and_then(Value::as_f64).map_or(1, |s| s as i64),
            },
            "IntUniformDistribution" => Distribution::Int {
                low: i("low")?,
                high: i("high")?,
                log: false,
                step: a.get("step").and_then(Value::as_f64).map_or(1, |s| s as i64),
            },
            "IntLogUniformDistribution" => Distribution::Int {
                low: i("low")?,
                high: i("high")?,
                log: true,
                step: a.get("step").and_then(Value::as_f64).map_or(1, |s| s as i64),
            },
            "CategoricalDistribution" => match a.get("choices") {
                Some(Value::Array(c)) => Distribution::Categorical { choices: c.clone() },
                _ => return Err(bad("no choices")),
            },
            other => return Err(bad(&format!("unknown distribution {other}"))),
        };
        Ok(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_matches_optuna_and_round_trips() {
        let d = Distribution::Float { low: 0.5, high: 2.0, log: true, step: None };
        assert_eq!(
            d.to_json(),
            r#"{"name": "FloatDistribution", "attributes": {"step": null, "low": 0.5, "high": 2.0, "log": true}}"#
        );
        for d in [
            d,
            Distribution::Int { low: 1, high: 9, log: false, step: 2 },
            Distribution::Categorical { choices: vec![Value::str("a"), Value::Int(3)] },
        ] {
            assert_eq!(Distribution::from_json(&d.to_json()).unwrap(), d);
        }
    }

    #[test]
    fn bad_bounds_are_refused_with_the_key() {
        let e = Distribution::Float { low: 2.0, high: 1.0, log: false, step: None }
            .validate("space.alpha")
            .unwrap_err();
        assert!(e.to_string().contains("space.alpha"), "{e}");
        assert!(matches!(
            Distribution::Float { low: 0.0, high: 1.0, log: true, step: None }.validate("k"),
            Err(SpaceError::LogLow { .. })
        ));
        assert!(matches!(
            Distribution::Int { low: 0, high: 5, log: false, step: 2 }.validate("k"),
            Err(SpaceError::StepNotMultiple { .. })
        ));
        assert!(Distribution::Float { low: 0.0, high: 1.0, log: false, step: Some(0.25) }
            .validate("k")
            .is_ok());
    }
}
