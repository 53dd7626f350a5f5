//! Optuna's journal storage: the operation log (`JournalStorage`) and its file backend
//! (`JournalFileBackend` with `JournalFileSymlinkLock`), as Optuna 5.1 writes and reads them.
//!
//! Records are JSON objects, one per line, `{"op_code": N, "worker_id": "...", ...}`; the state
//! is rebuilt by replaying them, with Optuna's rules: trial ids count accepted CREATE_TRIAL
//! records over all studies, a trial's number counts its study's trials, operations on unknown or
//! finished trials are skipped. Another process (Python Optuna or another npid-tuner) may append
//! at any time; every read continues from where the last one stopped.

use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

use rand::RngCore;

use crate::pyjson::{self, Map, Value};
use crate::sampler::State;
use crate::space::Distribution;

pub const CREATE_STUDY: i64 = 0;
pub const DELETE_STUDY: i64 = 1;
pub const SET_STUDY_USER_ATTR: i64 = 2;
pub const SET_STUDY_SYSTEM_ATTR: i64 = 3;
pub const CREATE_TRIAL: i64 = 4;
pub const SET_TRIAL_PARAM: i64 = 5;
pub const SET_TRIAL_STATE_VALUES: i64 = 6;
pub const SET_TRIAL_INTERMEDIATE_VALUE: i64 = 7;
pub const SET_TRIAL_USER_ATTR: i64 = 8;
pub const SET_TRIAL_SYSTEM_ATTR: i64 = 9;
pub const DISCARD_TRIALS: i64 = 10;

/// Optuna's StudyDirection.MINIMIZE.
pub const MINIMIZE: i64 = 1;

/// A lock not touched for this long is broken (Optuna's grace_period default).
pub const LOCK_GRACE: Duration = Duration::from_secs(30);

#[derive(Debug, thiserror::Error)]
pub enum StorageError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: line {line}: not a journal record ({message}); the journal is corrupt")]
    Garbled { path: String, line: usize, message: String },
    #[error("{path}: record {index}: {message}")]
    Record { path: String, index: usize, message: String },
    #[error("storage URL {url:?}: {message}")]
    Url { url: String, message: String },
    #[error("{0}")]
    Other(String),
}

pub fn state_code(s: State) -> i64 {
    match s {
        State::Running => 0,
        State::Complete => 1,
        State::Pruned => 2,
        State::Fail => 3,
        State::Waiting => 4,
    }
}

pub fn state_from_code(c: i64) -> Option<State> {
    Some(match c {
        0 => State::Running,
        1 => State::Complete,
        2 => State::Pruned,
        3 => State::Fail,
        4 => State::Waiting,
        _ => return None,
    })
}

pub fn state_name(s: State) -> &'static str {
    match s {
        State::Running => "RUNNING",
        State::Complete => "COMPLETE",
        State::Pruned => "PRUNED",
        State::Fail => "FAIL",
        State::Waiting => "WAITING",
    }
}

/// Where the records live.
pub trait Backend: Send {
    /// Records from log number `from` on (0-based), as far as they are complete.
    fn read_from(&mut self, from: usize) -> Result<Vec<Value>, StorageError>;
    /// Appends records atomically with respect to other writers.
    fn append(&mut self, records: &[Value]) -> Result<(), StorageError>;
    fn describe(&self) -> String;
}

/// `journal:PATH`.
pub struct FileBackend {
    path: PathBuf,
    lock: PathBuf,
    /// (log number, byte offset) of the first record not yet read.
    resume: (usize, u64),
    grace: Duration,
}

impl FileBackend {
    pub fn open(path: &Path) -> Result<FileBackend, StorageError> {
        // Created if absent, as Optuna does.
        OpenOptions::new().create(true).append(true).open(path).map_err(|e| io(path, e))?;
        let mut lock = path.as_os_str().to_owned();
        lock.push(".lock");
        Ok(FileBackend {
            path: path.to_path_buf(),
            lock: PathBuf::from(lock),
            resume: (0, 0),
            grace: LOCK_GRACE,
        })
    }

