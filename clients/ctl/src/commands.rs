//! One function per subcommand. Arguments are checked (exit 2) before the daemon is contacted.

use std::time::{Duration, Instant};

use ipc::{ControlKind, ControlRequest, ControlResponse};

use crate::cli::{Cli, Command, RunsArgs, StartArgs, StatusArgs};
use crate::daemon::{mono_now_ns, request_id, Daemon, Liveness};
use crate::show::{self, StatusReport};
use crate::{params, runs, watch, Failure};

pub fn run(cli: Cli) -> Result<(), Failure> {
    if !(cli.timeout > 0.0 && cli.timeout.is_finite()) {
        return Err(Failure::usage("--timeout must be a positive number of seconds"));
    }
    let timeout = Duration::from_secs_f64(cli.timeout);
    // Everything that can be wrong with the arguments is found before the daemon is contacted.
    let request = match &cli.command {
        Command::Start(a) => Some(start_request(a)?),
        Command::Set(a) => {
            let mut req = ControlRequest::new(ControlKind::SetParams, request_id());
            params::fill(&mut req, &params::assignments(&a.params)?)?;
            Some(req)
        }
        Command::Stop => Some(ControlRequest::new(ControlKind::Stop, request_id())),
        Command::Arm => Some(ControlRequest::new(ControlKind::Arm, request_id())),
        Command::Disarm => Some(ControlRequest::new(ControlKind::Disarm, request_id())),
        Command::ClearTrip => Some(ControlRequest::new(ControlKind::ClearTrip, request_id())),
        Command::Status(_) | Command::Watch(_) | Command::Runs(_) => None,
    };
    let mut d = Daemon::new(&cli.ipc_prefix, timeout)?;
    match (&cli.command, request) {
        (Command::Status(a), _) => status(&mut d, a),
        (Command::Watch(a), _) => watch::run(&d, a),
        (Command::Runs(a), _) => list_runs(&d, a),
        (_, Some(req)) => {
            let what = req.kind().map_or("request", |k| k.name());
            let r = d.request(req)?;
            answer(what, &r)
        }
        (_, None) => unreachable!("every command builds a request or is handled above"),
    }
}

/// The StartRun of `npidctl start`: the reference options, then `--config`'s tunables, then
/// the `--param` overrides.
pub fn start_request(a: &StartArgs) -> Result<ControlRequest, Failure> {
    let mut p = match &a.config {
        Some(path) => params::from_config(path)?,
        None => Vec::new(),
    };
    params::merge(&mut p, &params::assignments(&a.params)?);
    let mut req = ControlRequest::start_run(request_id(), a.reference());
    params::fill(&mut req, &p)?;
    Ok(req)
}

/// Prints an accepted answer; a refusal is a Failure with exit code 1.
fn answer(what: &str, r: &ControlResponse) -> Result<(), Failure> {
    if r.ok == 1 {
        println!("{}", show::accepted(what, r));
        Ok(())
    } else {
        Err(Failure::refused(show::refused(what, r)))
    }
}

