//! The logger's bookkeeping, independent of iceoryx2 ports so it is driven the same way by the
//! binary and by tests: samples and events in, run directories out.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use ipc::{Event, EventKind, State, Timing};
use serde_json::{json, Value as Json};

use crate::context::{Context, DaemonInfo};
use crate::record::{run_dir_name, unix_now, RunRecorder};
use crate::split::{EndCause, Splitter};

pub struct Options {
    pub prefix: String,
    pub out: PathBuf,
    pub daemon: Option<DaemonInfo>,
    /// A run with no sample for this long is closed as stalled.
    pub stall_timeout: Duration,
    /// After a RunEnded event, samples still queued are taken for this long before closing.
    pub end_grace: Duration,
}

struct JointState {
    name: String,
    splitter: Splitter,
    rec: Option<RunRecorder>,
}

/// What happened, for the caller to report.
#[derive(Debug, Clone, PartialEq)]
pub enum Note {
    Started {
        joint: String,
        run_id: u64,
        dir: PathBuf,
    },
    Finished {
        joint: String,
        run_id: u64,
        dir: PathBuf,
        samples: u64,
        lost: Option<u64>,
        complete: bool,
        cause: &'static str,
    },
    Error(String),
}

pub struct Engine {
    opts: Options,
    joints: Vec<JointState>,
    run_dirs: HashMap<u64, PathBuf>,
    run_events: BTreeMap<u64, Vec<Json>>,
    /// RunEnded seen: (deadline, reason).
    pending_end: HashMap<u64, (Instant, u8)>,
    /// Runs whose summary is written (run id -> joint directories): an event that arrives
    /// after its run was closed from the state stream is added to those summaries.
    finished: BTreeMap<u64, Vec<PathBuf>>,
    last_timing: Option<Timing>,
    pub notes: Vec<Note>,
}

const MAX_EVENTS_PER_RUN: usize = 10_000;

pub fn event_json(e: &Event) -> Json {
    json!({
        "seq": e.seq,
        "t_mono_ns": e.t_mono_ns,
        "run_id": e.run_id,
        "kind": e.kind().map_or_else(|v| v.to_string(), |k| k.name().to_string()),
        "joint": e.joint,
        "reason": match (e.reason_name(), e.reason) {
            (Some(n), _) => json!(n),
            (None, 0) => Json::Null,
            (None, r) => json!(r),
        },
        "value": e.value,
        "detail": e.detail(),
    })
}

/// Adds one event to a written summary.json (atomically: a temporary file, then a rename).
fn append_event(path: &Path, event: Json) -> Result<(), String> {
    let text = std::fs::read_to_string(path).map_err(|e| e.to_string())?;
    let mut j: Json = serde_json::from_str(&text).map_err(|e| e.to_string())?;
    match j.get_mut("events").and_then(Json::as_array_mut) {
        Some(list) => list.push(event),
        None => return Err("summary.json has no events list".into()),
    }
    let tmp = path.with_extension("json.tmp");
    let out = serde_json::to_string_pretty(&j).map_err(|e| e.to_string())? + "\n";
    std::fs::write(&tmp, out).map_err(|e| e.to_string())?;
    std::fs::rename(&tmp, path).map_err(|e| e.to_string())
}

impl Engine {
    pub fn new(opts: Options, joints: &[String]) -> Self {
        Engine {
            opts,
            joints: joints
                .iter()
                .map(|n| JointState { name: n.clone(), splitter: Splitter::default(), rec: None })
                .collect(),
            run_dirs: HashMap::new(),
            run_events: BTreeMap::new(),
            pending_end: HashMap::new(),
            finished: BTreeMap::new(),
            last_timing: None,
            notes: Vec::new(),
        }
    }

    pub fn joint_names(&self) -> Vec<String> {
        self.joints.iter().map(|j| j.name.clone()).collect()
    }

    /// Whether any run is being recorded.
    pub fn recording(&self) -> bool {
        self.joints.iter().any(|j| j.rec.is_some())
    }

    fn run_dir(&mut self, run_id: u64, first: &State) -> PathBuf {
        if let Some(d) = self.run_dirs.get(&run_id) {
            return d.clone();
        }
        let t_run =
            if first.t_run_s.is_finite() && first.t_run_s >= 0.0 { first.t_run_s } else { 0.0 };
        let base = run_dir_name(unix_now() - t_run, run_id);
        let mut dir = self.opts.out.join(&base);
        let mut k = 2;
        while dir.exists() {
            dir = self.opts.out.join(format!("{base}-{k}"));
            k += 1;
        }
        self.run_dirs.insert(run_id, dir.clone());
        dir
    }

