//! What a run is: per joint, the controller parameters and the reference, built and validated
//! on the IPC thread (allocation and error text are fine there) and handed to the RT thread as a
//! ready value.

use npid::config::{Config, ReferenceShape as CfgShape};
use npid::ControllerParams;

use ipc::{ControlRequest, ParamKey, ReferenceShape, ReferenceSpec, RefusalReason};

/// A run ready to start.
#[derive(Debug, Clone)]
pub struct RunPlan {
    pub controllers: Vec<ControllerParams>,
    /// The configs the parameters came from (the logger records them).
    pub configs: Vec<Config>,
    pub duration_s: f64,
    /// The reference comes from the setpoint service.
    pub external: bool,
    /// Room for the controllers this plan replaces: the RT thread moves them in, and they are
    /// freed with the plan on the IPC thread (the RT thread neither allocates nor frees).
    pub retired: Vec<npid::Joint>,
}

/// A refusal with its reason and text.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    pub reason: RefusalReason,
    pub detail: String,
}

impl Refusal {
    pub fn new(reason: RefusalReason, detail: impl Into<String>) -> Self {
        Refusal { reason, detail: detail.into() }
    }
}

/// Which section of the controller config holds a tunable key.
fn section_of(cfg: &toml::Table, key: &str) -> Option<String> {
    cfg.iter().find_map(|(name, v)| match v {
        toml::Value::Table(t) if t.contains_key(key) => Some(name.clone()),
        _ => None,
    })
}

/// Applies `(key, value)` pairs to a controller config and re-validates it with the controller's
/// own checks: an out-of-range value is refused with the key and range, never clamped.
pub fn apply_params(
    cfg: &Config,
    params: &[(ParamKey, f64)],
    file: &str,
) -> Result<Config, Refusal> {
    let mut table: toml::Table =
        toml::from_str(&cfg.to_toml_string()).expect("a config round-trips through TOML");
    for &(key, value) in params {
        if !value.is_finite() {
            return Err(Refusal::new(
                RefusalReason::NotFinite,
                format!("{} = {value} is not finite", key.key()),
            ));
        }
        // The PID gains are optional (absent = matched to the NPID): they go to [pid].
        let pid_gain =
            matches!(key, ParamKey::Kp | ParamKey::Ki | ParamKey::Kd | ParamKey::Kf | ParamKey::Vf);
        if pid_gain && !table.contains_key("pid") {
            table.insert("pid".into(), toml::Value::Table(Default::default()));
        }
        let section =
            if pid_gain { Some("pid".to_string()) } else { section_of(&table, key.key()) };
        let Some(section) = section else {
            return Err(Refusal::new(
                RefusalReason::UnknownKey,
                format!("{} is not a key of this controller", key.key()),
            ));
        };
        let t = table.get_mut(&section).and_then(|v| v.as_table_mut()).expect("section exists");
        // Keep integers integers (command_sign, rbf_nodes, ...).
        let v = match t.get(key.key()) {
            Some(toml::Value::Integer(_)) if value.fract() == 0.0 => {
                toml::Value::Integer(value as i64)
            }
            _ => toml::Value::Float(value),
        };
        t.insert(key.key().to_string(), v);
    }
    let text = toml::to_string(&table).expect("serialises");
    Config::from_toml_str(&text, file)
        .map_err(|e| Refusal::new(RefusalReason::OutOfEnvelope, e.to_string()))
}