    /// A shorter grace period than Optuna's 30 s (tests of the stale-lock rule).
    pub fn with_grace(mut self, grace: Duration) -> FileBackend {
        self.grace = grace;
        self
    }

    fn acquire(&self) -> Result<LockGuard<'_>, StorageError> {
        let mut sleep = Duration::from_millis(1);
        let mut seen_mtime: Option<SystemTime> = None;
        let mut unchanged_since = Instant::now();
        loop {
            match std::os::unix::fs::symlink(&self.path, &self.lock) {
                Ok(()) => return Ok(LockGuard { b: self }),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    // Optuna stats the lock through the link (the journal's mtime): a holder
                    // that is writing keeps it fresh; one that died leaves it still.
                    let Ok(meta) = std::fs::metadata(&self.lock) else {
                        continue; // released between our symlink and stat: retry at once
                    };
                    let mtime = meta.modified().ok();
                    if mtime != seen_mtime {
                        seen_mtime = mtime;
                        unchanged_since = Instant::now();
                    }
                    if unchanged_since.elapsed() > self.grace {
                        eprintln!(
                            "npid-tuner: {} not released for {:.0} s: breaking it",
                            self.lock.display(),
                            self.grace.as_secs_f64()
                        );
                        if release(&self.lock).is_ok() {
                            sleep = Duration::from_millis(1);
                        }
                        continue;
                    }
                    std::thread::sleep(sleep);
                    sleep = (sleep * 2).min(Duration::from_secs(1));
                }
                Err(e) => return Err(io(&self.lock, e)),
            }
        }
    }
}

/// Optuna's release: rename the link to a unique name first, so two processes breaking a stale
/// lock at once cannot remove a lock that a third has just taken, then unlink it.
fn release(lock: &Path) -> std::io::Result<()> {
    let mut tmp = lock.as_os_str().to_owned();
    tmp.push(format!("{}.rename", uuid4()));
    std::fs::rename(lock, &tmp)?;
    std::fs::remove_file(&tmp)
}

struct LockGuard<'a> {
    b: &'a FileBackend,
}

impl Drop for LockGuard<'_> {
    fn drop(&mut self) {
        if let Err(e) = release(&self.b.lock) {
            eprintln!("npid-tuner: releasing {}: {e}", self.b.lock.display());
        }
    }
}

fn io(path: &Path, e: std::io::Error) -> StorageError {
    StorageError::Io { path: path.display().to_string(), message: e.to_string() }
}

impl Backend for FileBackend {
    fn read_from(&mut self, from: usize) -> Result<Vec<Value>, StorageError> {
        let (mut number, mut offset) = if from >= self.resume.0 { self.resume } else { (0, 0) };
        let mut f = File::open(&self.path).map_err(|e| io(&self.path, e))?;
        f.seek(SeekFrom::Start(offset)).map_err(|e| io(&self.path, e))?;
        let mut buf = Vec::new();
        f.read_to_end(&mut buf).map_err(|e| io(&self.path, e))?;
        let mut out = Vec::new();
        let mut pending_error: Option<StorageError> = None;
        let mut pos = 0;
        while pos < buf.len() {
            // Only a later line proves a bad line is not a write in progress (Optuna's rule:
            // a torn or garbled last line is ignored, a garbled earlier one is an error).
            if let Some(e) = pending_error.take() {
                return Err(e);
            }
            let Some(nl) = buf[pos..].iter().position(|&c| c == b'\n') else {
                break; // torn last line: its writer has not finished
            };
            let line = &buf[pos..pos + nl];
            let parsed = std::str::from_utf8(line)
                .map_err(|e| e.to_string())
                .and_then(|s| pyjson::parse(s).map_err(|e| e.to_string()));
            match parsed {
                Ok(v) => {
                    if number >= from {
                        out.push(v);
                    }
                    number += 1;
                    offset += nl as u64 + 1;
                    self.resume = (number, offset);
                }
                Err(message) => {
                    pending_error = Some(StorageError::Garbled {
                        path: self.path.display().to_string(),
                        line: number + 1,
                        message,
                    });
                }
            }
            pos += nl + 1;
        }
        Ok(out)
    }

