//! A campaign: workers (threads) that each create a trial in the journal, sample it from the
//! study's trials as stored (so other processes' trials count too), write its parameters at
//! once (other workers' constant liar sees them), run it on the backend (the twin, or one live
//! joint: then one worker, on this thread) and store the result.

use std::io::Write as _;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use std::collections::BTreeMap;

use crate::journal::{Journal, StorageError, Trial};
use crate::live::{Evaluation, Live, LiveError, LiveTarget};
use crate::outcome::metric_attrs;
use crate::outcome::Outcome;
use crate::pyjson::Value;
use crate::sampler::{trial_rng, Observed, State};
use crate::space::Distribution;
use crate::study::Study;
use crate::twin::Twin;

/// The study's format version, stored as a study user attribute.
pub const FORMAT_VERSION: i64 = 1;
/// System attribute holding "host:pid" of the process that runs a trial (to recover trials a
/// dead process left RUNNING).
pub const OWNER_ATTR: &str = "npid_tuner:owner";

/// Where trials run.
#[derive(Debug, Clone)]
pub enum BackendChoice {
    /// In-process virtual-time twin (`--backend twin`).
    Twin,
    /// A running npidd (`--backend live --ipc-prefix NAME [--joint J]`).
    Live(LiveTarget),
}

impl BackendChoice {
    /// The trials' `source` user attribute.
    pub fn source(&self) -> &'static str {
        match self {
            BackendChoice::Twin => "twin",
            BackendChoice::Live(_) => "live",
        }
    }
}

/// Why a campaign (run or confirm) stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("{0}")]
    Other(String),
    #[error(transparent)]
    Live(#[from] LiveError),
}

impl From<String> for RunError {
    fn from(s: String) -> Self {
        RunError::Other(s)
    }
}

impl From<&str> for RunError {
    fn from(s: &str) -> Self {
        RunError::Other(s.to_string())
    }
}

impl From<StorageError> for RunError {
    fn from(e: StorageError) -> Self {
        RunError::Other(e.to_string())
    }
}

impl RunError {
    /// 2 for usage, study and storage errors; the live backend's codes otherwise
    /// ([`LiveError::exit_code`]).
    pub fn exit_code(&self) -> i32 {
        match self {
            RunError::Other(_) => 2,
            RunError::Live(e) => e.exit_code(),
        }
    }
}

/// The user attributes stored with a finished trial (both backends, and `confirm`).
pub fn trial_attrs(source: &str, out: &Outcome) -> Vec<(String, Value)> {
    let mut attrs = vec![
        ("source".to_string(), Value::str(source)),
        ("npid_tuner:format".to_string(), Value::Int(FORMAT_VERSION)),
    ];
    if let Some(jv) = out.j {
        attrs.push(("J".into(), Value::Float(jv)));
    }
    if let Some(r) = &out.reason {
        attrs.push(("reason".into(), Value::str(r.clone())));
    }
    if let Some(m) = &out.metrics {
        attrs.extend(metric_attrs(m));
    }
    attrs.extend(out.attrs.iter().cloned());
    attrs
}

/// A stored trial's internal values in the study's space order; an error names a parameter
/// that is missing or outside the study's space.
pub fn trial_internal(study: &Study, t: &Trial) -> Result<Vec<f64>, String> {
    study
        .space
        .iter()
        .map(|p| {
            t.params.get(&p.name).map(|(v, _)| *v).filter(|v| p.dist.contains(*v)).ok_or(format!(
                "trial {}: {} missing or outside the study's space",
                t.number, p.name
            ))
        })
        .collect()
}

pub struct RunOptions {
    pub backend: BackendChoice,
    pub workers: usize,
    /// More finished trials from this invocation (Optuna's n_trials).
    pub trials: usize,
    /// Cap on the study's finished trials (Optuna's MaxTrialsCallback).
    pub max_trials: Option<usize>,
    pub seed: u64,
    pub study_name: String,
    pub quiet: bool,
    /// Optuna's Redis key prefix (redis:// storage only).
    pub redis_prefix: String,
}

#[derive(Debug, Default, Clone)]
pub struct Summary {
    pub finished: usize,
    pub complete: usize,
    pub failed: usize,
    pub wall_s: f64,
    pub sample_s: f64,
    pub best: Option<(u64, f64)>,
}