/// Applies a request's reference spec (NaN fields: as configured) to a config.
pub fn apply_reference(cfg: &Config, spec: &ReferenceSpec, file: &str) -> Result<Config, Refusal> {
    let shape = ReferenceShape::try_from(spec.shape).map_err(|v| {
        Refusal::new(RefusalReason::BadRequest, format!("reference shape {v} is undefined"))
    })?;
    let mut c = cfg.clone();
    let set = |dst: &mut f64, v: f64| {
        if !v.is_nan() {
            *dst = v;
        }
    };
    // duration_s: 0 or NaN = configured, +inf = until stopped (ReferenceSpec's contract).
    if spec.duration_s < 0.0 {
        return Err(Refusal::new(
            RefusalReason::OutOfEnvelope,
            format!("reference duration_s = {} is negative", spec.duration_s),
        ));
    }
    for (name, v) in [
        ("amplitude_deg", spec.amplitude_deg),
        ("frequency_hz", spec.frequency_hz),
        ("soft_start_s", spec.soft_start_s),
        ("step_deg", spec.step_deg),
        ("step_time_s", spec.step_time_s),
        ("center_deg", spec.center_deg),
    ] {
        if v.is_infinite() {
            return Err(Refusal::new(
                RefusalReason::NotFinite,
                format!("reference {name} = {v} is not finite"),
            ));
        }
    }
    match shape {
        ReferenceShape::Config => {}
        ReferenceShape::Sine => c.reference.reference_shape = CfgShape::Sine,
        ReferenceShape::Step => c.reference.reference_shape = CfgShape::Step,
        ReferenceShape::Hold => c.reference.reference_shape = CfgShape::Hold,
        ReferenceShape::External => c.reference.reference_shape = CfgShape::External,
    }
    set(&mut c.reference.amplitude_deg, spec.amplitude_deg);
    set(&mut c.reference.frequency_hz, spec.frequency_hz);
    set(&mut c.reference.soft_start_sec, spec.soft_start_s);
    if spec.duration_s.is_finite() && spec.duration_s > 0.0 {
        c.run.duration = spec.duration_s;
    }
    if !spec.step_deg.is_nan() {
        c.reference.step_delta_deg = Some(spec.step_deg);
        c.reference.step_sequence_deg = None;
    }
    if !spec.step_time_s.is_nan() {
        c.reference.step_start_sec = Some(spec.step_time_s);
    }
    if !spec.center_deg.is_nan() {
        // The pre-centring and the envelope are the daemon config's: a per-run centre would
        // bypass start_center_max_travel_deg. Refused rather than ignored.
        return Err(Refusal::new(RefusalReason::BadRequest, "a per-run centre is not supported: set startup.start_center_deg in the controller config"));
    }
    // The envelope: the commanded motion must fit inside the position guard.
    let reach = c.reference_reach_deg();
    if let Some(guard) = c.guard.q_abs_guard_deg {
        if reach > guard {
            return Err(Refusal::new(RefusalReason::OutOfEnvelope, format!("reference reaches {reach} deg from the centre, beyond q_abs_guard_deg = {guard}")));
        }
    }
    let text = c.to_toml_string();
    Config::from_toml_str(&text, file)
        .map_err(|e| Refusal::new(RefusalReason::OutOfEnvelope, e.to_string()))
}

