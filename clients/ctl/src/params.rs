//! Parameters by their config names: `key=value` arguments and the tunable values of a
//! controller config, mapped with [`ParamKey::from_key`].

use std::path::Path;

use ipc::{ControlRequest, ParamKey, MAX_PARAMS};

use crate::Failure;

/// Every valid key, comma separated, in id order (for error messages and `--help`).
pub fn valid_keys() -> String {
    ParamKey::ALL.iter().map(|k| k.key()).collect::<Vec<_>>().join(", ")
}

/// Maps a config name to its key; an unknown name is a usage error naming it and listing the
/// valid ones.
pub fn key(name: &str) -> Result<ParamKey, Failure> {
    ParamKey::from_key(name.trim()).ok_or_else(|| {
        Failure::usage(format!(
            "unknown parameter key `{}`; valid keys: {}",
            name.trim(),
            valid_keys()
        ))
    })
}

/// Parses one `key=value`. The value is any f64 text (`nan` and `inf` parse: the daemon refuses
/// them with NotFinite, which is its job, not ours).
pub fn assignment(s: &str) -> Result<(ParamKey, f64), Failure> {
    let Some((k, v)) = s.split_once('=') else {
        return Err(Failure::usage(format!("`{s}` is not key=value (e.g. k_delta=0.15)")));
    };
    let k = key(k)?;
    let v = v.trim();
    let value: f64 =
        v.parse().map_err(|_| Failure::usage(format!("{}: `{v}` is not a number", k.key())))?;
    Ok((k, value))
}

/// Parses every assignment. A key given twice keeps its last value, at its first position.
pub fn assignments<S: AsRef<str>>(items: &[S]) -> Result<Vec<(ParamKey, f64)>, Failure> {
    let mut out = Vec::new();
    for s in items {
        let (k, v) = assignment(s.as_ref())?;
        merge(&mut out, &[(k, v)]);
    }
    Ok(out)
}

/// Adds `more` to `base`, replacing the value of a key already present.
pub fn merge(base: &mut Vec<(ParamKey, f64)>, more: &[(ParamKey, f64)]) {
    for &(k, v) in more {
        match base.iter_mut().find(|(bk, _)| *bk == k) {
            Some(slot) => slot.1 = v,
            None => base.push((k, v)),
        }
    }
}

/// The tunable values of a controller config (the TOML the daemon's joints name as
/// `controller = ...`): the file is loaded and validated with the controller's own checks, and
/// every numeric key of it that is a [`ParamKey`] is returned, in id order.
pub fn from_config(path: &Path) -> Result<Vec<(ParamKey, f64)>, Failure> {
    let cfg = npid::config::Config::load(path)
        .map_err(|e| Failure::usage(format!("controller config: {e}")))?;
    let table: toml::Table = toml::from_str(&cfg.to_toml_string())
        .map_err(|e| Failure::usage(format!("controller config {}: {e}", path.display())))?;
    let mut out = Vec::new();
    for &k in ParamKey::ALL {
        for (section, v) in &table {
            // Keys the companion programs had that the controller ignores are not tunables.
            if section == "companion" {
                continue;
            }
            let value = match v.as_table().and_then(|t| t.get(k.key())) {
                Some(toml::Value::Float(f)) => *f,
                Some(toml::Value::Integer(i)) => *i as f64,
                _ => continue,
            };
            out.push((k, value));
            break;
        }
    }
    Ok(out)
}