/// Optuna's TPESampler stores a RUNNING trial's jointly sampled parameters (external values, as
/// JSON split into chunks) under these system attributes before the objective suggests them.
const RELATIVE_PARAMS_KEY: &str = "tpe:relative_params";

/// The sampler's view of stored trials. For a RUNNING trial, parameters a Python TPE worker has
/// sampled but not yet suggested count too (what Optuna's constant liar does), converted with
/// the study's distributions.
pub fn observed(trials: &[&Trial], space: &[(String, Distribution)]) -> Vec<Observed> {
    trials
        .iter()
        .map(|t| {
            let mut params: BTreeMap<String, f64> = BTreeMap::new();
            if t.state == State::Running {
                let mut chunks = String::new();
                let mut i = 0;
                while let Some(c) = t
                    .system_attrs
                    .get(&format!("{RELATIVE_PARAMS_KEY}:{i}"))
                    .and_then(Value::as_str)
                {
                    chunks.push_str(c);
                    i += 1;
                }
                // A malformed value is ignored, as Optuna ignores it.
                if let Ok(Value::Object(kv)) = crate::pyjson::parse(&chunks) {
                    for (name, ext) in kv {
                        if let Some((_, d)) = space.iter().find(|(n, _)| *n == name) {
                            if let Some(x) = d.to_internal(&ext) {
                                params.insert(name, x);
                            }
                        }
                    }
                }
            }
            params.extend(t.params.iter().map(|(k, (v, _))| (k.clone(), *v)));
            Observed {
                number: t.number,
                state: t.state,
                value: if t.state == State::Complete { t.value() } else { None },
                params,
            }
        })
        .collect()
}

pub fn best(trials: &[&Trial]) -> Option<(u64, f64)> {
    trials
        .iter()
        .filter(|t| t.state == State::Complete)
        .filter_map(|t| t.value().map(|v| (t.number, v)))
        .filter(|(_, v)| !v.is_nan())
        .min_by(|a, b| a.1.total_cmp(&b.1))
}

pub fn host_pid() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length; gethostname NUL-terminates within it.
    let host = if unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0 {
        let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
        String::from_utf8_lossy(&buf[..end]).to_string()
    } else {
        "unknown".into()
    };
    format!("{host}:{}", std::process::id())
}

fn pid_alive(pid: i32) -> bool {
    // SAFETY: kill with signal 0 only checks for existence.
    unsafe { libc::kill(pid, 0) == 0 || *libc::__errno_location() == libc::EPERM }
}

/// Opens (or creates) the study in the journal and marks FAIL the trials that a dead tuner
/// process on this host left RUNNING (resume). Returns the study id.
pub fn open_study(j: &mut Journal, study: &Study, name: &str) -> Result<i64, StorageError> {
    let w = j.worker_id(0);
    let existed = j.study_by_name(name).is_some();
    if let Some(st) = j.study_by_name(name) {
        // J is minimised: continuing a study created to maximise would rank trials backwards.
        if st.directions != [crate::journal::MINIMIZE] {
            return Err(StorageError::Other(format!(
                "study {name:?} in {} has directions {:?} (Optuna: 1 = minimize, 2 = maximize);                  npid-tuner only continues single-objective minimisation studies",
                j.describe(),
                st.directions
            )));
        }
    }
    let id = j.create_study(name, &w)?;
    // Optuna (and our replay) drop a parameter record whose distribution is incompatible with
    // the study's first use of that name: refuse up front rather than store trials without
    // their parameters.
    for p in &study.space {
        let first =
            j.study_trials(id).iter().find_map(|t| t.params.get(&p.name).map(|x| x.1.clone()));
        if let Some(prev) = first {
            if !crate::journal::compatible(&prev, &p.dist) {
                return Err(StorageError::Other(format!(
                    "study {name:?}: parameter {} is stored as {} but the study file has {};                      Optuna would refuse the new records",
                    p.name,
                    prev.to_json(),
                    p.dist.to_json()
                )));
            }
        }
    }
    if !existed {
        j.set_study_user_attr(id, &w, "npid_tuner:format", Value::Int(FORMAT_VERSION))?;
        j.set_study_user_attr(id, &w, "npid_tuner:study_file", Value::str(study.file.clone()))?;
    }
    let me = host_pid();
    let host = me.split(':').next().unwrap_or("").to_string();
    let stale: Vec<usize> = j
        .study_trials(id)
        .iter()
        .filter(|t| t.state == State::Running)
        .filter_map(|t| {
            let owner = t.system_attrs.get(OWNER_ATTR)?.as_str()?.to_string();
            let (h, pid) = owner.rsplit_once(':')?;
            let pid: i32 = pid.parse().ok()?;
            (h == host && owner != me && !pid_alive(pid)).then_some(t.id)
        })
        .collect();
    for tid in stale {
        j.finish(
            tid,
            &w,
            vec![("fail_reason".into(), Value::str("interrupted: its npid-tuner process is gone"))],
            vec![],
            State::Fail,
            None,
        )?;
    }
    Ok(id)
}

