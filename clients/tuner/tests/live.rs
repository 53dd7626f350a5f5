//! The live backend and the twin-first protocol against the real binaries: npid-tuner attached
//! to npidd on dxl-sim, with short trials (4 s runs). The "live" joint is a deliberately
//! different plant from the twin's (the wrist's open-loop fit with 0.6x its inertia and 0.6x its
//! viscous friction; the twin uses the calibrated stick-slip wrist), so live metrics cannot be
//! the twin's by accident.
//!
//! Needs the workspace binaries (npidd, dxl-sim, npid-tuner): `cargo build -j 1 -p npidd -p plant
//! -p tuner` first. Outcomes only, with generous timeouts; no wall-clock assertions.

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Mutex;
use std::time::Duration;

use ipc::{ControlKind, ControlRequest, EventKind, RunState};
use system_tests::{
    bin, daemon_config, eventually, prefix, repo, start_npidd, DxlSim, Ipc, Piped, Proc, Scratch,
};
use tuner::journal::{Journal, Trial};
use tuner::pyjson::Value;
use tuner::sampler::State;

const S: Duration = Duration::from_secs(1);
/// The daemon's controller config, and the study's base: the same, as the twin-first protocol
/// intends (the study's fixed parameters are the joint's).
const BASE: &str = "config/trials/plus-optuna-20260409-t00.toml";

/// One joint at a time on this shared 2-core VM: two daemons and two simulators side by side
/// can starve a loop into an overrun trip, which would be a flaky test, not a finding.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// dxl-sim on the variant plant.
fn sim_on_variant(scratch: &Scratch) -> DxlSim {
    // The open-loop fit (no stick-slip), not the twin's calibrated plant: a stand-in joint that
    // tracks smoothly, so these tests check the live pipeline, not the twin's fidelity.
    let plant = std::fs::read_to_string(repo("config/plant/ned3pro-wrist-openloop.toml")).unwrap();
    let mut out = String::new();
    let mut changed = 0;
    for line in plant.lines() {
        let scale = |key: &str| -> Option<String> {
            let v: f64 = line.strip_prefix(key)?.trim().strip_prefix('=')?.trim().parse().ok()?;
            Some(format!("{key} = {:e}", 0.6 * v))
        };
        match scale("reflected_inertia_kg_m2").or_else(|| scale("viscous_friction_n_m_s_per_rad")) {
            Some(l) => {
                changed += 1;
                out += &l;
            }
            None => out += line,
        }
        out.push('\n');
    }
    assert_eq!(changed, 2, "the plant file's keys moved");
    let plant_path = scratch.path("live-plant.toml");
    std::fs::write(&plant_path, out).unwrap();
    let bus = scratch.path("bus.toml");
    std::fs::write(
        &bus,
        format!(
            "baud = 1000000\npace = false\nseed = 1\ninterbyte_timeout_ms = 1.5\n\n[[device]]\nid = 6\nmodel = \"XM430-W350\"\nplant = \"{}\"\ninitial_deg = 140.0\n",
            plant_path.display()
        ),
    )
    .unwrap();
    DxlSim::start_with_bus(scratch, &bus, &[])
}

/// A short Stage-A-like study: 4 s sine runs (0.25 Hz, 5 deg, 0.5 s soft start), 0.5 s
/// cool-down, three of Stage A's parameters (or `space` instead).
fn study(scratch: &Scratch, name: &str, space: Option<&str>) -> PathBuf {
    let default_space = r#"
[space.k_delta]
type = "float"
low = 0.087
high = 0.147

[space.max_control]
type = "float"
low = 0.035
high = 0.087

[space.alpha]
type = "float"
low = 6.8
high = 11.8
"#;
    let text = format!(
        r#"name = "{name}"
base = "{base}"
seed = 3

[protocol]
duration = 4.0
cooldown = 0.5

[protocol.reference]
frequency_hz = 0.25
amplitude_deg = 5.0
soft_start_sec = 0.5
{space}"#,
        base = repo(BASE).display(),
        space = space.unwrap_or(default_space)
    );
    let p = scratch.path(&format!("{name}.toml"));
    std::fs::write(&p, text).unwrap();
    p
}

struct Rig {
    scratch: Scratch,
    sim: DxlSim,
    daemon: Proc,
    prefix: String,
    ipc: Ipc,
}