    fn append(&mut self, records: &[Value]) -> Result<(), StorageError> {
        let mut text = String::new();
        for r in records {
            text.push_str(&r.to_json());
            text.push('\n');
        }
        let _guard = self.acquire()?;
        let mut f =
            OpenOptions::new().append(true).open(&self.path).map_err(|e| io(&self.path, e))?;
        f.write_all(text.as_bytes()).map_err(|e| io(&self.path, e))?;
        f.sync_all().map_err(|e| io(&self.path, e))?;
        Ok(())
    }

    fn describe(&self) -> String {
        format!("journal:{}", self.path.display())
    }
}

/// `journal:PATH` or `redis://HOST:PORT[/DB]` (with Optuna's key prefix `redis_prefix`).
pub fn open_url(url: &str, redis_prefix: &str) -> Result<Box<dyn Backend>, StorageError> {
    let bad = |m: &str| StorageError::Url { url: url.to_string(), message: m.to_string() };
    if let Some(path) = url.strip_prefix("journal:") {
        if path.is_empty() {
            return Err(bad("journal: needs a file path, e.g. journal:runs/stage-a.log"));
        }
        return Ok(Box::new(FileBackend::open(Path::new(path))?));
    }
    if url.starts_with("redis://") {
        return Ok(Box::new(crate::redis::RedisBackend::connect(url, redis_prefix)?));
    }
    if url.starts_with("rediss://") || url.starts_with("unix://") {
        return Err(bad("only plain redis://HOST:PORT[/DB] is supported (no TLS, no socket)"));
    }
    Err(bad("expected journal:PATH or redis://HOST:PORT[/DB]"))
}

#[derive(Debug, Clone)]
pub struct Study {
    pub id: i64,
    pub name: String,
    pub directions: Vec<i64>,
    pub user_attrs: Map,
    pub system_attrs: Map,
    pub trial_ids: Vec<usize>,
}

#[derive(Debug, Clone)]
pub struct Trial {
    pub id: usize,
    pub study_id: i64,
    pub number: u64,
    pub state: State,
    /// name -> (internal value, distribution), in the order they were set.
    pub params: BTreeMap<String, (f64, Distribution)>,
    pub values: Option<Vec<f64>>,
    pub user_attrs: Map,
    pub system_attrs: Map,
    pub datetime_start: Option<String>,
    pub datetime_complete: Option<String>,
}

impl Trial {
    pub fn value(&self) -> Option<f64> {
        self.values.as_ref().and_then(|v| v.first().copied())
    }
}

/// The replayed storage plus its backend.
pub struct Journal {
    backend: Box<dyn Backend>,
    prefix: String,
    read: usize,
    studies: BTreeMap<i64, Study>,
    next_study_id: i64,
    pub trials: Vec<Trial>,
    last_created: HashMap<String, usize>,
}

impl Journal {
    pub fn open(url: &str) -> Result<Journal, StorageError> {
        Journal::open_prefixed(url, "")
    }

    /// As [`Journal::open`], with Optuna's Redis key prefix (ignored for files).
    pub fn open_prefixed(url: &str, redis_prefix: &str) -> Result<Journal, StorageError> {
        Journal::with_backend(open_url(url, redis_prefix)?)
    }

    pub fn with_backend(backend: Box<dyn Backend>) -> Result<Journal, StorageError> {
        let mut j = Journal {
            backend,
            prefix: format!("{}-", uuid4()),
            read: 0,
            studies: BTreeMap::new(),
            next_study_id: 0,
            trials: Vec::new(),
            last_created: HashMap::new(),
        };
        j.sync()?;
        Ok(j)
    }

    pub fn describe(&self) -> String {
        self.backend.describe()
    }

    /// The worker id of worker `k` of this process (Optuna: a uuid prefix and the thread).
    pub fn worker_id(&self, k: usize) -> String {
        format!("{}{}", self.prefix, k)
    }