/// Runs the campaign; returns when `trials` more trials finished or the cap is reached.
pub fn run(study: &Study, storage: &str, opt: &RunOptions) -> Result<Summary, RunError> {
    // Attach first: a daemon that is absent, tripped or cannot take the study's parameters
    // stops the campaign before anything is written.
    let mut live = match &opt.backend {
        BackendChoice::Twin => None,
        BackendChoice::Live(t) => {
            if opt.workers != 1 {
                return Err(format!(
                    "--workers {}: the live backend runs one trial at a time on one joint",
                    opt.workers
                )
                .into());
            }
            Some(Live::attach(t, study)?)
        }
    };
    let mut j = Journal::open_prefixed(storage, &opt.redis_prefix)?;
    let study_id = open_study(&mut j, study, &opt.study_name)?;
    let twin = match live {
        None => Some(Twin::new(study)?),
        Some(_) => None,
    };
    let source = opt.backend.source();
    let live_mode = live.is_some();
    let owner = host_pid();
    let journal = Mutex::new(j);
    let started_count = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let complete = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let sample_ns = AtomicUsize::new(0);
    let error: Mutex<Option<RunError>> = Mutex::new(None);
    let t0 = Instant::now();
    let space = study.distributions();
    let last_print = Mutex::new(Instant::now() - Duration::from_secs(10));
    let workers = opt.workers.max(1).min(opt.trials.max(1));

    let worker = |k: usize, eval: &mut dyn FnMut(&[f64]) -> Evaluation| -> Result<(), RunError> {
        let wid = journal.lock().unwrap().worker_id(k);
        loop {
            if stop.load(Ordering::SeqCst) {
                return Ok(());
            }
            // Claim one of this invocation's trials before creating it, so N is exact.
            if started_count.fetch_add(1, Ordering::SeqCst) >= opt.trials {
                return Ok(());
            }
            let (tid, number, params) = {
                let mut j = journal.lock().unwrap();
                j.sync()?;
                if let Some(m) = opt.max_trials {
                    let ts = j.study_trials(study_id);
                    let used = ts
                        .iter()
                        .filter(|t| matches!(t.state, State::Complete | State::Running))
                        .count();
                    if used >= m {
                        stop.store(true, Ordering::SeqCst);
                        return Ok(());
                    }
                }
                let (tid, number) = j
                    .create_trial(
                        study_id,
                        &wid,
                        vec![(OWNER_ATTR.into(), Value::str(owner.clone()))],
                    )
                    .map_err(|e| e.to_string())?;
                let hist = observed(&j.study_trials(study_id), &space);
                let ts = Instant::now();
                let mut rng = trial_rng(opt.seed, number);
                let x = study.sampler.sample(&space, &hist, number, &mut rng);
                sample_ns.fetch_add(ts.elapsed().as_nanos() as usize, Ordering::Relaxed);
                let params: Vec<_> =
                    space.iter().zip(&x).map(|((n, d), v)| (n.clone(), *v, d.clone())).collect();
                j.set_params(tid, &wid, &params).map_err(|e| e.to_string())?;
                (tid, number, x)
            };
            if live_mode && !opt.quiet {
                eprintln!("trial #{number}: running live");
            }
            let Evaluation { outcome: out, abort } = eval(&params);
            let attrs = trial_attrs(source, &out);
            {
                let mut j = journal.lock().unwrap();
                j.finish(tid, &wid, attrs, vec![], out.state, out.value)
                    .map_err(|e| e.to_string())?;
                let n = done.fetch_add(1, Ordering::SeqCst) + 1;
                if out.state == State::Complete {
                    complete.fetch_add(1, Ordering::SeqCst);
                }
                if !opt.quiet {
                    let mut lp = last_print.lock().unwrap();
                    if lp.elapsed() > Duration::from_millis(500) || n == opt.trials {
                        *lp = Instant::now();
                        let el = t0.elapsed().as_secs_f64();
                        let rate = n as f64 / el.max(1e-9);
                        let eta = (opt.trials - n) as f64 / rate.max(1e-9);
                        let b = best(&j.study_trials(study_id));
                        eprintln!(
                            "trial {n} of {} (study #{number}, {}){}  {:.1} trials/s  ETA {:.0} s",
                            opt.trials,
                            crate::journal::state_name(out.state),
                            b.map_or(String::new(), |(bn, bv)| format!("  best J {bv:.4} (#{bn})")),
                            rate,
                            eta
                        );
                        let _ = std::io::stderr().flush();
                    }
                }
                let _ = tid;
            }
            if let Some(e) = abort {
                stop.store(true, Ordering::SeqCst);
                return Err(e.into());
            }
        }
    };

    if let Some(l) = live.as_mut() {
        // iceoryx2 ports are not Send: the one live worker runs on this thread.
        if let Err(e) = worker(0, &mut |x: &[f64]| l.evaluate(study, x)) {
            error.lock().unwrap().get_or_insert(e);
        }
    } else if let Some(twin) = &twin {
        std::thread::scope(|s| {
            let handles: Vec<_> = (0..workers)
                .map(|k| {
                    let w = &worker;
                    let stop = &stop;
                    let error = &error;
                    s.spawn(move || {
                        let mut eval = |x: &[f64]| Evaluation {
                            outcome: twin.evaluate(study, x),
                            abort: None,
                        };
                        if let Err(e) = w(k, &mut eval) {
                            stop.store(true, Ordering::SeqCst);
                            error.lock().unwrap().get_or_insert(e);
                        }
                    })
                })
                .collect();
            for h in handles {
                let _ = h.join();
            }
        });
    }
    if let Some(e) = error.into_inner().unwrap() {
        return Err(e);
    }
    let j = journal.into_inner().unwrap();
    let n = done.load(Ordering::SeqCst);
    Ok(Summary {
        finished: n,
        complete: complete.load(Ordering::SeqCst),
        failed: n - complete.load(Ordering::SeqCst),
        wall_s: t0.elapsed().as_secs_f64(),
        sample_s: sample_ns.load(Ordering::Relaxed) as f64 * 1e-9,
        best: best(&j.study_trials(study_id)),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pyjson::Map;

    fn running(system_attrs: Map) -> Trial {
        Trial {
            id: 0,
            study_id: 0,
            number: 3,
            state: State::Running,
            params: BTreeMap::new(),
            values: None,
            user_attrs: Map::new(),
            system_attrs,
            datetime_start: None,
            datetime_complete: None,
        }
    }

    #[test]
    fn running_python_trials_count_with_their_relative_params() {
        let space = vec![
            ("x".to_string(), Distribution::Float { low: 0.0, high: 1.0, log: false, step: None }),
            ("n".to_string(), Distribution::Int { low: 1, high: 9, log: false, step: 1 }),
        ];
        // Split into chunks as Optuna does for long values.
        let mut attrs = Map::new();
        attrs.insert(format!("{RELATIVE_PARAMS_KEY}:0"), Value::str(r#"{"x": 0.2"#));
        attrs.insert(format!("{RELATIVE_PARAMS_KEY}:1"), Value::str(r#"5, "n": 4, "other": 1}"#));
        let t = running(attrs);
        let o = observed(&[&t], &space);
        assert_eq!(o[0].params.get("x"), Some(&0.25));
        assert_eq!(o[0].params.get("n"), Some(&4.0));
        assert_eq!(o[0].params.len(), 2, "parameters outside our space are left out");
        // Garbage is ignored, not an error.
        let mut bad = Map::new();
        bad.insert(format!("{RELATIVE_PARAMS_KEY}:0"), Value::str("{\"x\": "));
        assert!(observed(&[&running(bad)], &space)[0].params.is_empty());
    }
}