fn rig(name: &str, joint_extra: &str) -> Rig {
    let scratch = Scratch::new(&format!("tuner-{name}"));
    let sim = sim_on_variant(&scratch);
    let cfg = daemon_config(&scratch, &sim.link, BASE, joint_extra);
    let prefix = prefix(&format!("tuner-{name}"));
    let daemon = start_npidd(&cfg, &prefix, false);
    let ipc = Ipc::connect(&prefix, 20 * S);
    Rig { scratch, sim, daemon, prefix, ipc }
}

impl Rig {
    fn storage(&self) -> String {
        format!("journal:{}", self.scratch.path("journal.log").display())
    }

    fn tuner(&self, args: &[&str]) -> Command {
        let mut c = Command::new(bin("npid-tuner"));
        c.args(args).stdin(Stdio::null());
        c
    }

    fn run_live(&self, study: &Path, trials: usize) -> Command {
        let mut c = self.tuner(&[]);
        c.arg("run").arg(study).args(["--storage", &self.storage(), "--backend", "live"]).args([
            "--ipc-prefix",
            &self.prefix,
            "--trials",
            &trials.to_string(),
        ]);
        c
    }

    fn trials(&self, name: &str) -> Vec<Trial> {
        let j = Journal::open(&self.storage()).unwrap();
        let id = j.study_by_name(name).unwrap_or_else(|| panic!("no study {name}")).id;
        j.study_trials(id).into_iter().cloned().collect()
    }

    fn status(&self) -> ipc::ControlResponse {
        self.ipc.request(ControlRequest::new(ControlKind::Status, 1))
    }
}

fn output(c: &mut Command, timeout: Duration) -> Output {
    let mut child = Piped::spawn(c.stderr(Stdio::piped()));
    let status = child.wait_timeout(timeout).unwrap_or_else(|| panic!("{c:?} did not end"));
    let mut err = String::new();
    use std::io::Read as _;
    child.child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    let mut out = String::new();
    while let Some((l, _)) = child.try_expect("", Duration::from_millis(200)) {
        out += &l;
        out.push('\n');
    }
    Output { status, stdout: out.into_bytes(), stderr: err.into_bytes() }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).to_string()
}

fn attr<'a>(t: &'a Trial, k: &str) -> &'a Value {
    t.user_attrs
        .get(k)
        .unwrap_or_else(|| panic!("trial {} has no {k}: {:?}", t.number, t.user_attrs))
}

fn num(t: &Trial, k: &str) -> f64 {
    attr(t, k).as_f64().unwrap_or_else(|| panic!("{k} is not a number"))
}

fn params_json(t: &Trial) -> String {
    let kv: Vec<String> = t
        .params
        .iter()
        .map(|(k, (v, d))| format!("\"{k}\": {}", d.to_external(*v).to_json()))
        .collect();
    format!("{{{}}}", kv.join(", "))
}

/// Waits for a state sample of a run in progress; its run id.
fn wait_running(rig: &Rig, sub: &ipc::StateSubscriber, timeout: Duration) -> u64 {
    let mut id = None;
    assert!(
        eventually(timeout, || {
            while let Ok(Some(s)) = sub.receive() {
                if s.run_state == RunState::Running as u8 {
                    id = Some(s.run_id);
                }
            }
            id.is_some()
        }),
        "no run started on {}",
        rig.prefix
    );
    id.unwrap()
}