    pub fn sync(&mut self) -> Result<(), StorageError> {
        let logs = self.backend.read_from(self.read)?;
        for log in logs {
            let index = self.read;
            self.read += 1;
            self.apply(&log).map_err(|message| StorageError::Record {
                path: self.backend.describe(),
                index,
                message,
            })?;
        }
        Ok(())
    }

    pub fn studies(&self) -> impl Iterator<Item = &Study> {
        self.studies.values()
    }

    pub fn study_by_name(&self, name: &str) -> Option<&Study> {
        self.studies.values().find(|s| s.name == name)
    }

    pub fn study_trials(&self, study_id: i64) -> Vec<&Trial> {
        self.studies
            .get(&study_id)
            .map(|s| s.trial_ids.iter().map(|&i| &self.trials[i]).collect())
            .unwrap_or_default()
    }

    fn write(&mut self, worker: &str, records: Vec<Value>) -> Result<(), StorageError> {
        let records: Vec<Value> = records
            .into_iter()
            .map(|r| match r {
                Value::Object(mut kv) => {
                    kv.insert(1, ("worker_id".into(), Value::str(worker)));
                    Value::Object(kv)
                }
                other => other,
            })
            .collect();
        self.backend.append(&records)?;
        self.sync()
    }

    /// Creates the study unless one of that name exists (Optuna's load_if_exists); its id.
    pub fn create_study(&mut self, name: &str, worker: &str) -> Result<i64, StorageError> {
        self.sync()?;
        if let Some(s) = self.study_by_name(name) {
            return Ok(s.id);
        }
        self.write(
            worker,
            vec![Value::object(vec![
                ("op_code", Value::Int(CREATE_STUDY)),
                ("study_name", Value::str(name)),
                ("directions", Value::Array(vec![Value::Int(MINIMIZE)])),
            ])],
        )?;
        self.study_by_name(name)
            .map(|s| s.id)
            .ok_or_else(|| StorageError::Other(format!("study {name:?} not created")))
    }

    /// A new RUNNING trial with its system attributes in the same record (so a trial is never
    /// without its owner, whenever the writer dies); (trial id, number).
    pub fn create_trial(
        &mut self,
        study_id: i64,
        worker: &str,
        system_attrs: Vec<(String, Value)>,
    ) -> Result<(usize, u64), StorageError> {
        let mut rec = vec![
            ("op_code", Value::Int(CREATE_TRIAL)),
            ("study_id", Value::Int(study_id)),
            ("datetime_start", Value::str(now_iso())),
        ];
        if !system_attrs.is_empty() {
            rec.push(("system_attrs", Value::Object(system_attrs)));
        }
        self.write(worker, vec![Value::object(rec)])?;
        let id = *self
            .last_created
            .get(worker)
            .ok_or_else(|| StorageError::Other("created trial not found in the journal".into()))?;
        Ok((id, self.trials[id].number))
    }

    /// A finished trial in one record (Optuna's create_new_trial with a template trial), so an
    /// import is never half-written.
    #[allow(clippy::too_many_arguments)]
    pub fn create_finished_trial(
        &mut self,
        study_id: i64,
        worker: &str,
        state: State,
        value: Option<f64>,
        params: &[(String, f64, Distribution)],
        user_attrs: Vec<(String, Value)>,
        system_attrs: Vec<(String, Value)>,
    ) -> Result<(usize, u64), StorageError> {
        let now = now_iso();
        let rec = Value::object(vec![
            ("op_code", Value::Int(CREATE_TRIAL)),
            ("study_id", Value::Int(study_id)),
            ("datetime_start", Value::str(now.clone())),
            ("state", Value::Int(state_code(state))),
            ("value", value.map_or(Value::Null, Value::Float)),
            ("values", Value::Null),
            ("datetime_complete", Value::str(now)),
            (
                "distributions",
                Value::Object(
                    params.iter().map(|(n, _, d)| (n.clone(), Value::str(d.to_json()))).collect(),
                ),
            ),
            (
                "params",
                Value::Object(
                    params.iter().map(|(n, v, _)| (n.clone(), Value::Float(*v))).collect(),
                ),
            ),
            ("user_attrs", Value::Object(user_attrs)),
            ("system_attrs", Value::Object(system_attrs)),
            ("intermediate_values", Value::Object(vec![])),
        ]);
        self.write(worker, vec![rec])?;
        let id = *self
            .last_created
            .get(worker)
            .ok_or_else(|| StorageError::Other("created trial not found in the journal".into()))?;
        Ok((id, self.trials[id].number))
    }

