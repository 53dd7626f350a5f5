//! The live backend: trials on a running npidd, attached by its IPC prefix.
//!
//! One trial: the trial's parameters (as [`ipc::ParamKey`] overrides) and the study's reference
//! go to the daemon in one StartRun on the tuner's own control service
//! (`<prefix>/control/tuner`, so a foreign client filling the general service cannot lock the
//! tuner out). The daemon validates them (a refusal is a FAIL trial with its reason), pre-centres
//! the joint, runs for the protocol's finite duration and ends the run by itself, making the
//! joint safe. The tuner folds the joint's state stream into the same metrics and score as the
//! twin ([`crate::outcome::score`] over [`npid::metrics::RunMetrics`] of
//! [`runlog::state::to_sample`]), then pauses for the study's cool-down before the next run.
//!
//! The tuner never writes the bus, never clears a trip and never sends a run without a finite
//! duration: if it is killed, the daemon's run still ends on time. A trip aborts the campaign
//! ([`LiveError::Tripped`]) after the tripped trial is stored; the daemon has already made the
//! joint safe, and the tuner reports what the daemon read back.

use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

use ipc::{
    Client, ControlClient, ControlKind, ControlRequest, ControlResponse, EventKind,
    EventSubscriber, ParamKey, ReferenceShape, ReferenceSpec, RefusalReason, RunState, SafeCheck,
    Services, StateSubscriber, TripReason,
};
use npid::config::{Config, ReferenceShape as CfgShape};
use npid::metrics::RunMetrics;

use crate::outcome::{score, Outcome};
use crate::pyjson::Value;
use crate::study::Study;

/// How long to wait for the daemon's services at attach (it may be starting).
const ATTACH_TIMEOUT: Duration = Duration::from_secs(10);
/// A Status, Stop: answered between two cycles.
const SHORT_TIMEOUT: Duration = Duration::from_secs(10);
/// A StartRun is answered after the pre-centring (its wait is seconds; the bus may be slow).
const START_TIMEOUT: Duration = Duration::from_secs(120);
/// No state sample for this long while a run should be going: the daemon is gone or stuck.
const SILENCE_TIMEOUT: Duration = Duration::from_secs(10);
/// After the daemon's RunEnded/GuardTrip event, how long to wait for the state stream to show
/// the end too (trailing samples of the run are still in flight).
const END_GRACE: Duration = Duration::from_secs(2);

/// Which daemon and joint.
#[derive(Debug, Clone)]
pub struct LiveTarget {
    pub prefix: String,
    /// The joint's name in the daemon config; default: the only (or first, by name) joint.
    pub joint: Option<String>,
}

/// Why a live campaign cannot start or must stop.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("--ipc-prefix {prefix}: {message}")]
    Attach { prefix: String, message: String },
    #[error("--ipc-prefix {prefix}: no joint {joint:?} (the daemon's joints: {joints:?})")]
    UnknownJoint { prefix: String, joint: String, joints: Vec<String> },
    #[error(
        "study parameter {name} (config key {key}) has no ipc::ParamKey: the daemon cannot take it over IPC, so it cannot be tuned live"
    )]
    NoParamKey { name: String, key: String },
    #[error(
        "study parameter {name} = {value}: only numbers, integers and booleans travel in a ControlRequest"
    )]
    NotNumeric { name: String, value: String },
    #[error("{0} parameters: a ControlRequest carries at most {max}", max = ipc::MAX_PARAMS)]
    TooManyParams(usize),
    #[error(
        "the study's reference shape {0:?}: the live backend runs sine, step and hold references (an external one needs a setpoint publisher)"
    )]
    Reference(String),
    #[error(
        "protocol.duration = {0} s: the tuner only starts runs with a finite, positive duration (a run must end by itself if the tuner dies)"
    )]
    Duration(f64),
    #[error(
        "the joint is tripped ({reason}{value}): {detail}. The daemon made it safe{safe}; the tuner does not clear trips: inspect the joint, then `npidctl clear`"
    )]
    Tripped { reason: String, value: String, detail: String, safe: String },
    #[error("daemon on --ipc-prefix {prefix}: {message}")]
    Daemon { prefix: String, message: String },
    #[error(
        "interrupted by signal {0}: the run in progress was stopped (Stop), the trial marked FAIL"
    )]
    Interrupted(i32),
    #[error(
        "run {run_id} ended at t = {t:.3} s of its {duration} s without a trip: stopped by another client (npidctl stop, the supervisor); the campaign stops with it"
    )]
    StoppedElsewhere { run_id: u64, t: f64, duration: f64 },
}