#[test]
fn live_trials_complete_with_metrics_from_the_state_stream() {
    let _g = serial();
    let rig = rig("complete", "");
    let st = study(&rig.scratch, "live-ok", None);
    let out = output(&mut rig.run_live(&st, 2), 120 * S);
    assert!(out.status.success(), "{}\n{}", text(&out.stdout), text(&out.stderr));
    let ts = rig.trials("live-ok");
    assert_eq!(ts.len(), 2);
    let mut run_ids = Vec::new();
    for t in &ts {
        assert_eq!(t.state, State::Complete, "{:?}", t.user_attrs);
        assert_eq!(attr(t, "source").as_str(), Some("live"));
        // The metrics counted exactly the samples of the run received from the stream, none lost.
        let n = num(t, "live_samples");
        assert_eq!(num(t, "samples"), n);
        assert!(n >= 40.0, "{n} samples");
        assert_eq!(num(t, "live_samples_lost"), 0.0);
        assert!(num(t, "mae_deg").is_finite() && t.value().unwrap().is_finite());
        assert_eq!(num(t, "J"), t.value().unwrap(), "no penalty expected in this protocol");
        run_ids.push(num(t, "live_run_id") as u64);
        // The same parameters on the twin give other numbers: the live plant differs.
        let ev = Command::new(bin("npid-tuner"))
            .arg("eval")
            .arg(&st)
            .args(["--params", &params_json(t)])
            .output()
            .unwrap();
        assert!(ev.status.success(), "{}", text(&ev.stderr));
        let twin: serde_json::Value = serde_json::from_slice(&ev.stdout).unwrap();
        let twin_mae = twin["metrics"]["mae_deg"].as_f64().unwrap();
        assert!(
            (twin_mae - num(t, "mae_deg")).abs() > 1e-3,
            "live MAE {} equals the twin's {twin_mae}",
            num(t, "mae_deg")
        );
    }
    assert!(run_ids[0] < run_ids[1], "one daemon run per trial: {run_ids:?}");
    // Each run ended by itself and left the joint safe.
    assert!(eventually(10 * S, || rig.sim.safe_registers(6) == (0, 0, 0)));
    assert_eq!(rig.status().run_state(), Ok(RunState::Stopped));
}

#[test]
fn a_parameter_the_daemon_refuses_is_a_failed_trial_with_its_reason() {
    let _g = serial();
    // The joint's controller has tail_err_full_deg = 1.0 (a daemon override): every threshold
    // the study samples (2..3 deg) is valid in the study's base (full = 4.0) but not on the
    // joint, where the controller's own check needs thresh < full.
    let rig = rig(
        "refuse",
        "[joint.overrides.npid]\ntail_err_thresh_deg = 0.5\ntail_err_full_deg = 1.0\n",
    );
    let space = "\n[space.tail_err_thresh_deg]\ntype = \"float\"\nlow = 2.0\nhigh = 3.0\n";
    let st = study(&rig.scratch, "live-refused", Some(space));
    // A foreign program holds every client slot of the general control service: the tuner's
    // own service still reaches the daemon (the refusal text below is the daemon's).
    let mut hog = Vec::new();
    while let Ok(c) = rig.ipc.client.control_client() {
        hog.push(c);
        assert!(hog.len() <= ipc::qos::CONTROL_MAX_CLIENTS, "no client limit");
    }
    let out = output(&mut rig.run_live(&st, 2), 60 * S);
    assert!(out.status.success(), "refusals end trials, not the campaign: {}", text(&out.stderr));
    let ts = rig.trials("live-refused");
    assert_eq!(ts.len(), 2);
    for t in &ts {
        assert_eq!(t.state, State::Fail);
        let r = attr(t, "reason").as_str().unwrap();
        assert!(
            r.starts_with("daemon refused the run (OutOfEnvelope)")
                && r.contains("tail_err_full_deg"),
            "{r}"
        );
    }
    // Nothing ran (asked on the general service: free it first).
    drop(hog);
    let s = rig.status();
    assert_eq!((s.run_state(), s.run_id), (Ok(RunState::Idle), 0));
}

#[test]
fn a_trip_aborts_the_campaign_with_the_joint_safe() {
    let _g = serial();
    let rig = rig("trip", "");
    let st = study(&rig.scratch, "live-trip", None);
    let sub = rig.ipc.client.state_subscriber("wrist").unwrap();
    let mut tuner = Piped::spawn(rig.run_live(&st, 3).stderr(Stdio::piped()));
    wait_running(&rig, &sub, 60 * S);
    assert_eq!(rig.sim.ctl("fault 6 hwerror 0x20"), "ok");
    let status = tuner.wait_timeout(60 * S).expect("the tuner did not stop after the trip");
    let mut err = String::new();
    use std::io::Read as _;
    tuner.child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert_eq!(status.code(), Some(3), "{err}");
    assert!(err.contains("the joint is tripped (DeviceAlert"), "{err}");
    assert!(err.contains("Torque Enable 0, Goal Current 0"), "{err}");
    // The tripped trial is stored as FAIL; no further trial was started.
    let ts = rig.trials("live-trip");
    assert_eq!(ts.len(), 1, "the campaign went on after the trip");
    assert_eq!(ts[0].state, State::Fail);
    let r = attr(&ts[0], "reason").as_str().unwrap();
    assert!(r.starts_with("guard trip: DeviceAlert"), "{r}");
    // The device is safe, and still tripped: the tuner does not clear trips.
    assert!(
        eventually(10 * S, || rig.sim.safe_registers(6).0 == 0 && rig.sim.safe_registers(6).1 == 0)
    );
    assert_eq!(rig.status().run_state(), Ok(RunState::Tripped));
    // A new campaign refuses to start on a tripped joint, and writes nothing.
    let again = output(&mut rig.run_live(&st, 1), 60 * S);
    assert_eq!(again.status.code(), Some(3), "{}", text(&again.stderr));
    assert_eq!(rig.trials("live-trip").len(), 1);
}