    /// SET_TRIAL_PARAM records for every parameter, appended together.
    pub fn set_params(
        &mut self,
        trial_id: usize,
        worker: &str,
        params: &[(String, f64, Distribution)],
    ) -> Result<(), StorageError> {
        let recs = params
            .iter()
            .map(|(name, v, d)| {
                Value::object(vec![
                    ("op_code", Value::Int(SET_TRIAL_PARAM)),
                    ("trial_id", Value::Int(trial_id as i64)),
                    ("param_name", Value::str(name.clone())),
                    ("param_value_internal", Value::Float(*v)),
                    ("distribution", Value::str(d.to_json())),
                ])
            })
            .collect();
        self.write(worker, recs)
    }

    /// User and system attributes (one key per record, as Optuna), then the final state and
    /// value, appended together so readers see a finished trial with all its attributes.
    pub fn finish(
        &mut self,
        trial_id: usize,
        worker: &str,
        user_attrs: Vec<(String, Value)>,
        system_attrs: Vec<(String, Value)>,
        state: State,
        value: Option<f64>,
    ) -> Result<(), StorageError> {
        let mut recs = Vec::new();
        for (k, v) in user_attrs {
            recs.push(Value::object(vec![
                ("op_code", Value::Int(SET_TRIAL_USER_ATTR)),
                ("trial_id", Value::Int(trial_id as i64)),
                ("user_attr", Value::Object(vec![(k, v)])),
            ]));
        }
        for (k, v) in system_attrs {
            recs.push(Value::object(vec![
                ("op_code", Value::Int(SET_TRIAL_SYSTEM_ATTR)),
                ("trial_id", Value::Int(trial_id as i64)),
                ("system_attr", Value::Object(vec![(k, v)])),
            ]));
        }
        recs.push(Value::object(vec![
            ("op_code", Value::Int(SET_TRIAL_STATE_VALUES)),
            ("trial_id", Value::Int(trial_id as i64)),
            ("state", Value::Int(state_code(state))),
            ("values", value.map_or(Value::Null, |v| Value::Array(vec![Value::Float(v)]))),
            ("datetime_complete", Value::str(now_iso())),
        ]));
        self.write(worker, recs)
    }

    pub fn set_trial_system_attr(
        &mut self,
        trial_id: usize,
        worker: &str,
        key: &str,
        v: Value,
    ) -> Result<(), StorageError> {
        self.write(
            worker,
            vec![Value::object(vec![
                ("op_code", Value::Int(SET_TRIAL_SYSTEM_ATTR)),
                ("trial_id", Value::Int(trial_id as i64)),
                ("system_attr", Value::Object(vec![(key.to_string(), v)])),
            ])],
        )
    }

    pub fn set_study_user_attr(
        &mut self,
        study_id: i64,
        worker: &str,
        key: &str,
        v: Value,
    ) -> Result<(), StorageError> {
        self.write(
            worker,
            vec![Value::object(vec![
                ("op_code", Value::Int(SET_STUDY_USER_ATTR)),
                ("study_id", Value::Int(study_id)),
                ("user_attr", Value::Object(vec![(key.to_string(), v)])),
            ])],
        )
    }

