//! Campaigns end to end on short twin trials (3 s of virtual time): serial reproducibility,
//! resume, parallel workers, the budget flags, eval/export/import/plot through the binary.

use std::path::{Path, PathBuf};
use std::process::Command;

use tuner::journal::Journal;
use tuner::pyjson::Value;
use tuner::runner::{self, RunOptions};
use tuner::sampler::State;
use tuner::study::Study;

fn repo() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).canonicalize().unwrap()
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("npid-tuner-campaign-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Stage A's space with 3 s trials (and optionally another zeta growth limit line), in `dir`.
fn short_study(dir: &Path, zeta_growth_line: &str) -> PathBuf {
    let text = std::fs::read_to_string(repo().join("config/studies/stage-a.toml")).unwrap();
    let text = text
        .replace("base = \"../trials/", &format!("base = \"{}/config/trials/", repo().display()))
        .replace("duration = 60.0", "duration = 3.0")
        .replace(
            "zeta_growth_max = 0.18",
            if zeta_growth_line.is_empty() { "zeta_growth_max = 0.18" } else { zeta_growth_line },
        );
    let p = dir.join("short.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn opts(trials: usize, workers: usize, seed: u64) -> RunOptions {
    RunOptions {
        backend: tuner::runner::BackendChoice::Twin,
        workers,
        trials,
        max_trials: None,
        seed,
        study_name: "stage-a".into(),
        quiet: true,
        redis_prefix: String::new(),
    }
}

fn params_sequence(url: &str) -> Vec<Vec<(String, f64)>> {
    let j = Journal::open(url).unwrap();
    let id = j.study_by_name("stage-a").unwrap().id;
    j.study_trials(id)
        .iter()
        .map(|t| t.params.iter().map(|(k, (v, _))| (k.clone(), *v)).collect())
        .collect()
}

#[test]
fn a_seed_gives_the_same_trial_sequence_in_serial_mode() {
    let d = tmpdir("serial");
    let st = Study::load(&short_study(&d, "")).unwrap();
    let urls: Vec<String> =
        (0..3).map(|k| format!("journal:{}", d.join(format!("{k}.log")).display())).collect();
    runner::run(&st, &urls[0], &opts(13, 1, 5)).unwrap();
    runner::run(&st, &urls[1], &opts(13, 1, 5)).unwrap();
    runner::run(&st, &urls[2], &opts(13, 1, 6)).unwrap();
    let (a, b, c) =
        (params_sequence(&urls[0]), params_sequence(&urls[1]), params_sequence(&urls[2]));
    assert_eq!(a.len(), 13);
    assert_eq!(a, b, "same seed, same sequence (including the TPE trials 10..12)");
    assert_ne!(a, c);
}

#[test]
fn run_again_continues_the_study_and_fails_a_dead_process_trial() {
    let d = tmpdir("resume");
    let st = Study::load(&short_study(&d, "")).unwrap();
    let url = format!("journal:{}", d.join("j.log").display());
    runner::run(&st, &url, &opts(4, 2, 1)).unwrap();
    // A trial left RUNNING by a tuner process on this host that no longer exists.
    let mut child = Command::new("true").spawn().unwrap();
    let dead_pid = child.id();
    child.wait().unwrap();
    let host = {
        let j = Journal::open(&url).unwrap();
        let owner = j.trials[0].system_attrs[runner::OWNER_ATTR].as_str().unwrap().to_string();
        owner.rsplit_once(':').unwrap().0.to_string()
    };
    let mut j = Journal::open(&url).unwrap();
    let w = j.worker_id(9);
    let sid = j.study_by_name("stage-a").unwrap().id;
    let (_, orphan_number) = j
        .create_trial(
            sid,
            &w,
            vec![(runner::OWNER_ATTR.into(), Value::str(format!("{host}:{dead_pid}")))],
        )
        .unwrap();
    drop(j);
    let sum = runner::run(&st, &url, &opts(3, 1, 1)).unwrap();
    assert_eq!(sum.finished, 3);
    let j = Journal::open(&url).unwrap();
    let ts = j.study_trials(sid);
    let numbers: Vec<u64> = ts.iter().map(|t| t.number).collect();
    assert_eq!(numbers, (0..8).collect::<Vec<u64>>());
    let o = ts.iter().find(|t| t.number == orphan_number).unwrap();
    assert_eq!(o.state, State::Fail);
    assert!(o.user_attrs["fail_reason"].as_str().unwrap().contains("interrupted"));
    assert!(ts.iter().all(|t| t.state != State::Running));
}

#[test]
fn parallel_workers_and_the_budget_flags() {
    let d = tmpdir("parallel");
    let st = Study::load(&short_study(&d, "")).unwrap();
    let url = format!("journal:{}", d.join("j.log").display());
    let sum = runner::run(&st, &url, &opts(12, 3, 2)).unwrap();
    assert_eq!(sum.finished, 12);
    let mut o = opts(50, 2, 2);
    o.max_trials = Some(15);
    let sum = runner::run(&st, &url, &o).unwrap();
    assert_eq!(sum.finished, 3, "--max-trials caps the study's total");
    let j = Journal::open(&url).unwrap();
    let sid = j.study_by_name("stage-a").unwrap().id;
    let ts = j.study_trials(sid);
    assert_eq!(ts.len(), 15);
    for t in &ts {
        assert_eq!(t.params.len(), 8, "trial {} has all parameters", t.number);
        assert_eq!(t.user_attrs["source"].as_str(), Some("twin"));
        if t.state == State::Complete {
            assert!(t.user_attrs.contains_key("mae_deg"));
        }
    }
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_npid-tuner"));
    c.current_dir(repo());
    c
}

const ARCHIVE_BEST: &str = r#"{"alpha": 7.107283546801352, "gamma_adapt": 8.718750040256664, "gamma_link": 1.1879006338141924, "k_delta": 0.12971991539791272, "max_control": 0.042433953214524096, "sigma_mod": 0.24607088245242262, "zeta_leak": 0.010567642563572947, "zeta_soft": 0.9619387395137518}"#;

#[test]
fn eval_prints_one_json_object_even_when_penalised() {
    let d = tmpdir("eval");
    let ok = bin()
        .args(["eval", short_study(&d, "").to_str().unwrap(), "--params", ARCHIVE_BEST])
        .output()
        .unwrap();
    assert!(ok.status.success(), "{}", String::from_utf8_lossy(&ok.stderr));
    let v: serde_json::Value = serde_json::from_slice(&ok.stdout).unwrap();
    assert_eq!(v["state"], "COMPLETE");
    assert!(v["J"].as_f64().unwrap() < 1e5);
    // The lower bound of sigma_mod is the archive's value to the last digit: it must be inside.
    // (Checked on the text: serde_json's default float parser is not exact to the last bit.)
    assert!(String::from_utf8_lossy(&ok.stdout).contains(r#""sigma_mod":0.24607088245242262"#));
    for k in
        ["mae_deg", "rmse_deg", "p95_deg", "max_deg", "u_sat_ratio", "zeta_growth", "span_ratio"]
    {
        assert!(v["metrics"][k].is_number(), "{k}");
    }
    // Any zeta growth exceeds a zero limit: the archive's penalty, still exit 0.
    let d2 = tmpdir("eval-pen");
    let pen = bin()
        .args([
            "eval",
            short_study(&d2, "zeta_growth_max = 0.0").to_str().unwrap(),
            "--params",
            ARCHIVE_BEST,
        ])
        .output()
        .unwrap();
    assert!(pen.status.success());
    let p: serde_json::Value = serde_json::from_slice(&pen.stdout).unwrap();
    let j = p["J"].as_f64().unwrap();
    let growth = p["metrics"]["zeta_growth"].as_f64().unwrap();
    assert!((j - (1e6 + 100.0 * growth)).abs() < 1e-6, "J {j}, growth {growth}");
    assert!(p["reason"].as_str().unwrap().contains("penalised"));
    // Outside the space: refused, naming the parameter.
    let bad = ARCHIVE_BEST.replace("7.107283546801352", "99.0");
    let out = bin()
        .args(["eval", short_study(&d, "").to_str().unwrap(), "--params", &bad])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("alpha = 99.0 is outside"));
}

#[test]
fn import_export_and_plots() {
    let d = tmpdir("import");
    let study = short_study(&d, "");
    let url = format!("journal:{}", d.join("j.log").display());
    let archive = repo().join(
        "../shared/data/companion/data/optuna_trials/nussbaum_plus_optuna_20260409_trials.csv",
    );
    let out = bin()
        .args([
            "import",
            study.to_str().unwrap(),
            "--storage",
            &url,
            "--archive",
            archive.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let j = Journal::open(&url).unwrap();
    let sid = j.study_by_name("stage-a").unwrap().id;
    let ts = j.study_trials(sid);
    assert_eq!(ts.len(), 24);
    assert!(
        ts.iter()
            .all(|t| t.state == State::Complete
                && t.user_attrs["source"].as_str() == Some("hardware"))
    );
    let t22 = ts.iter().find(|t| t.user_attrs["archive_trial"].as_i64() == Some(22)).unwrap();
    assert_eq!(t22.value(), Some(7.128991840856126));
    assert_eq!(t22.user_attrs["mae_deg"].as_f64(), Some(1.292056730560464));
    // The best archived trial exports as a config that npid sim loads, with its parameters.
    let cfg_path = d.join("best.toml");
    let out = bin()
        .args([
            "export",
            study.to_str().unwrap(),
            "--storage",
            &url,
            "--out",
            cfg_path.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let cfg = npid::config::Config::load(&cfg_path).unwrap();
    assert_eq!(cfg.npid.alpha, 7.107283546801352);
    assert_eq!(cfg.npid.zeta_soft, 0.9619387395137518);
    let out = bin()
        .args([
            "plot",
            study.to_str().unwrap(),
            "--storage",
            &url,
            "--out",
            d.join("plots").to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    for f in ["history.png", "history.svg", "params.png", "params.svg"] {
        let b = std::fs::read(d.join("plots").join(f)).unwrap();
        assert!(b.len() > 1000, "{f}");
    }
    assert!(std::fs::read(d.join("plots/history.png")).unwrap().starts_with(b"\x89PNG"));
    // A space that excludes archived values refuses the import and stores nothing.
    let narrow =
        std::fs::read_to_string(&study).unwrap().replace("high = 11.825151877782815", "high = 9.0");
    let np = d.join("narrow.toml");
    std::fs::write(&np, narrow).unwrap();
    let url2 = format!("journal:{}", d.join("j2.log").display());
    let out = bin()
        .args([
            "import",
            np.to_str().unwrap(),
            "--storage",
            &url2,
            "--archive",
            archive.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("alpha") && err.contains("outside the study's space"), "{err}");
    let j2 = Journal::open(&url2).unwrap();
    assert!(j2.trials.is_empty());
}

#[test]
fn a_study_that_maximises_is_not_continued() {
    let d = tmpdir("maximise");
    let st = Study::load(&short_study(&d, "")).unwrap();
    let p = d.join("j.log");
    std::fs::write(
        &p,
        "{\"op_code\":0,\"worker_id\":\"w\",\"study_name\":\"stage-a\",\"directions\":[2]}\n",
    )
    .unwrap();
    let e = runner::run(&st, &format!("journal:{}", p.display()), &opts(1, 1, 1))
        .unwrap_err()
        .to_string();
    assert!(e.contains("directions [2]") && e.contains("minimisation"), "{e}");
}

#[test]
fn an_incompatible_stored_distribution_is_refused() {
    let d = tmpdir("incompatible");
    let st = Study::load(&short_study(&d, "")).unwrap();
    let url = format!("journal:{}", d.join("j.log").display());
    let mut j = Journal::open(&url).unwrap();
    let w = j.worker_id(0);
    let sid = j.create_study("stage-a", &w).unwrap();
    // alpha stored on a log scale by someone else.
    let log_alpha =
        tuner::space::Distribution::Float { low: 6.0, high: 12.0, log: true, step: None };
    j.create_finished_trial(
        sid,
        &w,
        State::Complete,
        Some(3.0),
        &[("alpha".into(), 7.0, log_alpha)],
        vec![],
        vec![],
    )
    .unwrap();
    drop(j);
    let e = runner::run(&st, &url, &opts(1, 1, 1)).unwrap_err().to_string();
    assert!(e.contains("alpha") && e.contains("\"log\": true"), "{e}");
}
