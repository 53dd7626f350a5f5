//! The journal file backend: Optuna's torn-line and garbled-line rules, the symlink lock, and
//! replay of what we write.

use std::io::Write;
use std::time::{Duration, Instant};

use tuner::journal::{Backend, FileBackend, Journal, StorageError};
use tuner::pyjson::Value;
use tuner::sampler::State;
use tuner::space::Distribution;

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("npid-tuner-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d.join("journal.log")
}

const STUDY: &str = r#"{"op_code":0,"worker_id":"w","study_name":"s","directions":[1]}"#;

#[test]
fn torn_last_line_is_ignored_until_completed() {
    let p = tmp("torn");
    std::fs::write(
        &p,
        format!("{STUDY}\n{{\"op_code\":4,\"worker_id\":\"w\",\"study_id\":0,\"datetime_st"),
    )
    .unwrap();
    let mut j = Journal::open(&format!("journal:{}", p.display())).unwrap();
    assert_eq!(j.study_by_name("s").map(|s| s.id), Some(0));
    assert_eq!(j.trials.len(), 0);
    // The writer finishes its line: the next sync sees the trial.
    let mut f = std::fs::OpenOptions::new().append(true).open(&p).unwrap();
    f.write_all(b"art\":null}\n").unwrap();
    j.sync().unwrap();
    assert_eq!(j.trials.len(), 1);
    assert_eq!(j.trials[0].state, State::Running);
}

#[test]
fn garbled_middle_line_is_an_error_naming_it() {
    let p = tmp("garbled");
    std::fs::write(&p, format!("{STUDY}\n{{\"op_code\":4,,}}\n{STUDY}\n")).unwrap();
    let e = Journal::open(&format!("journal:{}", p.display())).err().expect("must fail");
    assert!(matches!(e, StorageError::Garbled { line: 2, .. }), "{e}");
    assert!(e.to_string().contains("line 2"), "{e}");
    // As the last line it may still be in progress: ignored, as Optuna does.
    std::fs::write(&p, format!("{STUDY}\n{{\"op_code\":4,,}}\n")).unwrap();
    assert!(Journal::open(&format!("journal:{}", p.display())).is_ok());
}

#[test]
fn records_round_trip_with_non_finite_values_and_one_key_per_attr() {
    let p = tmp("roundtrip");
    let url = format!("journal:{}", p.display());
    let mut j = Journal::open(&url).unwrap();
    let w = j.worker_id(0);
    let sid = j.create_study("s", &w).unwrap();
    assert_eq!(j.create_study("s", &w).unwrap(), sid, "load_if_exists");
    let (tid, number) = j.create_trial(sid, &w, vec![]).unwrap();
    assert_eq!((tid, number), (0, 0));
    let d = Distribution::Float { low: 0.0, high: 1.0, log: false, step: None };
    j.set_params(tid, &w, &[("x".into(), 0.25, d.clone())]).unwrap();
    j.finish(
        tid,
        &w,
        vec![("a".into(), Value::Float(f64::NAN)), ("b".into(), Value::Float(f64::INFINITY))],
        vec![],
        State::Complete,
        Some(f64::INFINITY),
    )
    .unwrap();
    let text = std::fs::read_to_string(&p).unwrap();
    assert!(text.contains(r#""user_attr":{"a":NaN}"#), "{text}");
    assert!(text.contains(r#""values":[Infinity]"#), "{text}");
    // A fresh reader rebuilds the same state.
    let j2 = Journal::open(&url).unwrap();
    let t = &j2.trials[0];
    assert_eq!(t.state, State::Complete);
    assert_eq!(t.value(), Some(f64::INFINITY));
    assert_eq!(t.params["x"], (0.25, d));
    assert!(t.user_attrs["a"].as_f64().unwrap().is_nan());
    // A finished trial cannot be changed (Optuna skips such records).
    let mut j3 = Journal::open(&url).unwrap();
    let w3 = j3.worker_id(0);
    j3.finish(tid, &w3, vec![], vec![], State::Fail, None).unwrap();
    assert_eq!(j3.trials[0].state, State::Complete);
}

#[test]
fn trial_ids_count_over_studies_and_numbers_within_one() {
    let p = tmp("ids");
    let mut j = Journal::open(&format!("journal:{}", p.display())).unwrap();
    let w = j.worker_id(0);
    let a = j.create_study("a", &w).unwrap();
    let b = j.create_study("b", &w).unwrap();
    assert_eq!(j.create_trial(a, &w, vec![]).unwrap(), (0, 0));
    assert_eq!(j.create_trial(b, &w, vec![]).unwrap(), (1, 0));
    assert_eq!(j.create_trial(a, &w, vec![]).unwrap(), (2, 1));
}

#[test]
fn a_held_lock_blocks_writers_until_released() {
    let p = tmp("lock");
    let mut b = FileBackend::open(&p).unwrap();
    let lock = p.with_file_name("journal.log.lock");
    std::os::unix::fs::symlink(&p, &lock).unwrap();
    let l2 = lock.clone();
    let releaser = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(300));
        std::fs::remove_file(&l2).unwrap();
    });
    let t0 = Instant::now();
    b.append(&[tuner::pyjson::parse(STUDY).unwrap()]).unwrap();
    assert!(t0.elapsed() >= Duration::from_millis(250), "appended while the lock was held");
    releaser.join().unwrap();
    assert!(!lock.exists() && std::fs::symlink_metadata(&lock).is_err(), "lock left behind");
    // Release renames, then unlinks: nothing named *.rename is left either.
    let left: Vec<_> = std::fs::read_dir(p.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .collect();
    assert_eq!(left, vec!["journal.log".to_string()]);
    assert_eq!(b.read_from(0).unwrap().len(), 1);
}

#[test]
fn a_stale_lock_is_broken_after_the_grace_period() {
    let p = tmp("stale");
    let mut b = FileBackend::open(&p).unwrap().with_grace(Duration::from_millis(500));
    let lock = p.with_file_name("journal.log.lock");
    std::os::unix::fs::symlink(&p, &lock).unwrap();
    let t0 = Instant::now();
    b.append(&[tuner::pyjson::parse(STUDY).unwrap()]).unwrap();
    assert!(t0.elapsed() >= Duration::from_millis(500));
    assert!(std::fs::symlink_metadata(&lock).is_err());
}

#[test]
fn bad_storage_urls_are_refused() {
    for (url, want) in [
        ("sqlite:///x.db", "journal:PATH"),
        ("journal:", "file path"),
        ("redis://127.0.0.1:1", "cannot connect"),
        ("redis://127.0.0.1:port", "not a number"),
        ("rediss://h:1", "no TLS"),
    ] {
        let e = Journal::open(url).err().expect(url).to_string();
        assert!(e.contains(want), "{url}: {e}");
    }
}
