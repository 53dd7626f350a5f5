//! Controller step (ns per joint per cycle) and replay throughput (rows/s).

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use npid::config::{Config, ControllerKind, PhiFormName};
use npid::replay::{replay, Log};
use npid::{Joint, Measurement};
use std::hint::black_box;

fn repo(rel: &str) -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join(rel)
}

fn headline() -> Config {
    Config::load(&repo("config/headline.toml")).unwrap()
}

fn bench_step(c: &mut Criterion) {
    let mut g = c.benchmark_group("step");
    g.throughput(Throughput::Elements(1));
    type Edit = fn(&mut Config);
    let variants: [(&str, Edit); 5] = [
        ("npid_headline", |_| {}),
        ("npid_headline_32_nodes", |c| c.npid.rbf_nodes = npid::rbf::MAX_RBF_NODES),
        ("npid_part_a_vector", |c| c.npid.phi_form = PhiFormName::PaperA),
        ("pid_matched", |c| c.controller.kind = ControllerKind::Pid),
        ("pid_ff", |c| c.controller.kind = ControllerKind::PidFf),
    ];
    for (name, edit) in variants {
        let mut cfg = headline();
        edit(&mut cfg);
        cfg.guard.q_abs_guard_deg = None;
        let mut joint = Joint::new(cfg.to_params());
        let mut k = 0u64;
        g.bench_function(name, |b| {
            b.iter(|| {
                let t = k as f64 / 24.0;
                k += 1;
                let m = Measurement {
                    t,
                    q: 2.44 + 0.1 * (0.3 * t).sin(),
                    qd_raw: 0.03,
                    present_current_raw: None,
                };
                black_box(joint.step(black_box(&m)).unwrap().current.goal_current_raw)
            })
        });
    }
    g.finish();
}

fn bench_replay(c: &mut Criterion) {
    let text = std::fs::read_to_string(repo(
        "../shared/data/companion/data/best_results/raw/nuss_break_c12a_300.csv",
    ))
    .unwrap();
    let log = Log::parse(&text).unwrap();
    let params = headline().to_params();
    let mut g = c.benchmark_group("replay");
    g.throughput(Throughput::Elements(log.rows.len() as u64));
    g.bench_function("headline_1080_rows", |b| {
        b.iter(|| black_box(replay(&params, &log, &[]).unwrap().rows))
    });
    g.bench_function("headline_1080_rows_force_kappa", |b| {
        let force = ["kappa_delta".to_string()];
        b.iter(|| black_box(replay(&params, &log, &force).unwrap().rows))
    });
    g.bench_function("parse_headline_csv", |b| {
        b.iter(|| black_box(Log::parse(&text).unwrap().rows.len()))
    });
    g.finish();
}

criterion_group!(benches, bench_step, bench_replay);
criterion_main!(benches);