fn status(d: &mut Daemon, a: &StatusArgs) -> Result<(), Failure> {
    if !(a.wait >= 0.0 && a.wait.is_finite()) {
        return Err(Failure::usage("--wait must be a non-negative number of seconds"));
    }
    // Open the streams first, so that samples arrive while the request is in flight.
    let names = d.joints().unwrap_or_default();
    let subs: Vec<(String, Option<ipc::StateSubscriber>)> = names
        .into_iter()
        .map(|n| {
            let s = d.state(&n).ok();
            (n, s)
        })
        .collect();
    let timing = d.timing().ok();
    let hb = d.heartbeat().ok();
    let resp = match d.command(ControlKind::Status) {
        Ok(r) => r,
        Err(e) => {
            if a.json {
                println!(
                    "{}",
                    serde_json::json!({ "prefix": d.prefix, "reachable": false, "error": e.message })
                );
            }
            return Err(e);
        }
    };
    let mut latest: Vec<Option<ipc::State>> = vec![None; subs.len()];
    let mut last_timing = None;
    let mut liveness = Liveness::default();
    let end = Instant::now() + Duration::from_secs_f64(a.wait);
    loop {
        for (i, (_, s)) in subs.iter().enumerate() {
            if let Some(s) = s {
                while let Ok(Some(x)) = s.receive() {
                    latest[i] = Some(*x.payload());
                }
            }
        }
        if let Some(t) = &timing {
            while let Ok(Some(x)) = t.receive() {
                last_timing = Some(*x.payload());
            }
        }
        if let Some(l) = &hb {
            liveness.poll(l);
        }
        let complete = latest.iter().all(Option::is_some)
            && (last_timing.is_some() || timing.is_none())
            && liveness.last.is_some();
        if complete || Instant::now() >= end {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let rep = StatusReport {
        prefix: d.prefix.clone(),
        joints: subs.into_iter().map(|(n, _)| n).zip(latest).collect(),
        response: resp,
        timing: last_timing,
        liveness,
        now_mono_ns: mono_now_ns(),
        now: Instant::now(),
    };
    if a.json {
        let mut v = rep.json();
        v["reachable"] = serde_json::json!(true);
        println!("{}", serde_json::to_string_pretty(&v).expect("JSON serialises"));
    } else {
        print!("{}", rep.text());
    }
    if resp.ok == 1 {
        Ok(())
    } else {
        Err(Failure::refused(show::refused("Status", &resp)))
    }
}

fn list_runs(d: &Daemon, a: &RunsArgs) -> Result<(), Failure> {
    if !(a.wait >= 0.0 && a.wait.is_finite()) {
        return Err(Failure::usage("--wait must be a non-negative number of seconds"));
    }
    let sub = d.lifecycle()?;
    let mut events = Vec::new();
    let end = Instant::now() + Duration::from_secs_f64(a.wait);
    // The history arrives when the daemon next updates its connections (about every 100 ms).
    while Instant::now() < end {
        while let Ok(Some(e)) = sub.receive() {
            events.push(*e.payload());
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    while let Ok(Some(e)) = sub.receive() {
        events.push(*e.payload());
    }
    events.sort_by_key(|e| e.seq);
    let list = runs::fold(&events);
    let now_mono = mono_now_ns();
    let now_unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64());
    if a.json {
        let mut v = serde_json::json!({ "prefix": d.prefix, "runs": runs::runs_json(&list, now_mono, now_unix) });
        if a.events {
            v["events"] = events.iter().map(|e| runs::event_json(e, now_mono, now_unix)).collect();
        }
        println!("{}", serde_json::to_string_pretty(&v).expect("JSON serialises"));
        return Ok(());
    }
    if list.is_empty() {
        println!(
            "no runs in the event history of `{}` ({} events received)",
            d.prefix,
            events.len()
        );
    } else {
        println!("{:>5}  {:<19}  {:>9}  outcome", "run", "started (UTC)", "length");
        for r in &list {
            let started = r.started_ns.map_or_else(
                || "(before history)".to_owned(),
                |t| show::utc(runs::unix_of(t, now_mono, now_unix)),
            );
            let len = r.duration_s().map_or_else(|| "-".to_owned(), |s| format!("{s:.1} s"));
            let mut outcome = r.outcome();
            if !r.end_detail.is_empty() {
                outcome.push_str(&format!(" ({})", r.end_detail));
            }
            println!("{:>5}  {:<19}  {:>9}  {}", r.run_id, started, len, outcome);
            for t in &r.trips {
                let value = if t.value.is_finite() {
                    format!(" value {:.3}", t.value)
                } else {
                    String::new()
                };
                println!(
                    "{:>5}  guard trip {} on joint {}{}: {}",
                    "", t.reason, t.joint, value, t.detail
                );
            }
        }
    }
    if a.events {
        println!();
        for e in &events {
            println!("{}", watch::event_line(e, now_mono));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;
    use ipc::ParamKey;

    fn start(args: &[&str]) -> Result<ControlRequest, Failure> {
        let cli = Cli::try_parse_from(["npidctl", "start"].iter().chain(args)).unwrap();
        let Command::Start(a) = cli.command else { panic!() };
        start_request(&a)
    }

    #[test]
    fn start_sends_the_reference_and_params() {
        let r =
            start(&["--duration", "5", "--amplitude-deg", "5", "--param", "k_delta=0.2"]).unwrap();
        assert_eq!(r.kind(), Ok(ControlKind::StartRun));
        assert_eq!((r.reference.duration_s, r.reference.amplitude_deg), (5.0, 5.0));
        assert_eq!(r.params(), &[ipc::ParamValue::new(ParamKey::KDelta, 0.2)]);
    }

    #[test]
    fn start_from_a_config_sends_its_tunables_and_param_overrides_win() {
        let cfg = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/headline.toml");
        let r = start(&["--config", cfg, "--param", "k_delta=0.2"]).unwrap();
        // Every ParamKey but the five PID gains is in the NPID headline config.
        assert_eq!(r.param_count as usize, ParamKey::ALL.len() - 5);
        let kd: Vec<_> = r.params().iter().filter(|p| p.key == ParamKey::KDelta as u16).collect();
        assert_eq!(kd.len(), 1);
        assert_eq!(kd[0].value, 0.2);
    }

    #[test]
    fn start_with_an_unknown_param_is_a_usage_error() {
        let e = start(&["--param", "k_dleta=1"]).unwrap_err();
        assert_eq!(e.exit, crate::Exit::Usage);
        assert!(e.message.contains("`k_dleta`") && e.message.contains("k_delta"), "{}", e.message);
    }
}