/// Puts `params` into `req`; more than [`MAX_PARAMS`] is a usage error.
pub fn fill(req: &mut ControlRequest, params: &[(ParamKey, f64)]) -> Result<(), Failure> {
    if params.len() > MAX_PARAMS {
        return Err(Failure::usage(format!(
            "{} parameters given; one request carries at most {MAX_PARAMS}",
            params.len()
        )));
    }
    for &(k, v) in params {
        req.push_param(k, v)
            .map_err(|_| Failure::usage(format!("too many parameters (at most {MAX_PARAMS})")))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc::ControlKind;

    fn repo(rel: &str) -> std::path::PathBuf {
        Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join(rel)
    }

    #[test]
    fn an_assignment_maps_by_config_name() {
        assert_eq!(assignment("k_delta=0.15").unwrap(), (ParamKey::KDelta, 0.15));
        assert_eq!(assignment(" max_control = -1 ").unwrap(), (ParamKey::MaxControl, -1.0));
        assert_eq!(assignment("q_abs_guard_deg=20").unwrap(), (ParamKey::QAbsGuardDeg, 20.0));
        let (k, v) = assignment("gamma_link=nan").unwrap();
        assert_eq!(k, ParamKey::GammaLink);
        assert!(v.is_nan());
    }

    #[test]
    fn an_unknown_key_is_a_usage_error_naming_it_and_listing_the_valid_ones() {
        let e = assignment("kdelta=0.1").unwrap_err();
        assert_eq!(e.exit, crate::Exit::Usage);
        assert!(e.message.contains("`kdelta`"), "{}", e.message);
        for k in ParamKey::ALL {
            assert!(e.message.contains(k.key()), "{} missing from {}", k.key(), e.message);
        }
    }

    #[test]
    fn malformed_assignments_are_usage_errors() {
        for bad in ["k_delta", "k_delta=", "k_delta=fast", "=1"] {
            assert_eq!(assignment(bad).unwrap_err().exit, crate::Exit::Usage, "{bad}");
        }
    }

    #[test]
    fn a_repeated_key_keeps_the_last_value() {
        let p = assignments(&["k_delta=1", "zeta0=2", "k_delta=3"]).unwrap();
        assert_eq!(p, vec![(ParamKey::KDelta, 3.0), (ParamKey::Zeta0, 2.0)]);
    }

    #[test]
    fn a_controller_config_yields_its_tunable_values() {
        let p = from_config(&repo("config/headline.toml")).unwrap();
        let get = |k: ParamKey| p.iter().find(|(pk, _)| *pk == k).map(|(_, v)| *v);
        assert_eq!(get(ParamKey::KDelta), Some(0.133634547));
        assert_eq!(get(ParamKey::MaxControl), Some(0.0632));
        assert_eq!(get(ParamKey::CommandSign), Some(-1.0));
        assert_eq!(get(ParamKey::QdLpfAlpha), Some(0.1383932134));
        assert_eq!(get(ParamKey::QAbsGuardDeg), Some(35.0));
        assert_eq!(get(ParamKey::TorqueToCurrent), Some(210.0));
        // Every key the headline config has, and each once: all but the PID baselines' gains,
        // which an NPID config does not have.
        let pid_gains = [ParamKey::Kp, ParamKey::Ki, ParamKey::Kd, ParamKey::Kf, ParamKey::Vf];
        assert_eq!(p.len(), ParamKey::ALL.len() - pid_gains.len(), "{p:?}");
        assert!(p.iter().all(|(k, _)| !pid_gains.contains(k)));
        assert!(p.len() <= MAX_PARAMS);
    }

    #[test]
    fn a_bad_config_is_a_usage_error() {
        let e = from_config(&repo("config/does-not-exist.toml")).unwrap_err();
        assert_eq!(e.exit, crate::Exit::Usage);
        let dir = std::env::temp_dir().join(format!("npidctl-unit-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("bad.toml");
        let text = std::fs::read_to_string(repo("config/headline.toml"))
            .unwrap()
            .replace("max_control = 0.0632", "max_control = -1.0");
        std::fs::write(&f, text).unwrap();
        let e = from_config(&f).unwrap_err();
        assert!(e.message.contains("max_control"), "{}", e.message);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn params_fill_a_request() {
        let mut req = ControlRequest::new(ControlKind::SetParams, 1);
        fill(&mut req, &[(ParamKey::KDelta, 0.2), (ParamKey::Zeta0, 0.9)]).unwrap();
        assert_eq!(req.param_count, 2);
        assert_eq!(req.params()[0].key, ParamKey::KDelta as u16);
        assert_eq!(req.params()[1].value, 0.9);
        let many: Vec<_> = (0..MAX_PARAMS + 1).map(|_| (ParamKey::KDelta, 1.0)).collect();
        assert_eq!(
            fill(&mut ControlRequest::new(ControlKind::SetParams, 2), &many).unwrap_err().exit,
            crate::Exit::Usage
        );
    }
}
