//! The `npid-tuner` command line.

use std::path::{Path, PathBuf};

use clap::{Parser, Subcommand};

use crate::confirm::{self, ConfirmOptions};
use crate::journal::{state_name, Journal, Trial};
use crate::live::LiveTarget;
use crate::outcome::metric_attrs;
use crate::pyjson::Value;
use crate::runner::{self, BackendChoice, RunError, RunOptions};
use crate::sampler::State;
use crate::study::Study;
use crate::twin::Twin;

#[derive(Parser)]
#[command(
    name = "npid-tuner",
    version,
    about = "TPE tuning campaigns on the twin and on a live npidd, stored in Optuna's journal format"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args)]
struct StorageArgs {
    /// Storage URL: journal:PATH (Optuna's JournalFileBackend) or redis://HOST:PORT[/DB]
    /// (Optuna's JournalRedisBackend).
    #[arg(long)]
    storage: String,
    /// Optuna's Redis key prefix (default "", what optuna-dashboard uses).
    #[arg(long, default_value = "")]
    redis_prefix: String,
    /// Study name in the storage; default: the study file's `name` (or its stem).
    #[arg(long)]
    study_name: Option<String>,
}

/// The daemon a live campaign attaches to.
#[derive(clap::Args)]
struct LiveArgs {
    /// npidd's IPC service prefix (as its --ipc-prefix); required with --backend live.
    #[arg(long)]
    ipc_prefix: Option<String>,
    /// The joint's name in the daemon config (default: the only, or first by name, joint).
    #[arg(long)]
    joint: Option<String>,
}

impl LiveArgs {
    fn target(&self, what: &str) -> Result<LiveTarget, String> {
        let prefix = self.ipc_prefix.clone().ok_or_else(|| {
            format!("{what} needs --ipc-prefix NAME (the running npidd's prefix)")
        })?;
        Ok(LiveTarget { prefix, joint: self.joint.clone() })
    }
}

#[derive(Subcommand)]
enum Command {
    /// Run (or continue) a campaign.
    Run {
        study: PathBuf,
        #[command(flatten)]
        s: StorageArgs,
        /// twin (virtual time, in-process) or live (a running npidd: --ipc-prefix, --joint).
        #[arg(long, default_value = "twin")]
        backend: String,
        #[command(flatten)]
        live: LiveArgs,
        /// Parallel workers; default: all cores (twin), 1 (live).
        #[arg(long)]
        workers: Option<usize>,
        /// More finished trials from this invocation (default: the study's budget.trials).
        #[arg(long)]
        trials: Option<usize>,
        /// Cap on the study's total trials (COMPLETE plus RUNNING).
        #[arg(long)]
        max_trials: Option<usize>,
        /// Sampler seed (default: the study's seed).
        #[arg(long)]
        seed: Option<u64>,
        /// No progress lines.
        #[arg(long)]
        quiet: bool,
    },
    /// Twin-first protocol: re-run the top K twin trials of STUDY on a live npidd, store them
    /// as study `<name>-live` and report twin vs live rank agreement (Spearman).
    Confirm {
        study: PathBuf,
        #[command(flatten)]
        s: StorageArgs,
        /// How many of the best COMPLETE twin trials to re-run.
        #[arg(long)]
        top: usize,
        #[command(flatten)]
        live: LiveArgs,
        /// Name of the study holding the live re-runs (default: `<study name>-live`).
        #[arg(long)]
        live_study: Option<String>,
        /// Also write the report as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long)]
        quiet: bool,
    },
    /// The best trial as JSON.
    Best {
        study: Option<PathBuf>,
        #[command(flatten)]
        s: StorageArgs,
    },
    /// Every trial of the study, one line each.
    Show {
        study: Option<PathBuf>,
        #[command(flatten)]
        s: StorageArgs,
    },
    /// The best trial as a controller config (TOML) for `npid sim --config`, npidd and npidctl.
    Export {
        study: PathBuf,
        #[command(flatten)]
        s: StorageArgs,
        #[arg(long)]
        out: PathBuf,
        /// Export this trial number instead of the best.
        #[arg(long)]
        trial: Option<u64>,
    },
    /// One twin trial with the given parameters; prints {params, metrics, J, state, reason}.
    Eval {
        study: PathBuf,
        /// JSON object of parameter values by name, e.g. '{"alpha": 8.0, ...}'.
        #[arg(long)]
        params: String,
    },
    /// Import the companion's Stage-A hardware trials (COMPLETE, source = hardware).
    Import {
        study: PathBuf,
        #[command(flatten)]
        s: StorageArgs,
        /// The archive's trials CSV.
        #[arg(
            long,
            default_value = "../shared/data/companion/data/optuna_trials/nussbaum_plus_optuna_20260409_trials.csv"
        )]
        archive: PathBuf,
    },
    /// For the interop tests: reads {"space": [[name, distribution JSON]], "observations":
    /// [[internal values]], "points": [[...]]} on stdin and prints the Parzen estimator's log
    /// density at each point (compared with Optuna's _ParzenEstimator).
    #[command(hide = true)]
    ParzenLogPdf,
    /// Optimisation history and J against each parameter, as PNG and SVG.
    Plot {
        study: PathBuf,
        #[command(flatten)]
        s: StorageArgs,
        #[arg(long)]
        out: PathBuf,
    },
}