#[test]
fn kill_9_mid_trial_the_run_ends_by_itself_and_resume_fails_the_trial() {
    let _g = serial();
    let rig = rig("kill", "");
    let st = study(&rig.scratch, "live-kill", None);
    let sub = rig.ipc.client.state_subscriber("wrist").unwrap();
    let life = rig.ipc.client.lifecycle_subscriber().unwrap();
    let tuner = Piped::spawn(rig.run_live(&st, 2).stderr(Stdio::null()));
    let run_id = wait_running(&rig, &sub, 60 * S);
    tuner.signal(nix::sys::signal::Signal::SIGKILL);
    drop(tuner);
    // The daemon ends the run at its duration (the tuner only starts finite runs) and makes
    // the joint safe.
    let mut ended = None;
    assert!(eventually(30 * S, || {
        if let Some(e) = rig.ipc.wait_event(&life, EventKind::RunEnded, S) {
            if e.run_id == run_id && e.reason == ipc::TripReason::None as u8 {
                ended = Some(e.value);
            }
        }
        ended.is_some()
    }));
    assert!(ended.unwrap() >= 4.0, "stopped early at t = {:?}", ended);
    assert!(eventually(10 * S, || rig.sim.safe_registers(6) == (0, 0, 0)));
    assert_eq!(rig.status().run_state(), Ok(RunState::Stopped));
    let before = rig.trials("live-kill");
    assert_eq!(before.len(), 1);
    assert_eq!(before[0].state, State::Running, "the killed tuner could not finish its trial");
    // Resume: the interrupted trial is FAIL, the campaign goes on.
    let out = output(&mut rig.run_live(&st, 1), 120 * S);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let ts = rig.trials("live-kill");
    assert_eq!(ts.len(), 2);
    assert_eq!(ts[0].state, State::Fail);
    let r = attr(&ts[0], "fail_reason").as_str().unwrap();
    assert!(r.contains("interrupted"), "{r}");
    assert_eq!(ts[1].state, State::Complete, "{:?}", ts[1].user_attrs);
    assert!(num(&ts[1], "live_run_id") as u64 > run_id);
}