/// Builds the plan of a StartRun request for every joint.
pub fn plan_for(
    configs: &[Config],
    files: &[String],
    req: &ControlRequest,
) -> Result<RunPlan, Refusal> {
    let mut out = Vec::with_capacity(configs.len());
    for (cfg, file) in configs.iter().zip(files) {
        let params: Vec<(ParamKey, f64)> = req
            .params()
            .iter()
            .map(|p| {
                ParamKey::try_from(p.key).map(|k| (k, p.value)).map_err(|k| {
                    Refusal::new(
                        RefusalReason::UnknownKey,
                        format!("parameter key {k} is undefined"),
                    )
                })
            })
            .collect::<Result<_, _>>()?;
        let c = apply_params(cfg, &params, file)?;
        out.push(apply_reference(&c, &req.reference, file)?);
    }
    // +inf: until stopped (the configs keep their finite duration, which validation requires).
    let duration_s =
        if req.reference.duration_s == f64::INFINITY { f64::INFINITY } else { out[0].run.duration };
    let external = out[0].reference.reference_shape == CfgShape::External;
    let n = out.len();
    Ok(RunPlan {
        controllers: out.iter().map(Config::to_params).collect(),
        configs: out,
        duration_s,
        external,
        retired: Vec::with_capacity(n),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn headline() -> Config {
        Config::load(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/headline.toml")))
            .unwrap()
    }

    #[test]
    fn params_apply_and_are_range_checked() {
        let c = apply_params(&headline(), &[(ParamKey::KDelta, 0.2)], "headline").unwrap();
        assert_eq!(c.npid.k_delta, 0.2);
        let e = apply_params(&headline(), &[(ParamKey::MaxControl, -1.0)], "headline").unwrap_err();
        assert_eq!(e.reason, RefusalReason::OutOfEnvelope);
        assert!(e.detail.contains("max_control"), "{}", e.detail);
        let e =
            apply_params(&headline(), &[(ParamKey::GammaLink, f64::NAN)], "headline").unwrap_err();
        assert_eq!(e.reason, RefusalReason::NotFinite);
    }

    #[test]
    fn pid_gains_are_parameters_too() {
        let pid = Config::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/headline-pid.toml"
        )))
        .unwrap();
        let c = apply_params(&pid, &[(ParamKey::Kp, 0.5), (ParamKey::Kd, 0.01)], "pid").unwrap();
        let g = c.pid.as_ref().expect("a [pid] section");
        assert_eq!((g.kp, g.kd), (Some(0.5), Some(0.01)));
        assert_eq!(g.ki, pid.pid.as_ref().and_then(|p| p.ki), "untouched gains stay as configured");
    }

    #[test]
    fn reference_outside_the_guard_is_refused() {
        let mut spec = ReferenceSpec::default();
        spec.amplitude_deg = 50.0;
        let e = apply_reference(&headline(), &spec, "headline").unwrap_err();
        assert_eq!(e.reason, RefusalReason::OutOfEnvelope);
        spec.amplitude_deg = 5.0;
        spec.duration_s = 2.0;
        let c = apply_reference(&headline(), &spec, "headline").unwrap();
        assert_eq!((c.reference.amplitude_deg, c.run.duration), (5.0, 2.0));
        spec.frequency_hz = f64::INFINITY;
        assert_eq!(
            apply_reference(&headline(), &spec, "headline").unwrap_err().reason,
            RefusalReason::NotFinite
        );
    }

    #[test]
    fn duration_zero_is_configured_and_inf_runs_until_stopped() {
        let configured = headline().run.duration;
        let mut req = ControlRequest::start_run(1, ReferenceSpec::default());
        req.reference.duration_s = 0.0;
        let files = ["headline".to_string()];
        let p = plan_for(&[headline()], &files, &req).unwrap();
        assert_eq!(p.duration_s, configured);
        req.reference.duration_s = f64::INFINITY;
        let p = plan_for(&[headline()], &files, &req).unwrap();
        assert_eq!(p.duration_s, f64::INFINITY);
        req.reference.duration_s = -1.0;
        assert_eq!(
            plan_for(&[headline()], &files, &req).unwrap_err().reason,
            RefusalReason::OutOfEnvelope
        );
    }

    #[test]
    fn only_the_active_shape_counts_for_the_envelope() {
        // A sine config that keeps a 40 deg step size beside a 35 deg guard (the Stage-A
        // archive does) runs its 10 deg sine; the same config as a step is refused.
        let mut c = headline();
        c.reference.step_delta_deg = Some(40.0);
        c.guard.q_abs_guard_deg = Some(35.0);
        let spec = ReferenceSpec::default();
        assert!(apply_reference(&c, &spec, "headline").is_ok());
        let mut step = ReferenceSpec::default();
        step.shape = ReferenceShape::Step as u8;
        assert_eq!(
            apply_reference(&c, &step, "headline").unwrap_err().reason,
            RefusalReason::OutOfEnvelope
        );
    }
}
