//! `npid import FILE [--out FILE]`: a companion parameter set -> our controller TOML.
//!
//! Accepts a best.json (`best_params`, or `best_attrs.params`; integers stored as floats are
//! fine), a JSON object of params (a trials CSV `params_json` cell), or a text/Markdown file with
//! run command lines (`--key-name value ...`; the first command invoking the Nussbaum runner, else
//! the first command). Companion keys with no meaning for this controller go to `[companion]` and
//! are reported on stderr; keys our config needs but the source lacks get a documented default,
//! also reported.

use npid::config::Config;
use serde_json::{Map, Value};
use std::error::Error;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// best.json, params JSON, or a file with a run command line.
    file: PathBuf,
    /// Write the TOML here instead of stdout.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Extra header comment line(s) (provenance), repeatable.
    #[arg(long = "note")]
    note: Vec<String>,
}

/// (section, key, default when the source lacks it). `None`: no default, the key is required.
/// Defaults are what the published runs of the same campaign used where a feature was off.
const KNOWN: &[(&str, &str, Option<Default>)] = &[
    ("run", "rate", None),
    ("run", "duration", None),
    ("reference", "reference_shape", Some(Default::Str("sine"))),
    ("reference", "sine_center_mode", Some(Default::Str("lock"))),
    ("reference", "amplitude_deg", None),
    ("reference", "frequency_hz", None),
    ("reference", "soft_start_sec", Some(Default::Num(0.0))),
    ("reference", "step_start_sec", Some(Default::Skip)),
    ("reference", "step_shape", Some(Default::Skip)),
    ("reference", "step_ramp_sec", Some(Default::Skip)),
    ("reference", "step_segment_sec", Some(Default::Skip)),
    ("reference", "step_delta_deg", Some(Default::Skip)),
    ("reference", "step_sequence_deg", Some(Default::Skip)),
    ("reference", "step_absolute_target_deg", Some(Default::Skip)),
    ("startup", "start_center_deg", Some(Default::Num(140.0))),
    ("startup", "start_center_wait_sec", Some(Default::Num(3.0))),
    ("startup", "start_center_tol_deg", Some(Default::Num(1.0))),
    ("startup", "start_center_hold_sec", Some(Default::Num(0.2))),
    ("startup", "start_center_max_travel_deg", Some(Default::Num(80.0))),
    ("startup", "default_mode", Some(Default::Int(3))),
    ("startup", "restore_mode", Some(Default::Bool(true))),
    ("startup", "no_set_current_mode", Some(Default::Bool(false))),
    ("tracking", "qd_lpf_alpha", None),
    ("tracking", "predict_horizon_sec", None),
    ("tracking", "max_abs_e_dot", None),
    ("tracking", "integral_limit", None),
    ("tracking", "disable_anti_windup", Some(Default::Bool(false))),
    ("npid", "gamma_link", None),
    ("npid", "k_delta", None),
    ("npid", "zeta0", None),
    ("npid", "zeta_leak", None),
    ("npid", "zeta_soft", None),
    // Stage A of the campaign predates the tail and friction terms: absent means off.
    ("npid", "tail_kd", Some(Default::Num(0.0))),
    ("npid", "tail_err_thresh_deg", Some(Default::Num(1.5))),
    ("npid", "tail_err_full_deg", Some(Default::Num(4.0))),
    ("npid", "fric_coulomb", Some(Default::Num(0.0))),
    ("npid", "fric_vel_scale", Some(Default::Num(1.0))),
    ("npid", "alpha", None),
    ("npid", "gamma_adapt", None),
    ("npid", "sigma_mod", None),
    ("npid", "rbf_nodes", None),
    ("npid", "rbf_width", None),
    ("npid", "rbf_center_min", None),
    ("npid", "rbf_center_max", None),
    ("npid", "max_control", None),
    ("npid", "disable_freeze_nn_on_saturation", Some(Default::Bool(false))),
    ("npid", "disable_freeze_zeta_on_saturation", Some(Default::Bool(false))),
    ("deploy", "torque_to_current", None),
    ("deploy", "control_output_scale", Some(Default::Num(1.0))),
    ("deploy", "current_bias_raw", None),
    ("deploy", "command_sign", None),
    ("deploy", "max_current_raw", None),
    ("deploy", "max_current_slew", None),
    ("deploy", "current_limit_raw", Some(Default::Num(0.0))),
    ("guard", "q_abs_guard_deg", Some(Default::Skip)),
];