#[test]
fn confirm_reruns_the_top_twin_trials_live_and_reports_rank_agreement() {
    let _g = serial();
    let rig = rig("confirm", "");
    let st = study(&rig.scratch, "twin-first", None);
    let twin = output(
        rig.tuner(&[]).arg("run").arg(&st).args([
            "--storage",
            &rig.storage(),
            "--backend",
            "twin",
            "--trials",
            "6",
            "--workers",
            "1",
            "--quiet",
        ]),
        60 * S,
    );
    assert!(twin.status.success(), "{}", text(&twin.stderr));
    let mut best: Vec<(u64, f64)> = rig
        .trials("twin-first")
        .iter()
        .filter(|t| t.state == State::Complete)
        .map(|t| (t.number, t.value().unwrap()))
        .collect();
    best.sort_by(|a, b| a.1.total_cmp(&b.1));
    assert!(best.len() >= 3, "the twin campaign needs 3 COMPLETE trials: {best:?}");
    let json = rig.scratch.path("confirm.json");
    let mut confirm = rig.tuner(&[]);
    confirm.arg("confirm").arg(&st).args(["--storage", &rig.storage(), "--top", "3"]);
    confirm.args(["--ipc-prefix", &rig.prefix]).arg("--json").arg(&json);
    let out = output(&mut confirm, 180 * S);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert!(stdout.contains("Spearman rank agreement: rho = "), "{stdout}");

    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(rep["live_study"], "twin-first-live");
    let pairs = rep["pairs"].as_array().unwrap();
    let twin_numbers: Vec<u64> = pairs.iter().map(|p| p["twin_trial"].as_u64().unwrap()).collect();
    let expect: Vec<u64> = best[..3].iter().map(|b| b.0).collect();
    assert_eq!(twin_numbers, expect, "the K best twin trials, best first");
    // Every pair's live side is a stored live trial on the joint with those parameters.
    let live = rig.trials("twin-first-live");
    assert_eq!(live.len(), 3);
    let twin_trials = rig.trials("twin-first");
    for p in pairs {
        assert_eq!(p["live_state"], "COMPLETE", "{p}");
        let lt = &live[p["live_trial"].as_u64().unwrap() as usize];
        let tt = &twin_trials[p["twin_trial"].as_u64().unwrap() as usize];
        assert_eq!(attr(lt, "source").as_str(), Some("live"));
        assert_eq!(num(lt, "twin_trial") as u64, tt.number);
        assert_eq!(lt.params, tt.params);
        assert_eq!(Some(p["live_value"].as_f64().unwrap()), lt.value());
    }
    // rho by the no-ties formula 1 - 6 sum d^2 / (n (n^2 - 1)), from the listed ranks.
    let d2: f64 = pairs
        .iter()
        .map(|p| (p["twin_rank"].as_f64().unwrap() - p["live_rank"].as_f64().unwrap()).powi(2))
        .sum();
    let rho = 1.0 - 6.0 * d2 / (3.0 * (9.0 - 1.0));
    assert!((rep["spearman"].as_f64().unwrap() - rho).abs() < 1e-12, "{rep}");
    // The twin ranks are the twin values' order.
    let twin_ranks: Vec<f64> = pairs.iter().map(|p| p["twin_rank"].as_f64().unwrap()).collect();
    assert_eq!(twin_ranks, vec![1.0, 2.0, 3.0]);
    eprintln!("twin vs live (test): {stdout}");

    // Again: every twin trial is already confirmed; nothing new runs.
    let again = output(&mut confirm, 60 * S);
    assert!(again.status.success(), "{}", text(&again.stderr));
    assert_eq!(rig.trials("twin-first-live").len(), 3);
    assert_eq!(text(&again.stdout), stdout, "the same report");
}

#[test]
fn sigterm_mid_trial_stops_the_run_and_fails_the_trial() {
    let _g = serial();
    let rig = rig("sigterm", "");
    let st = study(&rig.scratch, "live-term", None);
    let sub = rig.ipc.client.state_subscriber("wrist").unwrap();
    let life = rig.ipc.client.lifecycle_subscriber().unwrap();
    let mut tuner = Piped::spawn(rig.run_live(&st, 2).stderr(Stdio::null()));
    let run_id = wait_running(&rig, &sub, 60 * S);
    tuner.signal(nix::sys::signal::Signal::SIGTERM);
    let status = tuner.wait_timeout(30 * S).expect("the tuner did not exit on SIGTERM");
    assert_eq!(status.code(), Some(5));
    // It stopped the run (before its 4 s), and the joint is safe.
    let e = rig.ipc.wait_event(&life, EventKind::RunEnded, 10 * S).expect("no RunEnded");
    assert_eq!(e.run_id, run_id);
    assert!(e.value < 4.0, "the run went to its end: t = {}", e.value);
    assert!(eventually(10 * S, || rig.sim.safe_registers(6) == (0, 0, 0)));
    let ts = rig.trials("live-term");
    assert_eq!(ts.len(), 1);
    assert_eq!(ts[0].state, State::Fail);
    let r = attr(&ts[0], "reason").as_str().unwrap();
    assert!(r.contains("interrupted by signal 15"), "{r}");
}

