//! The study file (TOML): what to tune, how a trial runs, how it is scored. Unknown keys are
//! refused; every error names the file and the key.
//!
//! ```toml
//! name = "stage-a"                      # optional; default: the file stem
//! base = "../trials/plus-optuna-20260409-t00.toml"   # controller config, relative to this file
//! seed = 1                              # sampler seed (--seed overrides)
//! [sampler]   kind = "tpe" | "random", n_startup_trials, n_ei_candidates, multivariate, constant_liar
//! [budget]    trials = 79               # default for --trials
//! [protocol]  duration = 60.0, plant_seed = 1, initial_deg, plant = "path", cooldown = 5.0,
//!             [protocol.reference]
//! [objective] r_u_min, zeta_abs_max, zeta_growth_max, tail_p95_max_deg (npid::metrics::Tuner)
//! [space.NAME] type = "float" | "int" | "categorical", low, high, log, step, choices, key, inferred
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use npid::config::Config;
use npid::metrics::Tuner;
use serde::Deserialize;

use crate::pyjson::Value;
use crate::sampler::{Sampler, TpeSettings};
use crate::space::{Distribution, SpaceError};

#[derive(Debug, thiserror::Error)]
pub enum StudyError {
    #[error("{file}: cannot read: {message}")]
    Io { file: String, message: String },
    #[error("{file}: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: space.{source}")]
    Space { file: String, source: SpaceError },
    #[error("{file}: {key}: {message}")]
    Key { file: String, key: String, message: String },
    #[error("{file}: base config: {source}")]
    Base { file: String, source: npid::config::ConfigError },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawStudy {
    name: Option<String>,
    description: Option<String>,
    base: PathBuf,
    #[serde(default = "one")]
    seed: u64,
    #[serde(default)]
    sampler: RawSampler,
    #[serde(default)]
    budget: RawBudget,
    #[serde(default)]
    protocol: RawProtocol,
    #[serde(default)]
    objective: RawObjective,
    #[serde(default)]
    space: BTreeMap<String, RawParam>,
}

fn one() -> u64 {
    1
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawSampler {
    kind: Option<String>,
    n_startup_trials: Option<usize>,
    n_ei_candidates: Option<usize>,
    multivariate: Option<bool>,
    constant_liar: Option<bool>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawBudget {
    trials: Option<usize>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    duration: Option<f64>,
    plant_seed: Option<u64>,
    initial_deg: Option<f64>,
    plant: Option<PathBuf>,
    cooldown: Option<f64>,
    reference: Option<toml::Table>,
}

#[derive(Debug, Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct RawObjective {
    r_u_min: Option<f64>,
    zeta_abs_max: Option<f64>,
    zeta_growth_max: Option<f64>,
    tail_p95_max_deg: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawParam {
    #[serde(rename = "type")]
    kind: String,
    low: Option<toml::Value>,
    high: Option<toml::Value>,
    #[serde(default)]
    log: bool,
    step: Option<toml::Value>,
    choices: Option<Vec<toml::Value>>,
    /// Dotted key in the controller config; default: the unique section holding NAME.
    key: Option<String>,
    /// Documentation: the bounds are inferred (the paper does not publish the space).
    #[serde(default)]
    inferred: bool,
    note: Option<String>,
}

/// One tuned parameter: its Optuna name, distribution and place in the controller config.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub name: String,
    pub dist: Distribution,
    /// (section, key) in the controller config.
    pub key: (String, String),
    pub inferred: bool,
}

/// Default live cool-down between runs (s).
pub const DEFAULT_COOLDOWN_S: f64 = 5.0;

#[derive(Debug, Clone, PartialEq)]
pub struct Protocol {
    pub duration: f64,
    pub plant_seed: u64,
    pub initial_deg: f64,
    pub plant: Option<PathBuf>,
    /// Live backend: pause (s) after each run before the next StartRun, so the joint (motor
    /// temperature, the mechanism) settles; the twin ignores it.
    pub cooldown: f64,
}

#[derive(Debug, Clone)]
pub struct Study {
    pub file: String,
    pub name: String,
    pub description: Option<String>,
    pub base_path: PathBuf,
    /// The base controller config with the protocol's run and reference overrides applied.
    pub base: Config,
    pub seed: u64,
    pub sampler: Sampler,
    pub trials: Option<usize>,
    pub protocol: Protocol,
    pub objective: Tuner,
    pub space: Vec<Param>,
}

fn num(v: &toml::Value) -> Option<f64> {
    match v {
        toml::Value::Integer(i) => Some(*i as f64),
        toml::Value::Float(f) => Some(*f),
        _ => None,
    }
}

fn int(v: &toml::Value) -> Option<i64> {
    match v {
        toml::Value::Integer(i) => Some(*i),
        _ => None,
    }
}

pub fn toml_to_value(v: &toml::Value) -> Option<Value> {
    Some(match v {
        toml::Value::String(s) => Value::Str(s.clone()),
        toml::Value::Integer(i) => Value::Int(*i),
        toml::Value::Float(f) => Value::Float(*f),
        toml::Value::Boolean(b) => Value::Bool(*b),
        _ => return None,
    })
}

fn value_to_toml(v: &Value) -> Option<toml::Value> {
    Some(match v {
        Value::Str(s) => toml::Value::String(s.clone()),
        Value::Int(i) => toml::Value::Integer(*i),
        Value::Float(f) => toml::Value::Float(*f),
        Value::Bool(b) => toml::Value::Boolean(*b),
        _ => return None,
    })
}

impl Study {
    pub fn load(path: &Path) -> Result<Study, StudyError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| StudyError::Io { file: file.clone(), message: e.to_string() })?;
        let stem = path.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
        Study::from_toml_str(&text, &file, path.parent().unwrap_or(Path::new(".")), &stem)
    }