    /// Replays one record. Errors are records that do not have the fields their op code needs;
    /// operations that Optuna would skip (unknown or finished trial, duplicate study) are skipped.
    fn apply(&mut self, log: &Value) -> Result<(), String> {
        let op = log.get("op_code").and_then(Value::as_i64).ok_or("no op_code")?;
        let worker = log.get("worker_id").and_then(Value::as_str).unwrap_or("").to_string();
        let int = |k: &str| log.get(k).and_then(Value::as_i64).ok_or(format!("no integer {k}"));
        let one_attr = |k: &str| -> Result<(String, Value), String> {
            match log.get(k) {
                Some(Value::Object(kv)) if kv.len() == 1 => Ok(kv[0].clone()),
                _ => Err(format!("{k} must hold exactly one key")),
            }
        };
        match op {
            CREATE_STUDY => {
                let name = log.get("study_name").and_then(Value::as_str).ok_or("no study_name")?;
                if self.study_by_name(name).is_some() {
                    return Ok(());
                }
                let directions = match log.get("directions") {
                    Some(Value::Array(a)) => a.iter().filter_map(Value::as_i64).collect(),
                    _ => return Err("no directions".into()),
                };
                let id = self.next_study_id;
                self.next_study_id += 1;
                self.studies.insert(
                    id,
                    Study {
                        id,
                        name: name.to_string(),
                        directions,
                        user_attrs: Map::new(),
                        system_attrs: Map::new(),
                        trial_ids: Vec::new(),
                    },
                );
            }
            DELETE_STUDY => {
                self.studies.remove(&int("study_id")?);
            }
            SET_STUDY_USER_ATTR | SET_STUDY_SYSTEM_ATTR => {
                let key = if op == SET_STUDY_USER_ATTR { "user_attr" } else { "system_attr" };
                let (k, v) = one_attr(key)?;
                if let Some(s) = self.studies.get_mut(&int("study_id")?) {
                    let m = if op == SET_STUDY_USER_ATTR {
                        &mut s.user_attrs
                    } else {
                        &mut s.system_attrs
                    };
                    m.insert(k, v);
                }
            }
            CREATE_TRIAL => {
                let study_id = int("study_id")?;
                let Some(study) = self.studies.get_mut(&study_id) else { return Ok(()) };
                let id = self.trials.len();
                let number = study.trial_ids.len() as u64;
                study.trial_ids.push(id);
                let state = match log.get("state") {
                    Some(v) => {
                        state_from_code(v.as_i64().ok_or("bad state")?).ok_or("bad state")?
                    }
                    None => State::Running,
                };
                let mut dists = BTreeMap::new();
                if let Some(Value::Object(kv)) = log.get("distributions") {
                    for (k, v) in kv {
                        let s = v.as_str().ok_or("distribution is not a string")?;
                        dists.insert(
                            k.clone(),
                            Distribution::from_json(s).map_err(|e| e.to_string())?,
                        );
                    }
                }
                let mut params = BTreeMap::new();
                if let Some(Value::Object(kv)) = log.get("params") {
                    for (k, v) in kv {
                        let d = dists.get(k).ok_or(format!("param {k} has no distribution"))?;
                        params.insert(k.clone(), (v.as_f64().ok_or("bad param value")?, d.clone()));
                    }
                }
                let attrs = |k: &str| -> Map {
                    match log.get(k) {
                        Some(Value::Object(kv)) => kv.iter().cloned().collect(),
                        _ => Map::new(),
                    }
                };
                let values = match (log.get("values"), log.get("value")) {
                    (Some(Value::Array(a)), _) => {
                        Some(a.iter().filter_map(Value::as_f64).collect())
                    }
                    (_, Some(v)) => v.as_f64().map(|x| vec![x]),
                    _ => None,
                };
                let dt = |k: &str| log.get(k).and_then(Value::as_str).map(str::to_string);
                self.trials.push(Trial {
                    id,
                    study_id,
                    number,
                    state,
                    params,
                    values,
                    user_attrs: attrs("user_attrs"),
                    system_attrs: attrs("system_attrs"),
                    datetime_start: dt("datetime_start"),
                    datetime_complete: dt("datetime_complete"),
                });
                self.last_created.insert(worker, id);
            }
            SET_TRIAL_PARAM => {
                let id = int("trial_id")? as usize;
                if !self.updatable(id) {
                    return Ok(());
                }
                let name = log.get("param_name").and_then(Value::as_str).ok_or("no param_name")?;
                let v =
                    log.get("param_value_internal").and_then(Value::as_f64).ok_or("no value")?;
                let d = log.get("distribution").and_then(Value::as_str).ok_or("no distribution")?;
                let d = Distribution::from_json(d).map_err(|e| e.to_string())?;
                // Optuna's check_distribution_compatibility against the study's first use.
                let study = &self.studies[&self.trials[id].study_id];
                let first = study
                    .trial_ids
                    .iter()
                    .find_map(|&t| self.trials[t].params.get(name).map(|p| p.1.clone()));
                if let Some(prev) = first {
                    if !compatible(&prev, &d) {
                        return Ok(());
                    }
                }
                self.trials[id].params.insert(name.to_string(), (v, d));
            }
            SET_TRIAL_STATE_VALUES => {
                let id = int("trial_id")? as usize;
                if !self.updatable(id) {
                    return Ok(());
                }
                let state = state_from_code(int("state")?).ok_or("bad state")?;
                let t = &mut self.trials[id];
                if state == State::Running && t.state == State::Running {
                    return Ok(());
                }
                if state == State::Running {
                    t.datetime_start =
                        log.get("datetime_start").and_then(Value::as_str).map(str::to_string);
                }
                if matches!(state, State::Complete | State::Pruned | State::Fail) {
                    t.datetime_complete =
                        log.get("datetime_complete").and_then(Value::as_str).map(str::to_string);
                }
                t.state = state;
                if let Some(Value::Array(a)) = log.get("values") {
                    t.values = Some(a.iter().filter_map(Value::as_f64).collect());
                }
            }
            SET_TRIAL_INTERMEDIATE_VALUE | DISCARD_TRIALS => {}
            SET_TRIAL_USER_ATTR | SET_TRIAL_SYSTEM_ATTR => {
                let id = int("trial_id")? as usize;
                let key = if op == SET_TRIAL_USER_ATTR { "user_attr" } else { "system_attr" };
                let (k, v) = one_attr(key)?;
                if self.updatable(id) {
                    let t = &mut self.trials[id];
                    let m = if op == SET_TRIAL_USER_ATTR {
                        &mut t.user_attrs
                    } else {
                        &mut t.system_attrs
                    };
                    m.insert(k, v);
                }
            }
            other => return Err(format!("unknown op_code {other}")),
        }
        Ok(())
    }