/// Keys stored as integers in our config (the companion stores them as floats).
const INTEGER_KEYS: &[&str] = &["rbf_nodes", "command_sign", "default_mode"];

/// Companion keys whose non-zero/true value would change the control law in a way this
/// controller does not model; importing such a value is reported loudly.
const BEHAVIOUR_KEYS: &[&str] = &[
    "tail_kp",
    "tail_u_max",
    "tail_max_control_boost",
    "enable_disturbance",
    "reset_zeta_after_motion",
    "reset_zeta_on_segment",
];

#[derive(Clone, Copy)]
enum Default {
    Num(f64),
    Int(i64),
    Bool(bool),
    Str(&'static str),
    /// Optional key: leave it out.
    Skip,
}

pub fn run(a: Args) -> Result<(), Box<dyn Error>> {
    let text = std::fs::read_to_string(&a.file)
        .map_err(|e| format!("{}: cannot read: {e}", a.file.display()))?;
    let src = a.file.display().to_string();
    let (params, what) = source_params(&text).map_err(|e| format!("{src}: {e}"))?;
    let (toml_text, notes) = to_config(&params, &src)?;
    let mut header = format!("# Imported by `npid import` from {src} ({what}).\n");
    for n in &a.note {
        header.push_str(&format!("# {n}\n"));
    }
    header.push_str(
        "# Parameters: companion repository danialza/hardware-aware-nussbaum-pid (commit 1c0dfc3), MIT,\n\
         # Copyright (c) 2026 Danial Zafaranchizadeh Moghaddam, Abolfazl Zaraki.\n",
    );
    for n in &notes {
        header.push_str(&format!("# {n}\n"));
        eprintln!("npid import: {n}");
    }
    let out = format!("{header}\n{toml_text}");
    match a.out {
        Some(p) => {
            std::fs::write(&p, out).map_err(|e| format!("{}: cannot write: {e}", p.display()))?
        }
        None => print!("{out}"),
    }
    Ok(())
}

/// The flat companion params and a description of where they came from.
fn source_params(text: &str) -> Result<(Map<String, Value>, String), String> {
    if let Ok(v) = serde_json::from_str::<Value>(text) {
        let obj = v.as_object().ok_or("JSON is not an object")?;
        if let Some(Value::Object(p)) = obj.get("best_params") {
            return Ok((p.clone(), "best_params".into()));
        }
        if let Some(Value::Object(p)) = obj.get("best_attrs").and_then(|b| b.get("params")) {
            return Ok((p.clone(), "best_attrs.params".into()));
        }
        return Ok((obj.clone(), "params object".into()));
    }
    let commands = commands(text);
    let cmd = commands
        .iter()
        .find(|c| c.contains("nussbaum_pid"))
        .or_else(|| commands.first())
        .ok_or("neither JSON nor a file with a `--key value` command line")?;
    Ok((parse_command(cmd)?, "run command line".into()))
}

/// Command lines in a text or Markdown file: continuation lines joined, lines with `--` kept.
fn commands(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    for line in text.lines() {
        let l = line.trim();
        if l.starts_with("```") {
            continue;
        }
        if let Some(body) = l.strip_suffix('\\') {
            cur.push_str(body);
            cur.push(' ');
            continue;
        }
        cur.push_str(l);
        if cur.contains(" --") {
            out.push(std::mem::take(&mut cur));
        } else {
            cur.clear();
        }
    }
    out
}

/// Shell-like split honouring single and double quotes.
fn shell_words(s: &str) -> Vec<String> {
    let (mut words, mut cur, mut quote, mut any) = (Vec::new(), String::new(), None, false);
    for ch in s.chars() {
        match (quote, ch) {
            (Some(q), c) if c == q => quote = None,
            (Some(_), c) => cur.push(c),
            (None, '"' | '\'') => {
                quote = Some(ch);
                any = true;
            }
            (None, c) if c.is_whitespace() => {
                if any || !cur.is_empty() {
                    words.push(std::mem::take(&mut cur));
                }
                any = false;
            }
            (None, c) => cur.push(c),
        }
    }
    if any || !cur.is_empty() {
        words.push(cur);
    }
    words
}

fn parse_command(cmd: &str) -> Result<Map<String, Value>, String> {
    let words = shell_words(cmd);
    let mut map = Map::new();
    let mut i =
        words.iter().position(|w| w.starts_with("--")).ok_or("no --options in the command")?;
    while i < words.len() {
        let w = &words[i];
        let key =
            w.strip_prefix("--").ok_or_else(|| format!("unexpected word {w:?}"))?.replace('-', "_");
        let next = words.get(i + 1).filter(|n| !n.starts_with("--"));
        match next {
            Some(v) => {
                let value =
                    v.parse::<f64>().map(Value::from).unwrap_or_else(|_| Value::String(v.clone()));
                map.insert(key, value);
                i += 2;
            }
            None => {
                // A bare flag; `--no-x` sets x = false.
                match key.strip_prefix("no_") {
                    Some(k) if k != "set_current_mode" => {
                        map.insert(k.to_string(), Value::Bool(false))
                    }
                    _ => map.insert(key, Value::Bool(true)),
                };
                i += 1;
            }
        }
    }
    Ok(map)
}

fn to_toml(key: &str, v: &Value) -> Result<Option<toml::Value>, String> {
    Ok(Some(match v {
        Value::Null => return Ok(None),
        Value::Bool(b) => toml::Value::Boolean(*b),
        Value::Number(n) => {
            let x = n.as_f64().ok_or_else(|| format!("{key}: not a number"))?;
            if INTEGER_KEYS.contains(&key) {
                if x.fract() != 0.0 {
                    return Err(format!("{key} = {x}: expected an integer"));
                }
                toml::Value::Integer(x as i64)
            } else {
                toml::Value::Float(x)
            }
        }
        Value::String(s) => toml::Value::String(s.clone()),
        other => toml::Value::String(other.to_string()),
    }))
}

/// Builds and validates the config; returns its TOML and the notes to report.
fn to_config(
    params: &Map<String, Value>,
    src: &str,
) -> Result<(String, Vec<String>), Box<dyn Error>> {
    let mut root = toml::Table::new();
    let mut notes = Vec::new();
    for (section, key, default) in KNOWN {
        let value = match params.get(*key) {
            Some(v) => to_toml(key, v)?,
            None => match default {
                None => return Err(format!("{src}: required key `{key}` is missing").into()),
                Some(Default::Skip) => None,
                Some(d) => {
                    let v = match d {
                        Default::Num(x) => toml::Value::Float(*x),
                        Default::Int(x) => toml::Value::Integer(*x),
                        Default::Bool(b) => toml::Value::Boolean(*b),
                        Default::Str(s) => toml::Value::String(s.to_string()),
                        Default::Skip => unreachable!(),
                    };
                    notes.push(format!("`{key}` absent from the source; default {v} used"));
                    Some(v)
                }
            },
        };
        if let Some(v) = value {
            let t = root
                .entry(section.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            t.as_table_mut().expect("section is a table").insert(key.to_string(), v);
        }
    }
    let mut companion = toml::Table::new();
    let mut kept = Vec::new();
    for (k, v) in params {
        if KNOWN.iter().any(|(_, key, _)| key == k) {
            continue;
        }
        let active = match v {
            Value::Bool(b) => *b,
            Value::Number(n) => n.as_f64() != Some(0.0),
            _ => false,
        };
        if BEHAVIOUR_KEYS.contains(&k.as_str()) && active {
            notes.push(format!("WARNING: companion key `{k}` = {v} changes the law and is NOT modelled; kept under [companion]"));
        }
        match to_toml(k, v)? {
            Some(tv) => {
                companion.insert(k.clone(), tv);
                kept.push(k.clone());
            }
            None => kept.push(format!("{k} (null, omitted)")),
        }
    }
    if !kept.is_empty() {
        notes.push(format!(
            "companion keys with no meaning for this controller, kept under [companion]: {}",
            kept.join(", ")
        ));
    }
    if !companion.is_empty() {
        root.insert("companion".into(), toml::Value::Table(companion));
    }
    let text = toml::to_string(&root)?;
    let cfg = Config::from_toml_str(&text, src)?;
    Ok((cfg.to_toml_string(), notes))
}
