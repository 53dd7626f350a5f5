//! The twin-first protocol's second half: `npid-tuner confirm` re-runs the K best twin trials of
//! a study on the live backend and reports how well the twin ranked them (Spearman's rho over
//! the trials that completed on both, with every pair listed).
//!
//! The live re-runs are stored as a second study in the same storage (default name
//! `<study>-live`), not as attributes of the twin trials: a study's values must come from one
//! objective for Optuna's samplers (a TPE continuing the twin study would otherwise treat joint
//! measurements as twin values), optuna-dashboard then shows the two side by side, and a live
//! trial keeps its own state, metrics and run attributes. Each live trial names its twin trial
//! (`twin_study`, `twin_trial`, `twin_value` user attributes); running `confirm` again skips the
//! twin trials already confirmed COMPLETE, so an interrupted confirmation resumes.

use std::path::PathBuf;

use crate::journal::{state_name, Journal};
use crate::live::{Live, LiveTarget};
use crate::pyjson::Value;
use crate::runner::{self, trial_attrs, RunError, OWNER_ATTR};
use crate::sampler::State;
use crate::study::Study;

pub struct ConfirmOptions {
    pub top: usize,
    pub study_name: String,
    /// Default: `<study_name>-live`.
    pub live_study: Option<String>,
    pub redis_prefix: String,
    pub target: LiveTarget,
    /// Also write the report as JSON here.
    pub json_out: Option<PathBuf>,
    pub quiet: bool,
}

/// One twin trial and its live re-run.
#[derive(Debug, Clone, PartialEq)]
pub struct Pair {
    pub twin_trial: u64,
    pub twin_value: f64,
    pub live_trial: u64,
    pub live_state: State,
    pub live_value: Option<f64>,
    pub live_reason: Option<String>,
    /// Ranks (1 = best, ties averaged) among the pairs that completed on both; None otherwise.
    pub twin_rank: Option<f64>,
    pub live_rank: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct Report {
    pub twin_study: String,
    pub live_study: String,
    pub k: usize,
    pub pairs: Vec<Pair>,
    /// Spearman's rho over the ranked pairs (None with fewer than two, or a constant side).
    pub spearman: Option<f64>,
}

// One implementation of the rank statistics for the twin check and the tuner.
pub use npid::metrics::{ranks, spearman};

impl Report {
    fn build(twin_study: String, live_study: String, k: usize, mut pairs: Vec<Pair>) -> Report {
        let both: Vec<usize> =
            (0..pairs.len()).filter(|&i| pairs[i].live_value.is_some()).collect();
        let tv: Vec<f64> = both.iter().map(|&i| pairs[i].twin_value).collect();
        let lv: Vec<f64> = both.iter().map(|&i| pairs[i].live_value.unwrap()).collect();
        let (rt, rl) = (ranks(&tv), ranks(&lv));
        for (n, &i) in both.iter().enumerate() {
            pairs[i].twin_rank = Some(rt[n]);
            pairs[i].live_rank = Some(rl[n]);
        }
        let spearman = spearman(&tv, &lv);
        Report { twin_study, live_study, k, pairs, spearman }
    }

    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "twin_study": self.twin_study,
            "live_study": self.live_study,
            "k": self.k,
            "ranked_pairs": self.pairs.iter().filter(|p| p.live_rank.is_some()).count(),
            "spearman": self.spearman,
            "pairs": self.pairs.iter().map(|p| serde_json::json!({
                "twin_trial": p.twin_trial,
                "twin_value": p.twin_value,
                "twin_rank": p.twin_rank,
                "live_trial": p.live_trial,
                "live_state": state_name(p.live_state),
                "live_value": p.live_value,
                "live_rank": p.live_rank,
                "live_reason": p.live_reason,
            })).collect::<Vec<_>>(),
        })
    }

    pub fn to_text(&self) -> String {
        let mut s = format!(
            "twin vs live: top {} of study {} re-run live in {}\n{:>10} {:>14} {:>6}  {:>10} {:<8} {:>14} {:>6}\n",
            self.k, self.twin_study, self.live_study,
            "twin trial", "twin J", "rank", "live trial", "state", "live J", "rank"
        );
        let f = |x: Option<f64>, p: usize| x.map_or("-".to_string(), |v| format!("{v:.p$}"));
        for p in &self.pairs {
            s += &format!(
                "{:>10} {:>14.6} {:>6}  {:>10} {:<8} {:>14} {:>6}{}\n",
                p.twin_trial,
                p.twin_value,
                f(p.twin_rank, 1),
                p.live_trial,
                state_name(p.live_state),
                f(p.live_value, 6),
                f(p.live_rank, 1),
                p.live_reason.as_ref().map_or(String::new(), |r| format!("  ({r})"))
            );
        }
        let n = self.pairs.iter().filter(|p| p.live_rank.is_some()).count();
        s += &match self.spearman {
            Some(r) => format!("Spearman rank agreement: rho = {r:.4} over {n} pairs\n"),
            None => format!(
                "Spearman rank agreement: undefined ({n} pairs completed on both; needs 2 with distinct values)\n"
            ),
        };
        s
    }
}