/// Exit codes: 0 done; 2 usage, study or storage error; live backend: 3 a trip aborted the
/// campaign (the joint was made safe by npidd), 4 the daemon is unreachable or misbehaved,
/// 5 interrupted by SIGINT/SIGTERM (the run in progress was stopped).
pub fn main() -> i32 {
    let cli = Cli::parse();
    match dispatch(cli.command) {
        Ok(()) => 0,
        Err(e) => {
            eprintln!("npid-tuner: error: {e}");
            e.exit_code()
        }
    }
}

fn load_study(p: &Path) -> Result<Study, String> {
    Study::load(p).map_err(|e| e.to_string())
}

fn study_name(study: Option<&Study>, s: &StorageArgs) -> Result<String, String> {
    s.study_name
        .clone()
        .or_else(|| study.map(|st| st.name.clone()))
        .ok_or_else(|| "give a STUDY file or --study-name".to_string())
}

fn open_existing(s: &StorageArgs, name: &str) -> Result<(Journal, i64), String> {
    let j = Journal::open_prefixed(&s.storage, &s.redis_prefix).map_err(|e| e.to_string())?;
    let id = j.study_by_name(name).map(|st| st.id).ok_or_else(|| {
        let names: Vec<String> = j.studies().map(|st| st.name.clone()).collect();
        format!("{}: no study named {name:?} (studies: {names:?})", s.storage)
    })?;
    Ok((j, id))
}

fn trial_json(t: &Trial) -> serde_json::Value {
    let params: serde_json::Map<String, serde_json::Value> =
        t.params.iter().map(|(k, (v, d))| (k.clone(), d.to_external(*v).to_serde())).collect();
    let attrs: serde_json::Map<String, serde_json::Value> =
        t.user_attrs.iter().map(|(k, v)| (k.clone(), v.to_serde())).collect();
    serde_json::json!({
        "number": t.number,
        "state": state_name(t.state),
        "value": t.value(),
        "params": params,
        "user_attrs": attrs,
        "datetime_start": t.datetime_start,
        "datetime_complete": t.datetime_complete,
    })
}