impl LiveError {
    /// The process exit code: 3 a trip aborted the campaign, 4 the daemon is unreachable or
    /// misbehaved, 5 interrupted (a signal, or a Stop from another client), 2 anything else
    /// (a study the daemon cannot run).
    pub fn exit_code(&self) -> i32 {
        match self {
            LiveError::Tripped { .. } => 3,
            LiveError::Attach { .. } | LiveError::Daemon { .. } => 4,
            LiveError::Interrupted(_) | LiveError::StoppedElsewhere { .. } => 5,
            _ => 2,
        }
    }
}

/// The first SIGINT/SIGTERM received (0: none). A signal stops the run in progress with a Stop
/// and ends the campaign: without this, a Ctrl-C would leave the run going to its end unseen.
static STOP_SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_stop_signal(sig: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    let _ = STOP_SIGNAL.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
}

fn install_stop_handlers() {
    for sig in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: the handler only stores to an atomic; sigaction with a zeroed mask is valid.
        unsafe {
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_stop_signal as *const () as usize;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(sig, &sa, std::ptr::null_mut());
        }
    }
}

fn stop_requested() -> Option<i32> {
    match STOP_SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// Sleeps `d`, waking early (false) when a stop signal arrives.
fn sleep_unless_stopped(d: Duration) -> bool {
    let end = Instant::now() + d;
    while Instant::now() < end {
        if stop_requested().is_some() {
            return false;
        }
        std::thread::sleep(Duration::from_millis(10).min(end - Instant::now()));
    }
    stop_requested().is_none()
}

/// A trial's outcome, plus the error that ends the campaign after it is stored.
pub struct Evaluation {
    pub outcome: Outcome,
    pub abort: Option<LiveError>,
}

/// The ParamKey of each study parameter, in space order; refuses a study the daemon cannot run
/// before anything is sent.
pub fn param_keys(study: &Study) -> Result<Vec<ParamKey>, LiveError> {
    if study.space.len() > ipc::MAX_PARAMS {
        return Err(LiveError::TooManyParams(study.space.len()));
    }
    study
        .space
        .iter()
        .map(|p| {
            ParamKey::from_key(&p.key.1).ok_or_else(|| LiveError::NoParamKey {
                name: p.name.clone(),
                key: format!("{}.{}", p.key.0, p.key.1),
            })
        })
        .collect()
}

/// The external value of an internal one as the f64 a ParamValue carries.
fn wire_value(study: &Study, k: usize, internal: f64) -> Result<f64, LiveError> {
    let p = &study.space[k];
    match p.dist.to_external(internal) {
        Value::Float(x) => Ok(x),
        Value::Int(i) => Ok(i as f64),
        Value::Bool(b) => Ok(if b { 1.0 } else { 0.0 }),
        other => Err(LiveError::NotNumeric { name: p.name.clone(), value: other.to_json() }),
    }
}

/// The run's reference as a ReferenceSpec: the trial config's shape and numbers, and always
/// its finite duration (never "configured", never "until stopped").
pub fn reference_spec(cfg: &Config) -> Result<ReferenceSpec, LiveError> {
    let d = cfg.run.duration;
    if !(d.is_finite() && d > 0.0) {
        return Err(LiveError::Duration(d));
    }
    let r = &cfg.reference;
    let mut spec = ReferenceSpec { duration_s: d, ..ReferenceSpec::default() };
    match r.reference_shape {
        CfgShape::Sine => {
            spec.shape = ReferenceShape::Sine.raw();
            spec.amplitude_deg = r.amplitude_deg;
            spec.frequency_hz = r.frequency_hz;
            spec.soft_start_s = r.soft_start_sec;
            // A sine run has no step (said explicitly: the Stage-A configs keep the archive's
            // step_delta_deg = 40 beside q_abs_guard_deg = 35; npidd checks only the active
            // shape's reach, so this is belt and braces, and older daemons need it).
            spec.step_deg = 0.0;
        }
        CfgShape::Step => {
            spec.shape = ReferenceShape::Step.raw();
            // A step sequence cannot be sent; its single-step form can.
            if let Some(s) = r.step_delta_deg {
                spec.step_deg = s;
            }
            if let Some(t) = r.step_start_sec {
                spec.step_time_s = t;
            }
        }
        CfgShape::Hold => spec.shape = ReferenceShape::Hold.raw(),
        other => return Err(LiveError::Reference(format!("{other:?}"))),
    }
    // center_deg stays NaN: the daemon refuses a per-run centre (its pre-centring and
    // envelope are the daemon config's).
    Ok(spec)
}

/// An attached daemon joint. Not Send (iceoryx2 ports): create it on the thread that uses it.
pub struct Live {
    prefix: String,
    joint: String,
    client: Client,
    control: ControlClient,
    state: StateSubscriber,
    lifecycle: EventSubscriber,
    keys: Vec<ParamKey>,
    next_request: u64,
    /// When the last run this process saw ended (the cool-down counts from it).
    last_end: Option<Instant>,
}

impl Live {
    /// Checks that the study can run live, attaches and checks the daemon is not tripped.
    pub fn attach(target: &LiveTarget, study: &Study) -> Result<Live, LiveError> {
        let keys = param_keys(study)?;
        reference_spec(&study.base)?;
        let prefix = target.prefix.clone();
        let attach_err = |m: String| LiveError::Attach { prefix: prefix.clone(), message: m };
        let services = Services::new(&prefix).map_err(|e| attach_err(e.to_string()))?;
        let node = ipc::node::<ipc::Ipc>(&format!("npid-tuner-{}", std::process::id()))
            .map_err(|e| attach_err(e.to_string()))?;
        // (A tuner killed with -9 leaves its node and client port behind; iceoryx2 removes
        // dead nodes when a node is created, as here, so they do not fill the service.)
        let client = Client::new(&services, node);
        let end = Instant::now() + ATTACH_TIMEOUT;
        let joints = loop {
            let js = client.joints().map_err(|e| attach_err(e.to_string()))?;
            if !js.is_empty() {
                break js;
            }
            if Instant::now() > end {
                return Err(attach_err(format!(
                    "no npidd serves this prefix (no joint state service within {ATTACH_TIMEOUT:?})"
                )));
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let joint = match &target.joint {
            Some(j) if joints.contains(j) => j.clone(),
            Some(j) => {
                return Err(LiveError::UnknownJoint { prefix, joint: j.clone(), joints });
            }
            None => joints[0].clone(),
        };
        // The services appear one by one while the daemon starts: retry until all open.
        let (control, state, lifecycle) = loop {
            let r = (|| {
                Ok::<_, ipc::Error>((
                    client.control_client_as(ipc::ClientRole::Tuner)?,
                    client.state_subscriber(&joint)?,
                    client.lifecycle_subscriber()?,
                ))
            })();
            match r {
                Ok(x) => break x,
                Err(e) if Instant::now() > end => return Err(attach_err(e.to_string())),
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        };
        install_stop_handlers();
        let mut live = Live {
            prefix,
            joint,
            client,
            control,
            state,
            lifecycle,
            keys,
            next_request: 1,
            last_end: None,
        };
        let st = live.request(ControlRequest::new(ControlKind::Status, 0), SHORT_TIMEOUT)?;
        if st.run_state() == Ok(RunState::Tripped) {
            return Err(live.tripped_error(&st, None));
        }
        Ok(live)
    }

    pub fn joint(&self) -> &str {
        &self.joint
    }

    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    fn daemon_err(&self, message: String) -> LiveError {
        LiveError::Daemon { prefix: self.prefix.clone(), message }
    }

    fn request(
        &mut self,
        mut req: ControlRequest,
        timeout: Duration,
    ) -> Result<ControlResponse, LiveError> {
        req.request_id = self.next_request;
        self.next_request += 1;
        self.client
            .request(&self.control, req, timeout)
            .map_err(|e| self.daemon_err(format!("{:?} request: {e}", req.kind())))
    }

    /// The daemon's safe-state read-back of this joint, from the newest state sample (waits up
    /// to 5 s for it to be verified).
    fn safe_readback(&mut self) -> String {
        let end = Instant::now() + Duration::from_secs(5);
        let mut last = None;
        while Instant::now() < end {
            while let Ok(Some(s)) = self.state.receive() {
                last = Some(*s.payload());
            }
            if last.is_some_and(|s| s.safe == SafeCheck::Verified.raw()) {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        match last {
            Some(s) => format!(
                " (joint {}: safe state {}, Torque Enable {}, Goal Current {} as read back by npidd)",
                self.joint,
                s.safe().map_or("unknown", SafeCheck::name),
                s.device_torque_enable,
                s.device_goal_current
            ),
            None => format!(" (no state sample of joint {} to confirm it)", self.joint),
        }
    }

    fn tripped_error(&mut self, st: &ControlResponse, ev: Option<&ipc::Event>) -> LiveError {
        let reason = ev
            .and_then(|e| TripReason::try_from(e.reason).ok())
            .or_else(|| TripReason::try_from(st.trip_reason).ok())
            .map_or("unknown reason".to_string(), |r| r.name().to_string());
        let value = ev
            .map(|e| e.value)
            .filter(|v| v.is_finite())
            .map_or(String::new(), |v| format!(", value {v}"));
        let detail = ev.map_or_else(|| st.detail().to_string(), |e| e.detail().to_string());
        // A Status reply carries the latched reason but no text.
        let detail = if detail.is_empty() {
            "the daemon reports the trip latched (it persists across restarts until cleared)"
                .to_string()
        } else {
            detail
        };
        let safe = self.safe_readback();
        LiveError::Tripped { reason, value, detail, safe }
    }

    /// Waits until no run is in progress (a run a killed tuner started ends by itself at its
    /// duration; so may anyone else's), then for the cool-down after the last run seen.
    fn wait_ready(&mut self, study: &Study) -> Result<(), LiveError> {
        let bound = Duration::from_secs_f64(study.protocol.duration) + START_TIMEOUT;
        let end = Instant::now() + bound;
        let mut announced = false;
        loop {
            let st = self.request(ControlRequest::new(ControlKind::Status, 0), SHORT_TIMEOUT)?;
            match st.run_state() {
                Ok(RunState::Tripped) => return Err(self.tripped_error(&st, None)),
                Ok(RunState::Running | RunState::Armed) => {
                    if !announced {
                        eprintln!(
                            "npid-tuner: a run (id {}) is in progress on {}: waiting for it to end",
                            st.run_id, self.prefix
                        );
                        announced = true;
                    }
                    self.last_end = Some(Instant::now());
                    if Instant::now() > end {
                        return Err(self.daemon_err(format!(
                            "run {} still in progress after {bound:?}",
                            st.run_id
                        )));
                    }
                    if let Some(sig) = stop_requested() {
                        return Err(LiveError::Interrupted(sig));
                    }
                    std::thread::sleep(Duration::from_millis(200));
                }
                _ => break,
            }
        }
        if let Some(t) = self.last_end {
            let due = t + Duration::from_secs_f64(study.protocol.cooldown);
            if let Some(left) = due.checked_duration_since(Instant::now()) {
                if !sleep_unless_stopped(left) {
                    return Err(LiveError::Interrupted(stop_requested().unwrap_or(0)));
                }
            }
        }
        Ok(())
    }

    /// Runs and scores one trial. `abort` is set when the campaign must stop (a trip, the
    /// daemon lost, a signal); the outcome is stored first either way.
    pub fn evaluate(&mut self, study: &Study, internal: &[f64]) -> Evaluation {
        match self.try_evaluate(study, internal) {
            Ok(e) => e,
            Err(e) => Evaluation { outcome: Outcome::fail(format!("live: {e}")), abort: Some(e) },
        }
    }

    fn try_evaluate(&mut self, study: &Study, internal: &[f64]) -> Result<Evaluation, LiveError> {
        // The tuner's own view of the trial: the same config the twin would run (its checks
        // refuse what the study cannot be; the daemon checks again against its own config).
        let cfg = match study.config_for(internal) {
            Ok(c) => c,
            Err(e) => {
                return Ok(Evaluation {
                    outcome: Outcome::fail(format!("config refused: {e}")),
                    abort: None,
                })
            }
        };
        let mut req = ControlRequest::start_run(0, reference_spec(&cfg)?);
        for (k, &x) in internal.iter().enumerate() {
            let v = wire_value(study, k, x)?;
            req.push_param(self.keys[k], v).map_err(|_| LiveError::TooManyParams(k + 1))?;
        }
        self.wait_ready(study)?;
        // What arrived before this run is not about it.
        while let Ok(Some(_)) = self.state.receive() {}
        while let Ok(Some(_)) = self.lifecycle.receive() {}
        let t_req = Instant::now();
        let resp = self.request(req, START_TIMEOUT)?;
        if resp.ok == 0 {
            let refusal = resp.refusal().map_or("unknown", RefusalReason::name);
            let text = format!("daemon refused the run ({refusal}): {}", resp.detail());
            return match resp.refusal() {
                // What the parameters or the reference are: this trial fails, the next may not.
                Ok(
                    RefusalReason::OutOfEnvelope
                    | RefusalReason::NotFinite
                    | RefusalReason::UnknownKey
                    | RefusalReason::BadRequest,
                ) => Ok(Evaluation { outcome: Outcome::fail(text), abort: None }),
                Ok(RefusalReason::Tripped) => {
                    let e = self.tripped_error(&resp, None);
                    Ok(Evaluation { outcome: Outcome::fail(text), abort: Some(e) })
                }
                // The joint's state (busy, bus down, a hardware error): no trial can run now.
                _ => Ok(Evaluation {
                    outcome: Outcome::fail(text.clone()),
                    abort: Some(self.daemon_err(text)),
                }),
            };
        }
        let run_id = resp.run_id;
        let t_run = Instant::now();
        let precentre_s = (t_run - t_req).as_secs_f64();
        let bound = Duration::from_secs_f64(cfg.run.duration)
            + Duration::from_secs_f64((0.5 * cfg.run.duration).max(10.0));

        let mut states: Vec<ipc::State> = Vec::new();
        let mut lost: u64 = 0;
        let mut last_seq: Option<u64> = None;
        let mut last_sample = Instant::now();
        let mut ended: Option<Instant> = None; // the lifecycle said so
        let mut trip: Option<ipc::Event> = None;
        let mut stream_trip = false;
        let mut finished = false;
        let mut abort: Option<LiveError> = None;
        while !finished {
            while let Ok(Some(s)) = self.state.receive() {
                let s = *s.payload();
                last_sample = Instant::now();
                if let Some(p) = last_seq {
                    lost += s.seq.saturating_sub(p + 1);
                }
                last_seq = Some(s.seq);
                if s.run_id < run_id {
                    continue;
                }
                match s.run_state() {
                    Ok(RunState::Running) if s.run_id == run_id => states.push(s),
                    Ok(RunState::Tripped) => {
                        stream_trip = true;
                        finished = true;
                    }
                    // Stopped/Idle with our id, or a later run: ours is over.
                    _ => finished = true,
                }
            }
            while let Ok(Some(e)) = self.lifecycle.receive() {
                let e = *e.payload();
                match e.kind() {
                    Ok(EventKind::GuardTrip) => {
                        trip.get_or_insert(e);
                        ended.get_or_insert_with(Instant::now);
                    }
                    Ok(EventKind::RunEnded) if e.run_id == run_id => {
                        ended.get_or_insert_with(Instant::now);
                    }
                    _ => {}
                }
            }
            if finished {
                break;
            }
            if ended.is_some_and(|t| t.elapsed() > END_GRACE) {
                break;
            }
            if let Some(sig) = stop_requested() {
                let _ = self.request(ControlRequest::new(ControlKind::Stop, 0), SHORT_TIMEOUT);
                abort = Some(LiveError::Interrupted(sig));
                break;
            }
            if t_run.elapsed() > bound || last_sample.elapsed() > SILENCE_TIMEOUT {
                let why = if last_sample.elapsed() > SILENCE_TIMEOUT {
                    format!("no state sample of joint {} for {SILENCE_TIMEOUT:?}", self.joint)
                } else {
                    format!("run {run_id} did not end within {bound:?}")
                };
                // Make sure it ends (the daemon would at its duration anyway).
                let _ = self.request(ControlRequest::new(ControlKind::Stop, 0), SHORT_TIMEOUT);
                abort = Some(self.daemon_err(why));
                break;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let run_wall_s = t_run.elapsed().as_secs_f64();
        self.last_end = Some(Instant::now());
        let samples: Vec<npid::controller::Sample> =
            states.iter().map(runlog::state::to_sample).collect();
        let metrics = RunMetrics::compute(&samples, &cfg.metrics_context());
        let tripped = trip.is_some() || stream_trip;
        // A run that ended early without a trip was stopped by someone (a human or the
        // supervisor): its metrics cover part of the protocol, and they meant the joint to stop.
        let t_last = states.last().map_or(0.0, |s| s.t_run_s);
        // (Tolerance: two of the study's periods plus 0.25 s, should the daemon run slower.)
        let tol = 2.0 / cfg.run.rate + 0.25;
        if !tripped && abort.is_none() && t_last + tol < cfg.run.duration {
            abort =
                Some(LiveError::StoppedElsewhere { run_id, t: t_last, duration: cfg.run.duration });
        }
        let trip_text = tripped.then(|| match &trip {
            Some(e) => format!(
                "{}{}: {}",
                e.reason_name().unwrap_or("unknown"),
                if e.value.is_finite() { format!(" (value {})", e.value) } else { String::new() },
                e.detail()
            ),
            None => {
                let r = states.last().and_then(|s| s.trip_reason().ok());
                r.map_or("unknown".into(), |r| r.name().to_string())
            }
        });
        let mut outcome = if let Some(a) = &abort {
            Outcome { metrics: Some(metrics), ..Outcome::fail(format!("live: {a}")) }
        } else {
            score(study, metrics, trip_text)
        };
        outcome.attrs = vec![
            ("live_prefix".into(), Value::str(self.prefix.clone())),
            ("live_joint".into(), Value::str(self.joint.clone())),
            ("live_run_id".into(), Value::Int(run_id as i64)),
            ("live_samples".into(), Value::Int(states.len() as i64)),
            ("live_samples_lost".into(), Value::Int(lost as i64)),
            ("live_precentre_s".into(), Value::Float(precentre_s)),
            ("live_run_wall_s".into(), Value::Float(run_wall_s)),
        ];
        if tripped && abort.is_none() {
            let st = self
                .request(ControlRequest::new(ControlKind::Status, 0), SHORT_TIMEOUT)
                .unwrap_or_else(|_| {
                    ControlResponse::refused(0, RefusalReason::None, RunState::Tripped, "")
                });
            abort = Some(self.tripped_error(&st, trip.as_ref()));
        }
        Ok(Evaluation { outcome, abort })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    fn study(extra: &str) -> Study {
        let dir = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/studies"));
        let text = format!(
            "base = \"../trials/plus-optuna-20260409-t00.toml\"\n[protocol]\nduration = 4.0\n{extra}"
        );
        Study::from_toml_str(&text, "test.toml", dir, "test").unwrap()
    }

    #[test]
    fn the_reference_always_carries_a_finite_duration_and_no_step_for_a_sine() {
        let st = study("[space.alpha]\ntype = \"float\"\nlow = 7.0\nhigh = 9.0\n");
        let spec = reference_spec(&st.base).unwrap();
        assert_eq!(spec.duration_s, 4.0);
        assert_eq!(spec.shape, ReferenceShape::Sine.raw());
        assert_eq!((spec.amplitude_deg, spec.frequency_hz), (10.0, 0.05));
        assert_eq!(spec.step_deg, 0.0);
        assert!(spec.center_deg.is_nan(), "the daemon refuses a per-run centre");
        let mut cfg = st.base.clone();
        for d in [f64::INFINITY, 0.0, -1.0, f64::NAN] {
            cfg.run.duration = d;
            assert!(matches!(reference_spec(&cfg), Err(LiveError::Duration(_))), "{d}");
        }
        cfg.run.duration = 4.0;
        cfg.reference.reference_shape = CfgShape::External;
        assert!(matches!(reference_spec(&cfg), Err(LiveError::Reference(_))));
    }

    #[test]
    fn every_study_parameter_needs_a_param_key() {
        let st = study(
            "[space.k_delta]\ntype = \"float\"\nlow = 0.09\nhigh = 0.14\n[space.max_control]\ntype = \"float\"\nlow = 0.04\nhigh = 0.08\n",
        );
        assert_eq!(param_keys(&st).unwrap(), vec![ParamKey::KDelta, ParamKey::MaxControl]);
        // rbf_nodes sizes the controller's arrays: not a run-time parameter of the daemon.
        let st = study("[space.rbf_nodes]\ntype = \"int\"\nlow = 5\nhigh = 11\n");
        match param_keys(&st) {
            Err(LiveError::NoParamKey { name, key }) => {
                assert_eq!((name.as_str(), key.as_str()), ("rbf_nodes", "npid.rbf_nodes"))
            }
            other => panic!("{other:?}"),
        }
        // The PID baselines' gains have keys too: the matched-baseline study runs live.
        let pid = Study::load(Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../config/studies/stage-a-pid.toml"
        )))
        .unwrap();
        let keys = param_keys(&pid).unwrap();
        for k in [ParamKey::Kp, ParamKey::Ki, ParamKey::Kd] {
            assert!(keys.contains(&k), "{k:?} missing from {keys:?}");
        }
        // An integer travels as its exact float.
        assert_eq!(wire_value(&st, 0, 7.0).unwrap(), 7.0);
    }
}
