//! `npid-tuner import`: the companion's Stage-A archive (24 hardware trials with their
//! parameters as a params_json cell and the metrics as columns) into the study, as COMPLETE
//! trials with the metrics as user attributes and `source = "hardware"`.

use std::path::Path;

use crate::journal::Journal;
use crate::pyjson::{self, Value};
use crate::runner::FORMAT_VERSION;
use crate::sampler::State;
use crate::study::Study;

/// Archive column -> user attribute (companion metric names, as `npid sim` writes them).
const METRICS: [(&str, &str); 13] = [
    ("samples", "samples"),
    ("duration_s", "duration_s"),
    ("mean_abs_e_deg", "mae_deg"),
    ("rms_e_deg", "rmse_deg"),
    ("p95_abs_e_deg", "p95_deg"),
    ("max_abs_e_deg", "max_deg"),
    ("sat_ratio", "u_sat_ratio"),
    ("zeta_growth", "zeta_growth"),
    ("zeta_end", "zeta_end"),
    ("effort_ratio", "effort_ratio"),
    ("span_ratio", "span_ratio"),
    ("u_activity_ratio", "u_activity_ratio"),
    ("tail_p95_abs_e_deg", "tail_p95_deg"),
];

/// RFC 4180 fields of one line (quotes, doubled quotes inside).
fn csv_fields(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => out.push(std::mem::take(&mut cur)),
            (c, _) => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// One archived trial, checked against the study's space.
#[derive(Debug, Clone)]
pub struct ArchivedTrial {
    pub number: i64,
    pub state: State,
    pub score: f64,
    /// Internal values in the study's space order.
    pub params: Vec<f64>,
    pub metrics: Vec<(String, Value)>,
}

pub fn read_archive(path: &Path, study: &Study) -> Result<Vec<ArchivedTrial>, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut lines = text.lines();
    let header = csv_fields(lines.next().ok_or(format!("{}: empty", path.display()))?);
    let col = |n: &str| {
        header.iter().position(|h| h == n).ok_or(format!("{}: no column {n}", path.display()))
    };
    let (i_num, i_ok, i_score, i_params) =
        (col("trial_number")?, col("ok")?, col("score")?, col("params_json")?);
    let mut out = Vec::new();
    for (li, line) in lines.enumerate() {
        let at = format!("{}: line {}", path.display(), li + 2);
        let f = csv_fields(line);
        if f.len() != header.len() {
            return Err(format!("{at}: {} fields, header has {}", f.len(), header.len()));
        }
        let num =
            |i: usize| f[i].parse::<f64>().map_err(|_| format!("{at}: {:?} is not a number", f[i]));
        let number = num(i_num)? as i64;
        let params_json =
            pyjson::parse(&f[i_params]).map_err(|e| format!("{at}: params_json: {e}"))?;
        let mut params = Vec::new();
        for p in &study.space {
            let v = params_json
                .get(&p.name)
                .ok_or(format!("{at}: trial {number} has no parameter {}", p.name))?;
            let internal = p.dist.to_internal(v).filter(|x| p.dist.contains(*x)).ok_or(format!(
                "{at}: trial {number}: {} = {} is outside the study's space {} (refused; widen \
                     the space or leave the trial out)",
                p.name,
                v.to_json(),
                p.dist.to_json()
            ))?;
            params.push(internal);
        }
        let mut metrics = Vec::new();
        for (c, attr) in METRICS {
            let i = col(c)?;
            let v = num(i)?;
            metrics.push((
                attr.to_string(),
                if attr == "samples" { Value::Int(v as i64) } else { Value::Float(v) },
            ));
        }
        out.push(ArchivedTrial {
            number,
            state: if num(i_ok)? == 1.0 { State::Complete } else { State::Fail },
            score: num(i_score)?,
            params,
            metrics,
        });
    }
    Ok(out)
}

/// Imports the archive; trials already imported into this study (same archive number) are
/// skipped. Returns (imported, skipped).
pub fn import(
    j: &mut Journal,
    study: &Study,
    study_id: i64,
    path: &Path,
) -> Result<(usize, usize), String> {
    // Read and check everything first: a refused value imports nothing.
    let trials = read_archive(path, study)?;
    let w = j.worker_id(0);
    let source = path.file_name().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    let already: Vec<i64> = j
        .study_trials(study_id)
        .iter()
        .filter(|t| t.user_attrs.get("source").and_then(Value::as_str) == Some("hardware"))
        .filter(|t| t.user_attrs.get("archive").and_then(Value::as_str) == Some(source.as_str()))
        .filter_map(|t| t.user_attrs.get("archive_trial").and_then(Value::as_i64))
        .collect();
    let (mut n, mut skipped) = (0, 0);
    for t in trials {
        if already.contains(&t.number) {
            skipped += 1;
            continue;
        }
        let params: Vec<_> = study
            .space
            .iter()
            .zip(&t.params)
            .map(|(p, v)| (p.name.clone(), *v, p.dist.clone()))
            .collect();
        let mut attrs = vec![
            ("source".to_string(), Value::str("hardware")),
            ("archive".to_string(), Value::str(source.clone())),
            ("archive_trial".to_string(), Value::Int(t.number)),
            ("npid_tuner:format".to_string(), Value::Int(FORMAT_VERSION)),
        ];
        attrs.extend(t.metrics);
        let value = (t.state == State::Complete).then_some(t.score);
        j.create_finished_trial(study_id, &w, t.state, value, &params, attrs, vec![])
            .map_err(|e| e.to_string())?;
        n += 1;
    }
    Ok((n, skipped))
}

#[cfg(test)]
mod tests {
    use super::csv_fields;

    #[test]
    fn quoted_fields_keep_their_commas() {
        assert_eq!(
            csv_fields(r#"1,"{""a"": 1, ""b"": 2}",x"#),
            vec!["1", r#"{"a": 1, "b": 2}"#, "x"]
        );
    }
}
