//! A 300 s, 24 Hz headline run in virtual time on the built-in (calibrated) wrist, the whole
//! closed loop (bus codec, controller, plant): goal under 100 ms (issue 9), with the ratio to real time.

use criterion::{criterion_group, criterion_main, Criterion};
use dynamixel::Model;
use npid::config::Config;
use std::time::Duration;

fn bench(c: &mut Criterion) {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/headline.toml");
    let cfg = Config::load(std::path::Path::new(path)).unwrap();
    let plant = lab::sim::fitted_wrist();
    let run =
        || lab::sim::simulate(&cfg, plant.clone(), Model::Xm430W350, 6, 1, 300.0, 136.0).unwrap();
    let r = run();
    println!(
        "one run: {} samples, {:.1} ms wall for 300 s virtual = {:.0}x real time{}",
        r.samples.len(),
        r.wall.as_secs_f64() * 1e3,
        300.0 / r.wall.as_secs_f64(),
        r.trip.as_ref().map_or(String::new(), |t| format!(" (stopped early by a guard trip: {t})"))
    );
    c.bench_function("sim_headline_300s_24hz", |b| b.iter(run));
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10).measurement_time(Duration::from_secs(5));
    targets = bench
}
criterion_main!(benches);