    fn updatable(&self, id: usize) -> bool {
        self.trials.get(id).is_some_and(|t| matches!(t.state, State::Running | State::Waiting))
    }
}

/// Optuna's check_distribution_compatibility: same kind; categoricals need the same choices;
/// numeric bounds may differ.
pub fn compatible(a: &Distribution, b: &Distribution) -> bool {
    match (a, b) {
        (Distribution::Float { log: la, .. }, Distribution::Float { log: lb, .. }) => la == lb,
        (Distribution::Int { log: la, .. }, Distribution::Int { log: lb, .. }) => la == lb,
        (Distribution::Categorical { choices: ca }, Distribution::Categorical { choices: cb }) => {
            ca == cb
        }
        _ => false,
    }
}

/// A random (version 4) UUID, as Optuna uses for worker ids.
pub fn uuid4() -> String {
    let mut b = [0u8; 16];
    rand::rng().fill_bytes(&mut b);
    b[6] = (b[6] & 0x0f) | 0x40;
    b[8] = (b[8] & 0x3f) | 0x80;
    let h: String = b.iter().map(|x| format!("{x:02x}")).collect();
    format!("{}-{}-{}-{}-{}", &h[0..8], &h[8..12], &h[12..16], &h[16..20], &h[20..32])
}

/// UTC now as Python's datetime.isoformat(timespec="microseconds").
pub fn now_iso() -> String {
    let d = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let (days, sod) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{year:04}-{month:02}-{day:02}T{:02}:{:02}:{:02}.{:06}+00:00",
        sod / 3600,
        sod / 60 % 60,
        sod % 60,
        d.subsec_micros()
    )
}