    pub fn on_state(&mut self, j: usize, s: &State) {
        let d = self.joints[j].splitter.on_state(s);
        if let Some((_, cause)) = d.end {
            self.finish(j, cause);
        }
        if let Some(b) = d.begin {
            let run_dir = self.run_dir(b.run_id, s);
            let single = self.joints.len() == 1;
            let name = self.joints[j].name.clone();
            let dir = if single { run_dir } else { run_dir.join(&name) };
            let cfg =
                self.opts.daemon.as_ref().and_then(|d| d.joints.iter().find(|c| c.name == name));
            let (params, from_config) = match cfg {
                Some(c) => (c.params.clone(), true),
                None => (runlog::csv::fallback_params(f64::NAN, f64::NAN), false),
            };
            let t_run = if s.t_run_s.is_finite() && s.t_run_s >= 0.0 { s.t_run_s } else { 0.0 };
            match RunRecorder::create(&dir, &name, &b, params, from_config, unix_now() - t_run) {
                Ok(r) => {
                    self.notes.push(Note::Started { joint: name, run_id: b.run_id, dir });
                    self.joints[j].rec = Some(r);
                }
                Err(e) => self.notes.push(Note::Error(format!("{}: {e}", dir.display()))),
            }
        }
        if d.append {
            if let Some(r) = self.joints[j].rec.as_mut() {
                if let Err(e) = r.push(s) {
                    self.notes.push(Note::Error(format!("{}: {e}", r.dir.display())));
                }
            }
        }
    }

    pub fn on_event(&mut self, e: &Event) {
        // Events travel on their own service and can arrive after the state stream already
        // closed their run (seen under load: a run's RunStarted and RunEnded delivered together
        // seconds late); they are added to the written summaries rather than dropped.
        if let Some(dirs) = self.finished.get(&e.run_id) {
            for d in dirs.clone() {
                if let Err(err) = append_event(&d.join("summary.json"), event_json(e)) {
                    self.notes.push(Note::Error(format!("{}: {err}", d.display())));
                }
            }
        }
        if e.run_id != 0 {
            let list = self.run_events.entry(e.run_id).or_default();
            if list.len() < MAX_EVENTS_PER_RUN {
                list.push(event_json(e));
            }
            while self.run_events.len() > 256 {
                self.run_events.pop_first();
            }
        }
        if e.kind() == Ok(EventKind::RunEnded) {
            self.pending_end.insert(e.run_id, (Instant::now() + self.opts.end_grace, e.reason));
        }
    }

    pub fn on_timing(&mut self, t: Timing) {
        self.last_timing = Some(t);
    }

    /// Closes runs whose RunEnded grace passed or that stalled; flushes CSVs that are due.
    pub fn tick(&mut self, now: Instant) {
        for j in 0..self.joints.len() {
            let Some(r) = self.joints[j].rec.as_ref() else { continue };
            let run_id = r.run_id;
            let cause = match self.pending_end.get(&run_id) {
                Some(&(deadline, reason)) if now >= deadline => Some(EndCause::Event { reason }),
                _ if now.duration_since(r.last_sample_at) >= self.opts.stall_timeout => {
                    Some(EndCause::Stalled)
                }
                _ => None,
            };
            if let Some(c) = cause {
                self.joints[j].splitter.close_current();
                self.finish(j, c);
            } else if let Some(r) = self.joints[j].rec.as_mut() {
                if let Err(e) = r.maybe_flush(now) {
                    self.notes.push(Note::Error(format!("{}: {e}", r.dir.display())));
                }
            }
        }
        self.pending_end.retain(|_, (deadline, _)| now < *deadline + Duration::from_secs(60));
    }

    /// Closes every run being recorded (SIGINT/SIGTERM): files written, marked incomplete.
    pub fn finish_all(&mut self, cause: EndCause) {
        for j in 0..self.joints.len() {
            if self.joints[j].rec.is_some() {
                self.joints[j].splitter.close_current();
                self.finish(j, cause);
            }
        }
    }

    fn finish(&mut self, j: usize, cause: EndCause) {
        let Some(rec) = self.joints[j].rec.take() else { return };
        let name = self.joints[j].name.clone();
        let ctx = match self
            .opts
            .daemon
            .as_ref()
            .and_then(|d| d.joints.iter().find(|c| c.name == name).map(|c| (d, c)))
        {
            Some((d, c)) => Context::from_config(d, c),
            None => Context::infer(&rec.rows),
        };
        let events = self.run_events.get(&rec.run_id).cloned().unwrap_or_default();
        let (run_id, dir, samples) = (rec.run_id, rec.dir.clone(), rec.account.received);
        let start_observed = rec.start == crate::split::Start::Observed;
        let mut account = rec.account.clone();
        account.close(cause.upper_bound());
        let lost = account.lost();
        match rec.finish(cause, ctx, events, self.last_timing, &self.opts.prefix) {
            Ok(_) => {
                self.finished.entry(run_id).or_default().push(dir.clone());
                while self.finished.len() > 256 {
                    self.finished.pop_first();
                }
                self.notes.push(Note::Finished {
                    joint: name,
                    run_id,
                    dir,
                    samples,
                    lost,
                    complete: start_observed && cause.observed() && lost.is_some(),
                    cause: cause.name(),
                })
            }
            Err(e) => self.notes.push(Note::Error(e)),
        }
    }

    pub fn out(&self) -> &Path {
        &self.opts.out
    }
}