#[test]
fn a_stop_from_another_client_ends_the_campaign() {
    let _g = serial();
    let rig = rig("foreign-stop", "");
    let st = study(&rig.scratch, "live-stopped", None);
    let sub = rig.ipc.client.state_subscriber("wrist").unwrap();
    let mut tuner = Piped::spawn(rig.run_live(&st, 3).stderr(Stdio::null()));
    let run_id = wait_running(&rig, &sub, 60 * S);
    assert_eq!(rig.ipc.request(ControlRequest::new(ControlKind::Stop, 2)).ok, 1);
    let status = tuner.wait_timeout(30 * S).expect("the tuner went on after a foreign Stop");
    assert_eq!(status.code(), Some(5));
    let ts = rig.trials("live-stopped");
    assert_eq!(ts.len(), 1, "no further run after the Stop");
    assert_eq!(ts[0].state, State::Fail);
    let r = attr(&ts[0], "reason").as_str().unwrap();
    assert!(
        r.contains(&format!("run {run_id} ended at t = ")) && r.contains("another client"),
        "{r}"
    );
}

#[test]
fn live_needs_a_daemon_and_one_worker() {
    let _g = serial();
    let scratch = Scratch::new("tuner-attach");
    let st = study(&scratch, "live-absent", None);
    let storage = format!("journal:{}", scratch.path("journal.log").display());
    let run = |extra: &[&str]| {
        let mut c = Command::new(bin("npid-tuner"));
        c.arg("run").arg(&st).args(["--storage", &storage, "--backend", "live", "--trials", "1"]);
        output(c.args(extra), 60 * S)
    };
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("needs --ipc-prefix NAME"), "{}", text(&o.stderr));
    let p = prefix("tuner-absent");
    let o = run(&["--ipc-prefix", &p, "--workers", "2"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("one trial at a time"), "{}", text(&o.stderr));
    let o = run(&["--ipc-prefix", &p]);
    assert_eq!(o.status.code(), Some(4), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains("no npidd serves this prefix"), "{}", text(&o.stderr));
    assert!(!scratch.path("journal.log").exists(), "nothing is written without a daemon");
}

#[test]
fn a_run_in_progress_is_waited_for_not_stopped() {
    let _g = serial();
    let rig = rig("busy", "");
    let st = study(&rig.scratch, "live-busy", None);
    let life = rig.ipc.client.lifecycle_subscriber().unwrap();
    // Someone else's run (3 s), started just before the tuner.
    let mut spec = ipc::ReferenceSpec::default();
    spec.duration_s = 3.0;
    spec.shape = ipc::ReferenceShape::Hold.raw();
    spec.step_deg = 0.0; // npidd checks the configured 40 deg step even for a hold
    let r = rig.ipc.request(ControlRequest::start_run(5, spec));
    assert_eq!(r.ok, 1, "{}", r.detail());
    let foreign = r.run_id;
    let out = output(&mut rig.run_live(&st, 1), 120 * S);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains(&format!("a run (id {foreign}) is in progress")),
        "{}",
        text(&out.stderr)
    );
    let e = rig.ipc.wait_event(&life, EventKind::RunEnded, 10 * S).expect("no RunEnded");
    assert_eq!(e.run_id, foreign);
    assert!(e.value >= 3.0, "the tuner stopped someone else's run at t = {}", e.value);
    let ts = rig.trials("live-busy");
    assert_eq!(ts[0].state, State::Complete, "{:?}", ts[0].user_attrs);
    assert_eq!(num(&ts[0], "live_run_id") as u64, foreign + 1);
}

#[test]
fn the_daemon_going_away_mid_trial_fails_the_trial_and_stops_the_campaign() {
    let _g = serial();
    let mut rig = rig("daemon-gone", "");
    let st = study(&rig.scratch, "live-gone", None);
    let sub = rig.ipc.client.state_subscriber("wrist").unwrap();
    let mut tuner = Piped::spawn(rig.run_live(&st, 3).stderr(Stdio::piped()));
    wait_running(&rig, &sub, 60 * S);
    rig.daemon.0.kill().unwrap();
    rig.daemon.0.wait().unwrap();
    let status = tuner.wait_timeout(60 * S).expect("the tuner did not notice");
    let mut err = String::new();
    use std::io::Read as _;
    tuner.child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert_eq!(status.code(), Some(4), "{err}");
    assert!(err.contains("no state sample of joint wrist"), "{err}");
    let ts = rig.trials("live-gone");
    assert_eq!(ts.len(), 1, "no trial after the daemon went away");
    assert_eq!(ts[0].state, State::Fail);
    let r = attr(&ts[0], "reason").as_str().unwrap();
    assert!(r.contains("no state sample"), "{r}");
}