fn dispatch(c: Command) -> Result<(), RunError> {
    match c {
        Command::Run { study, s, backend, live, workers, trials, max_trials, seed, quiet } => {
            let backend = match backend.as_str() {
                "twin" => {
                    if live.ipc_prefix.is_some() || live.joint.is_some() {
                        return Err("--ipc-prefix/--joint are for --backend live".into());
                    }
                    BackendChoice::Twin
                }
                "live" => BackendChoice::Live(live.target("--backend live")?),
                other => return Err(format!("--backend {other}: expected twin or live").into()),
            };
            let st = load_study(&study)?;
            let name = study_name(Some(&st), &s)?;
            let workers = workers.unwrap_or_else(|| match backend {
                BackendChoice::Twin => {
                    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
                }
                BackendChoice::Live(_) => 1,
            });
            if workers == 0 {
                return Err("--workers 0: need at least one".into());
            }
            let trials =
                trials.or(st.trials).ok_or("no --trials and no budget.trials in the study")?;
            let opt = RunOptions {
                backend,
                workers,
                trials,
                max_trials,
                seed: seed.unwrap_or(st.seed),
                study_name: name.clone(),
                quiet,
                redis_prefix: s.redis_prefix.clone(),
            };
            let sum = runner::run(&st, &s.storage, &opt)?;
            let rate = sum.finished as f64 / sum.wall_s.max(1e-9);
            println!(
                "study {name} in {}: {} trials finished ({} complete, {} failed) in {:.2} s with {} workers: {:.2} trials/s; {:.3} ms per suggestion",
                s.storage,
                sum.finished,
                sum.complete,
                sum.failed,
                sum.wall_s,
                workers,
                rate,
                if sum.finished > 0 { sum.sample_s * 1e3 / sum.finished as f64 } else { 0.0 }
            );
            match sum.best {
                Some((n, v)) => println!("best: trial {n}, J = {v}"),
                None => println!("best: none (no COMPLETE trial)"),
            }
            Ok(())
        }
        Command::Confirm { study, s, top, live, live_study, json, quiet } => {
            let st = load_study(&study)?;
            let name = study_name(Some(&st), &s)?;
            let opt = ConfirmOptions {
                top,
                study_name: name,
                live_study,
                redis_prefix: s.redis_prefix.clone(),
                target: live.target("confirm")?,
                json_out: json,
                quiet,
            };
            let report = confirm::confirm(&st, &s.storage, &opt)?;
            print!("{}", report.to_text());
            Ok(())
        }
        Command::Best { study, s } => {
            let st = study.as_deref().map(load_study).transpose()?;
            let name = study_name(st.as_ref(), &s)?;
            let (j, id) = open_existing(&s, &name)?;
            let ts = j.study_trials(id);
            let (n, _) = runner::best(&ts).ok_or("no COMPLETE trial yet")?;
            let t = ts.iter().find(|t| t.number == n).expect("best is a trial");
            println!(
                "{}",
                serde_json::to_string_pretty(&trial_json(t)).map_err(|e| e.to_string())?
            );
            Ok(())
        }
        Command::Show { study, s } => {
            let st = study.as_deref().map(load_study).transpose()?;
            let name = study_name(st.as_ref(), &s)?;
            let (j, id) = open_existing(&s, &name)?;
            let ts = j.study_trials(id);
            println!("study {name}: {} trials", ts.len());
            for t in &ts {
                let src = t.user_attrs.get("source").and_then(Value::as_str).unwrap_or("-");
                let params: Vec<String> = t
                    .params
                    .iter()
                    .map(|(k, (v, d))| format!("{k}={}", d.to_external(*v).to_json()))
                    .collect();
                println!(
                    "{:>5} {:<8} {:>14} {:<8} {}",
                    t.number,
                    state_name(t.state),
                    t.value().map_or("-".into(), |v| format!("{v:.6}")),
                    src,
                    params.join(" ")
                );
            }
            if let Some((n, v)) = runner::best(&ts) {
                println!("best: trial {n}, J = {v}");
            }
            Ok(())
        }
        Command::Export { study, s, out, trial } => {
            let st = load_study(&study)?;
            let name = study_name(Some(&st), &s)?;
            let (j, id) = open_existing(&s, &name)?;
            let ts = j.study_trials(id);
            let number = match trial {
                Some(n) => n,
                None => runner::best(&ts).ok_or("no COMPLETE trial yet")?.0,
            };
            let t = ts.iter().find(|t| t.number == number).ok_or(format!("no trial {number}"))?;
            let internal = runner::trial_internal(&st, t)?;
            let cfg = st.config_for(&internal)?;
            let src = t.user_attrs.get("source").and_then(Value::as_str).unwrap_or("unknown");
            let header = format!(
                "# Exported by npid-tuner from study {name:?} in {}: trial {number} ({}, source {src}, value {}).\n# Base: {}; tuned: {}.\n\n",
                s.storage,
                state_name(t.state),
                t.value().map_or("none".into(), |v| v.to_string()),
                st.base_path.display(),
                st.space.iter().map(|p| p.name.as_str()).collect::<Vec<_>>().join(", ")
            );
            std::fs::write(&out, header + &cfg.to_toml_string())
                .map_err(|e| format!("{}: {e}", out.display()))?;
            println!("wrote {}", out.display());
            Ok(())
        }
        Command::Eval { study, params } => {
            let st = load_study(&study)?;
            // Our parser, not serde_json's: it reads every float exactly (a bound given to the
            // last digit must compare equal to the study's bound).
            let v = crate::pyjson::parse(&params).map_err(|e| format!("--params: {e}"))?;
            let Value::Object(obj) = &v else {
                return Err("--params: expected a JSON object".into());
            };
            for (k, _) in obj {
                if !st.space.iter().any(|p| &p.name == k) {
                    return Err(format!("--params: {k:?} is not a parameter of the study").into());
                }
            }
            let internal = st
                .space
                .iter()
                .map(|p| {
                    let ext =
                        v.get(&p.name).ok_or(format!("--params: {} missing", p.name))?.clone();
                    p.dist.to_internal(&ext).filter(|x| p.dist.contains(*x)).ok_or(format!(
                        "--params: {} = {} is outside {}",
                        p.name,
                        ext.to_json(),
                        p.dist.to_json()
                    ))
                })
                .collect::<Result<Vec<f64>, String>>()?;
            let twin = Twin::new(&st)?;
            let out = twin.evaluate(&st, &internal);
            let ps: serde_json::Map<String, serde_json::Value> = st
                .space
                .iter()
                .zip(&internal)
                .map(|(p, v)| (p.name.clone(), p.dist.to_external(*v).to_serde()))
                .collect();
            let metrics = out.metrics.as_ref().map(|m| {
                serde_json::Value::Object(
                    metric_attrs(m).into_iter().map(|(k, v)| (k, v.to_serde())).collect(),
                )
            });
            let j = serde_json::json!({
                "params": ps,
                "metrics": metrics,
                "J": out.value,
                "J_eq21": out.j,
                "state": state_name(out.state),
                "reason": out.reason,
            });
            println!("{}", serde_json::to_string(&j).map_err(|e| e.to_string())?);
            Ok(())
        }
        Command::Import { study, s, archive } => {
            let st = load_study(&study)?;
            let name = study_name(Some(&st), &s)?;
            let mut j =
                Journal::open_prefixed(&s.storage, &s.redis_prefix).map_err(|e| e.to_string())?;
            let id = runner::open_study(&mut j, &st, &name)?;
            let (n, skipped) = crate::archive::import(&mut j, &st, id, &archive)?;
            println!("imported {n} hardware trials into {name} ({skipped} already there)");
            Ok(())
        }
        Command::ParzenLogPdf => {
            use std::io::Read as _;
            let mut text = String::new();
            std::io::stdin().read_to_string(&mut text).map_err(|e| e.to_string())?;
            let v = crate::pyjson::parse(&text).map_err(|e| e.to_string())?;
            let arr = |k: &str| match v.get(k) {
                Some(Value::Array(a)) => Ok(a.clone()),
                _ => Err(format!("no array {k}")),
            };
            let nums = |x: &Value| match x {
                Value::Array(a) => {
                    a.iter().map(|y| y.as_f64().ok_or("not a number".to_string())).collect()
                }
                _ => Err("not an array".to_string()),
            };
            let space = arr("space")?
                .iter()
                .map(|e| match e {
                    Value::Array(p) if p.len() == 2 => Ok((
                        p[0].as_str().ok_or("name")?.to_string(),
                        crate::space::Distribution::from_json(p[1].as_str().ok_or("dist")?)
                            .map_err(|e| e.to_string())?,
                    )),
                    _ => Err("space entries are [name, distribution]".to_string()),
                })
                .collect::<Result<Vec<_>, String>>()?;
            let obs =
                arr("observations")?.iter().map(nums).collect::<Result<Vec<Vec<f64>>, String>>()?;
            let pe = crate::sampler::Parzen::new(&space, &obs, 1.0);
            let out: Vec<Value> = arr("points")?
                .iter()
                .map(|p| nums(p).map(|x| Value::Float(pe.log_pdf(&x))))
                .collect::<Result<_, String>>()?;
            println!("{}", Value::Array(out).to_json());
            Ok(())
        }
        Command::Plot { study, s, out } => {
            let st = load_study(&study)?;
            let name = study_name(Some(&st), &s)?;
            let (j, id) = open_existing(&s, &name)?;
            let ts = j.study_trials(id);
            let files = crate::plot::write_all(&out, &name, &st, &ts)?;
            for f in files {
                println!("wrote {}", f.display());
            }
            let _ = State::Complete;
            Ok(())
        }
    }
}