/// Re-runs the top K twin trials live (resuming an earlier confirmation) and reports.
pub fn confirm(study: &Study, storage: &str, opt: &ConfirmOptions) -> Result<Report, RunError> {
    if opt.top == 0 {
        return Err("--top 0: need at least one trial".into());
    }
    let mut live = Live::attach(&opt.target, study)?;
    let mut j = Journal::open_prefixed(storage, &opt.redis_prefix)?;
    let twin_id = j.study_by_name(&opt.study_name).map(|s| s.id).ok_or_else(|| {
        format!(
            "{storage}: no study named {:?} to confirm (run the twin campaign first)",
            opt.study_name
        )
    })?;
    // The twin's own trials only: imported hardware trials have no twin value to compare.
    let mut top: Vec<(u64, f64, Vec<f64>)> = j
        .study_trials(twin_id)
        .iter()
        .filter(|t| t.state == State::Complete)
        .filter(|t| t.user_attrs.get("source").and_then(Value::as_str) == Some("twin"))
        .filter_map(|t| t.value().filter(|v| !v.is_nan()).map(|v| (t, v)))
        .map(|(t, v)| Ok((t.number, v, runner::trial_internal(study, t)?)))
        .collect::<Result<_, String>>()?;
    if top.is_empty() {
        return Err(
            format!("study {:?} has no COMPLETE twin trial to confirm", opt.study_name).into()
        );
    }
    top.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    top.truncate(opt.top);
    let k = top.len();
    if k < opt.top && !opt.quiet {
        eprintln!("npid-tuner: only {k} COMPLETE twin trials: confirming {k}, not {}", opt.top);
    }

    let live_name = opt.live_study.clone().unwrap_or_else(|| format!("{}-live", opt.study_name));
    if live_name == opt.study_name {
        return Err(format!("--live-study {live_name:?} is the twin study itself").into());
    }
    let live_id = runner::open_study(&mut j, study, &live_name)?;
    let w = j.worker_id(0);
    let key = "npid_tuner:twin_study";
    if j.studies().find(|s| s.id == live_id).is_some_and(|s| !s.user_attrs.contains_key(key)) {
        j.set_study_user_attr(live_id, &w, key, Value::str(opt.study_name.clone()))?;
    }
    let owner = runner::host_pid();
    let space = study.distributions();
    let mut pairs = Vec::new();
    for (n, (twin_trial, twin_value, internal)) in top.iter().enumerate() {
        j.sync()?;
        let done = j.study_trials(live_id).into_iter().find(|t| {
            t.state == State::Complete
                && t.user_attrs.get("twin_study").and_then(Value::as_str)
                    == Some(opt.study_name.as_str())
                && t.user_attrs.get("twin_trial").and_then(Value::as_f64)
                    == Some(*twin_trial as f64)
        });
        if let Some(t) = done {
            if !opt.quiet {
                eprintln!("twin trial #{twin_trial}: already confirmed (live trial #{})", t.number);
            }
            pairs.push(Pair {
                twin_trial: *twin_trial,
                twin_value: *twin_value,
                live_trial: t.number,
                live_state: t.state,
                live_value: t.value(),
                live_reason: t.user_attrs.get("reason").and_then(Value::as_str).map(String::from),
                twin_rank: None,
                live_rank: None,
            });
            continue;
        }
        let (tid, number) =
            j.create_trial(live_id, &w, vec![(OWNER_ATTR.into(), Value::str(owner.clone()))])?;
        let params: Vec<_> =
            space.iter().zip(internal).map(|((nm, d), v)| (nm.clone(), *v, d.clone())).collect();
        j.set_params(tid, &w, &params)?;
        if !opt.quiet {
            eprintln!(
                "confirm {} of {k}: twin trial #{twin_trial} (J {twin_value:.4}) as live trial #{number} on {}/{}",
                n + 1,
                live.prefix(),
                live.joint()
            );
        }
        let ev = live.evaluate(study, internal);
        let mut attrs = trial_attrs("live", &ev.outcome);
        attrs.push(("twin_study".into(), Value::str(opt.study_name.clone())));
        attrs.push(("twin_trial".into(), Value::Int(*twin_trial as i64)));
        attrs.push(("twin_value".into(), Value::Float(*twin_value)));
        let out = ev.outcome;
        j.finish(tid, &w, attrs, vec![], out.state, out.value)?;
        if let Some(e) = ev.abort {
            return Err(e.into());
        }
        pairs.push(Pair {
            twin_trial: *twin_trial,
            twin_value: *twin_value,
            live_trial: number,
            live_state: out.state,
            live_value: if out.state == State::Complete { out.value } else { None },
            live_reason: out.reason,
            twin_rank: None,
            live_rank: None,
        });
    }
    let report = Report::build(opt.study_name.clone(), live_name, k, pairs);
    if let Some(p) = &opt.json_out {
        let text = serde_json::to_string_pretty(&report.to_json()).map_err(|e| e.to_string())?;
        std::fs::write(p, text + "\n").map_err(|e| format!("{}: {e}", p.display()))?;
    }
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranks_average_ties() {
        assert_eq!(ranks(&[3.0, 1.0, 2.0]), vec![3.0, 1.0, 2.0]);
        assert_eq!(ranks(&[1.0, 2.0, 2.0, 5.0]), vec![1.0, 2.5, 2.5, 4.0]);
    }

    #[test]
    fn spearman_matches_known_values() {
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 30.0]), Some(1.0));
        assert_eq!(spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]), Some(-1.0));
        // scipy.stats.spearmanr([1, 2, 3, 4, 5], [2, 1, 4, 3, 5]).statistic == 0.8
        let r = spearman(&[1.0, 2.0, 3.0, 4.0, 5.0], &[2.0, 1.0, 4.0, 3.0, 5.0]).unwrap();
        assert!((r - 0.8).abs() < 1e-12, "{r}");
        // Ties: scipy gives 0.9486832980505138 for ([1, 2, 2, 3], [1, 2, 3, 4]).
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((r - 0.9486832980505138).abs() < 1e-12, "{r}");
        assert_eq!(spearman(&[1.0], &[2.0]), None);
        assert_eq!(spearman(&[1.0, 1.0], &[2.0, 3.0]), None);
    }

    #[test]
    fn report_ranks_only_pairs_complete_on_both() {
        let p = |t: u64, tv: f64, lv: Option<f64>| Pair {
            twin_trial: t,
            twin_value: tv,
            live_trial: t + 100,
            live_state: if lv.is_some() { State::Complete } else { State::Fail },
            live_value: lv,
            live_reason: None,
            twin_rank: None,
            live_rank: None,
        };
        let r = Report::build(
            "s".into(),
            "s-live".into(),
            3,
            vec![p(1, 1.0, Some(5.0)), p(2, 2.0, None), p(3, 3.0, Some(4.0))],
        );
        assert_eq!(r.pairs[1].twin_rank, None);
        assert_eq!((r.pairs[0].twin_rank, r.pairs[0].live_rank), (Some(1.0), Some(2.0)));
        assert_eq!(r.spearman, Some(-1.0));
        let j = r.to_json();
        assert_eq!(j["ranked_pairs"], 2);
        assert_eq!(j["pairs"].as_array().unwrap().len(), 3);
    }
}