    pub fn from_toml_str(
        text: &str,
        file: &str,
        dir: &Path,
        stem: &str,
    ) -> Result<Study, StudyError> {
        let f = || file.to_string();
        let key_err =
            |key: &str, message: String| StudyError::Key { file: f(), key: key.into(), message };
        let raw: RawStudy = toml::from_str(text)
            .map_err(|e| StudyError::Parse { file: f(), message: e.to_string() })?;
        if raw.space.is_empty() {
            return Err(key_err(
                "space",
                "the search space is empty: add at least one [space.NAME]".into(),
            ));
        }
        let base_path = dir.join(&raw.base);
        let mut base_table: toml::Table = {
            let t = std::fs::read_to_string(&base_path).map_err(|e| StudyError::Io {
                file: base_path.display().to_string(),
                message: e.to_string(),
            })?;
            // Validate it as a controller config first, so its own errors name its file.
            Config::from_toml_str(&t, &base_path.display().to_string())
                .map_err(|source| StudyError::Base { file: f(), source })?;
            toml::from_str(&t)
                .map_err(|e| StudyError::Parse { file: f(), message: e.to_string() })?
        };
        let p = &raw.protocol;
        if let Some(d) = p.duration {
            section(&mut base_table, "run").insert("duration".into(), toml::Value::Float(d));
        }
        if let Some(r) = &p.reference {
            let sec = section(&mut base_table, "reference");
            for (k, v) in r {
                sec.insert(k.clone(), v.clone());
            }
        }
        let base: Config = Config::deserialize(toml::Value::Table(base_table.clone()))
            .map_err(|e| key_err("protocol", e.to_string()))?;
        base.validate(file).map_err(|source| StudyError::Base { file: f(), source })?;

        let mut space = Vec::new();
        for (name, rp) in &raw.space {
            let k = format!("space.{name}");
            let need = |v: &Option<toml::Value>, what: &str| {
                v.clone().ok_or_else(|| {
                    key_err(&format!("{k}.{what}"), format!("required for type = {:?}", rp.kind))
                })
            };
            let dist = match rp.kind.as_str() {
                "float" => {
                    let g = |v: toml::Value, w: &str| {
                        num(&v)
                            .ok_or_else(|| key_err(&format!("{k}.{w}"), "must be a number".into()))
                    };
                    let step = match &rp.step {
                        Some(s) => Some(g(s.clone(), "step")?),
                        None => None,
                    };
                    Distribution::Float {
                        low: g(need(&rp.low, "low")?, "low")?,
                        high: g(need(&rp.high, "high")?, "high")?,
                        log: rp.log,
                        step,
                    }
                }
                "int" => {
                    let g = |v: toml::Value, w: &str| {
                        int(&v).ok_or_else(|| {
                            key_err(&format!("{k}.{w}"), "must be an integer".into())
                        })
                    };
                    let step = match &rp.step {
                        Some(s) => g(s.clone(), "step")?,
                        None => 1,
                    };
                    Distribution::Int {
                        low: g(need(&rp.low, "low")?, "low")?,
                        high: g(need(&rp.high, "high")?, "high")?,
                        log: rp.log,
                        step,
                    }
                }
                "categorical" => {
                    if rp.low.is_some() || rp.high.is_some() || rp.step.is_some() || rp.log {
                        return Err(key_err(&k, "a categorical takes only choices".into()));
                    }
                    let choices = rp
                        .choices
                        .as_ref()
                        .ok_or_else(|| {
                            key_err(&format!("{k}.choices"), "required for a categorical".into())
                        })?
                        .iter()
                        .map(|c| {
                            toml_to_value(c).ok_or_else(|| {
                                key_err(
                                    &format!("{k}.choices"),
                                    "choices must be strings, numbers or booleans".into(),
                                )
                            })
                        })
                        .collect::<Result<Vec<_>, _>>()?;
                    Distribution::Categorical { choices }
                }
                other => {
                    return Err(key_err(
                        &format!("{k}.type"),
                        format!("{other:?}: expected float, int or categorical"),
                    ))
                }
            };
            if rp.choices.is_some() && rp.kind != "categorical" {
                return Err(key_err(
                    &format!("{k}.choices"),
                    "only for type = \"categorical\"".into(),
                ));
            }
            dist.validate(name).map_err(|source| StudyError::Space { file: f(), source })?;
            let key = match &rp.key {
                Some(dotted) => match dotted.split_once('.') {
                    Some((s, kk)) if !s.is_empty() && !kk.is_empty() && !kk.contains('.') => {
                        (s.to_string(), kk.to_string())
                    }
                    _ => {
                        return Err(key_err(
                            &format!("{k}.key"),
                            format!("{dotted:?}: expected SECTION.KEY"),
                        ))
                    }
                },
                None => {
                    let holders: Vec<&String> = base_table
                        .iter()
                        .filter(|(_, v)| v.as_table().is_some_and(|t| t.contains_key(name)))
                        .map(|(s, _)| s)
                        .collect();
                    match holders.as_slice() {
                        [s] => ((*s).clone(), name.clone()),
                        [] => {
                            return Err(key_err(&k, format!(
                                "no section of the base config has `{name}`; give key = \"SECTION.KEY\""
                            )))
                        }
                        many => {
                            return Err(key_err(&k, format!(
                                "`{name}` is in several sections ({many:?}); give key = \"SECTION.KEY\""
                            )))
                        }
                    }
                }
            };
            let _ = &rp.note;
            space.push(Param { name: name.clone(), dist, key, inferred: rp.inferred });
        }

        let s = &raw.sampler;
        let sampler = match s.kind.as_deref().unwrap_or("tpe") {
            "tpe" => {
                let d = TpeSettings::default();
                Sampler::Tpe(TpeSettings {
                    n_startup_trials: s.n_startup_trials.unwrap_or(d.n_startup_trials),
                    n_ei_candidates: s.n_ei_candidates.unwrap_or(d.n_ei_candidates),
                    multivariate: s.multivariate.unwrap_or(d.multivariate),
                    constant_liar: s.constant_liar.unwrap_or(d.constant_liar),
                    prior_weight: d.prior_weight,
                })
            }
            "random" => {
                if s.n_startup_trials.is_some()
                    || s.n_ei_candidates.is_some()
                    || s.multivariate.is_some()
                    || s.constant_liar.is_some()
                {
                    return Err(key_err("sampler", "random takes no TPE settings".into()));
                }
                Sampler::Random
            }
            other => {
                return Err(key_err("sampler.kind", format!("{other:?}: expected tpe or random")))
            }
        };
        if let Sampler::Tpe(t) = sampler {
            if t.n_ei_candidates == 0 {
                return Err(key_err("sampler.n_ei_candidates", "must be at least 1".into()));
            }
        }
        let d = Tuner::default();
        let o = &raw.objective;
        let objective = Tuner {
            r_u_min: o.r_u_min.unwrap_or(d.r_u_min),
            zeta_abs_max: o.zeta_abs_max.unwrap_or(d.zeta_abs_max),
            zeta_growth_max: o.zeta_growth_max.unwrap_or(d.zeta_growth_max),
            tail_p95_max_deg: o.tail_p95_max_deg.unwrap_or(d.tail_p95_max_deg),
        };
        for (k, v) in [
            ("objective.r_u_min", objective.r_u_min),
            ("objective.zeta_abs_max", objective.zeta_abs_max),
            ("objective.zeta_growth_max", objective.zeta_growth_max),
            ("objective.tail_p95_max_deg", objective.tail_p95_max_deg),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(key_err(k, format!("{v}: must be finite and >= 0")));
            }
        }
        if raw.budget.trials == Some(0) {
            return Err(key_err("budget.trials", "must be at least 1".into()));
        }
        let protocol = Protocol {
            duration: base.run.duration,
            plant_seed: p.plant_seed.unwrap_or(1),
            // As `npid sim`: 4 deg below the centre, so the pre-centring does some work.
            initial_deg: p.initial_deg.unwrap_or(base.startup.start_center_deg - 4.0),
            plant: p.plant.as_ref().map(|pp| dir.join(pp)),
            cooldown: p.cooldown.unwrap_or(DEFAULT_COOLDOWN_S),
        };
        if !(protocol.cooldown.is_finite() && protocol.cooldown >= 0.0) {
            return Err(key_err(
                "protocol.cooldown",
                format!("{}: must be finite and >= 0 (seconds)", protocol.cooldown),
            ));
        }
        let study = Study {
            file: f(),
            name: raw.name.unwrap_or_else(|| stem.to_string()),
            description: raw.description,
            base_path,
            base,
            seed: raw.seed,
            sampler,
            trials: raw.budget.trials,
            protocol,
            objective,
            space,
        };
        // The base with every parameter at its low end must still be a config: catches a
        // key that does not fit its section (a typo, a float into an integer) before any trial.
        let probe: Vec<f64> = study
            .space
            .iter()
            .map(|p| match p.dist {
                Distribution::Float { low, .. } => low,
                Distribution::Int { low, .. } => low as f64,
                Distribution::Categorical { .. } => 0.0,
            })
            .collect();
        study.config_for(&probe).map_err(|m| key_err("space", m))?;
        Ok(study)
    }

    /// (name, distribution) pairs in space order, for the sampler.
    pub fn distributions(&self) -> Vec<(String, Distribution)> {
        self.space.iter().map(|p| (p.name.clone(), p.dist.clone())).collect()
    }

    /// The controller config of a trial: the base with the internal values set. Errors name the
    /// key and the reason (the config's own range checks apply).
    pub fn config_for(&self, internal: &[f64]) -> Result<Config, String> {
        let mut t: toml::Table =
            toml::from_str(&self.base.to_toml_string()).map_err(|e| e.to_string())?;
        for (p, &v) in self.space.iter().zip(internal) {
            let ext = p.dist.to_external(v);
            let tv = value_to_toml(&ext)
                .ok_or_else(|| format!("{}: value {ext:?} has no TOML form", p.name))?;
            section(&mut t, &p.key.0).insert(p.key.1.clone(), tv);
        }
        let cfg = Config::deserialize(toml::Value::Table(t)).map_err(|e| e.to_string())?;
        cfg.validate(&format!("trial config ({})", self.name)).map_err(|e| e.to_string())?;
        Ok(cfg)
    }
}

fn section<'a>(t: &'a mut toml::Table, name: &str) -> &'a mut toml::Table {
    t.entry(name.to_string())
        .or_insert_with(|| toml::Value::Table(toml::Table::new()))
        .as_table_mut()
        .expect("controller config sections are tables")
}
