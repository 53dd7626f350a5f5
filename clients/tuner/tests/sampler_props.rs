//! Sampler properties: every suggestion lies in its distribution (bounds, step grid, integers,
//! choices), a seed fixes the suggestion, start-up is random sampling, the constant liar is the
//! only way RUNNING trials matter, the Parzen densities are normalised, and TPE beats random
//! search on a smooth problem.

use std::collections::BTreeMap;

use proptest::prelude::*;
use tuner::pyjson::Value;
use tuner::sampler::{sample_random, trial_rng, Observed, Parzen, Sampler, State, TpeSettings};
use tuner::space::Distribution;

fn space() -> Vec<(String, Distribution)> {
    vec![
        ("f".into(), Distribution::Float { low: -2.0, high: 3.0, log: false, step: None }),
        ("flog".into(), Distribution::Float { low: 1e-3, high: 10.0, log: true, step: None }),
        (
            "fstep".into(),
            Distribution::Float { low: 0.0, high: 1.0, log: false, step: Some(0.125) },
        ),
        ("i".into(), Distribution::Int { low: -3, high: 7, log: false, step: 1 }),
        ("ilog".into(), Distribution::Int { low: 1, high: 64, log: true, step: 1 }),
        ("istep".into(), Distribution::Int { low: 2, high: 20, log: false, step: 3 }),
        (
            "c".into(),
            Distribution::Categorical {
                choices: vec![Value::str("a"), Value::Int(2), Value::Bool(true)],
            },
        ),
    ]
}

fn history(seed: u64, n: usize, running: usize) -> Vec<Observed> {
    let sp = space();
    let mut out = Vec::new();
    for k in 0..(n + running) {
        let mut rng = trial_rng(seed ^ 0xabc, k as u64);
        let x: Vec<f64> = sp.iter().map(|(_, d)| sample_random(d, &mut rng)).collect();
        let value = x[0] * x[0] + x[3].abs() + x[6];
        out.push(Observed {
            number: k as u64,
            state: if k < n { State::Complete } else { State::Running },
            value: (k < n).then_some(value),
            params: sp.iter().zip(&x).map(|((n, _), v)| (n.clone(), *v)).collect(),
        });
    }
    out
}

fn tpe(multivariate: bool, constant_liar: bool) -> Sampler {
    Sampler::Tpe(TpeSettings { multivariate, constant_liar, ..TpeSettings::default() })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn suggestions_lie_in_their_distributions(seed in any::<u64>(), n in 0usize..40, running in 0usize..4, mv in any::<bool>()) {
        let sp = space();
        let h = history(seed, n, running);
        let current = (n + running) as u64;
        for s in [Sampler::Random, tpe(mv, true)] {
            let x = s.sample(&sp, &h, current, &mut trial_rng(seed, current));
            for ((name, d), v) in sp.iter().zip(&x) {
                prop_assert!(d.contains(*v), "{name} = {v} outside {d:?} ({s:?})");
            }
        }
    }

    #[test]
    fn a_seed_fixes_the_suggestion(seed in any::<u64>(), n in 0usize..30) {
        let sp = space();
        let h = history(seed, n, 1);
        let a = tpe(true, true).sample(&sp, &h, 99, &mut trial_rng(seed, 99));
        let b = tpe(true, true).sample(&sp, &h, 99, &mut trial_rng(seed, 99));
        prop_assert_eq!(a, b);
    }

    #[test]
    fn start_up_trials_are_random_samples(seed in any::<u64>(), n in 0usize..10) {
        let sp = space();
        let h = history(seed, n, 2);
        let a = tpe(true, true).sample(&sp, &h, 50, &mut trial_rng(seed, 50));
        let b = Sampler::Random.sample(&sp, &h, 50, &mut trial_rng(seed, 50));
        prop_assert_eq!(a, b);
    }

    #[test]
    fn without_constant_liar_running_trials_do_not_matter(seed in any::<u64>(), n in 10usize..40) {
        let sp = space();
        let with = history(seed, n, 3);
        let without: Vec<Observed> = with.iter().filter(|t| t.state != State::Running).cloned().collect();
        let a = tpe(true, false).sample(&sp, &with, 60, &mut trial_rng(seed, 60));
        let b = tpe(true, false).sample(&sp, &without, 60, &mut trial_rng(seed, 60));
        prop_assert_eq!(a, b);
    }

    #[test]
    fn parzen_densities_are_normalised(seed in any::<u64>(), n in 0usize..12) {
        let mut rng = trial_rng(seed, 7);
        for d in [
            Distribution::Float { low: -2.0, high: 3.0, log: false, step: None },
            Distribution::Float { low: 0.01, high: 10.0, log: true, step: None },
        ] {
            let obs: Vec<Vec<f64>> = (0..n).map(|_| vec![sample_random(&d, &mut rng)]).collect();
            let pe = Parzen::new(&[("x".into(), d.clone())], &obs, 1.0);
            // Integrate in the transformed coordinate (the density is per unit of it).
            let (lo, hi, log) = match d { Distribution::Float { low, high, log, .. } => (low, high, log), _ => unreachable!() };
            let (a, b) = if log { (lo.ln(), hi.ln()) } else { (lo, hi) };
            let m = 4000;
            let h = (b - a) / m as f64;
            let total: f64 = (0..m).map(|k| {
                let t = a + (k as f64 + 0.5) * h;
                let x = if log { t.exp() } else { t };
                pe.log_pdf(&[x]).exp() * h
            }).sum();
            prop_assert!((total - 1.0).abs() < 2e-3, "{d:?}: integral {total}");
        }
        for d in [
            Distribution::Int { low: 1, high: 40, log: true, step: 1 },
            Distribution::Float { low: 0.0, high: 1.0, log: false, step: Some(0.125) },
        ] {
            let obs: Vec<Vec<f64>> = (0..n).map(|_| vec![sample_random(&d, &mut rng)]).collect();
            let pe = Parzen::new(&[("x".into(), d.clone())], &obs, 1.0);
            let grid: Vec<f64> = match d {
                Distribution::Int { low, high, .. } => (low..=high).map(|v| v as f64).collect(),
                _ => (0..=8).map(|k| k as f64 * 0.125).collect(),
            };
            let total: f64 = grid.iter().map(|x| pe.log_pdf(&[*x]).exp()).sum();
            prop_assert!((total - 1.0).abs() < 1e-9, "{d:?}: mass {total}");
        }
    }
}

#[test]
fn constant_liar_moves_the_next_suggestion_away_from_running_trials() {
    // Twenty finished trials and four RUNNING ones sitting on the best point: with the liar the
    // next suggestion is (on average) farther from that point than without.
    let sp = vec![
        ("x".to_string(), Distribution::Float { low: 0.0, high: 1.0, log: false, step: None }),
        ("y".to_string(), Distribution::Float { low: 0.0, high: 1.0, log: false, step: None }),
    ];
    let (mut d_liar, mut d_plain) = (0.0, 0.0);
    for seed in 0..40u64 {
        let mut h = Vec::new();
        for k in 0..24u64 {
            let mut rng = trial_rng(seed, 1000 + k);
            let (x, y) = if k < 20 {
                (sample_random(&sp[0].1, &mut rng), sample_random(&sp[1].1, &mut rng))
            } else {
                (0.3, 0.3)
            };
            let mut params = BTreeMap::new();
            params.insert("x".to_string(), x);
            params.insert("y".to_string(), y);
            let running = k >= 20;
            h.push(Observed {
                number: k,
                state: if running { State::Running } else { State::Complete },
                value: (!running).then(|| (x - 0.3).powi(2) + (y - 0.3).powi(2)),
                params,
            });
        }
        let dist = |v: &[f64]| ((v[0] - 0.3).powi(2) + (v[1] - 0.3).powi(2)).sqrt();
        d_liar += dist(&tpe(true, true).sample(&sp, &h, 24, &mut trial_rng(seed, 24)));
        d_plain += dist(&tpe(true, false).sample(&sp, &h, 24, &mut trial_rng(seed, 24)));
    }
    assert!(d_liar > d_plain, "liar {d_liar} vs plain {d_plain}");
}

/// Serial optimisation of a smooth 4-D bowl; best value after `n` trials.
fn best_after(s: Sampler, seed: u64, n: u64) -> f64 {
    let sp: Vec<(String, Distribution)> = (0..4)
        .map(|i| {
            (format!("x{i}"), Distribution::Float { low: -1.0, high: 1.0, log: false, step: None })
        })
        .collect();
    let mut h: Vec<Observed> = Vec::new();
    let mut best = f64::INFINITY;
    for k in 0..n {
        let x = s.sample(&sp, &h, k, &mut trial_rng(seed, k));
        let v: f64 = x.iter().enumerate().map(|(i, xi)| (xi - 0.2 * i as f64).powi(2)).sum();
        best = best.min(v);
        h.push(Observed {
            number: k,
            state: State::Complete,
            value: Some(v),
            params: sp.iter().zip(&x).map(|((n, _), v)| (n.clone(), *v)).collect(),
        });
    }
    best
}

#[test]
fn tpe_beats_random_search_on_a_smooth_bowl() {
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let tpe_best = median((0..15).map(|s| best_after(tpe(true, true), s, 60)).collect());
    let rnd_best = median((0..15).map(|s| best_after(Sampler::Random, s, 60)).collect());
    assert!(tpe_best < 0.5 * rnd_best, "TPE median best {tpe_best} vs random {rnd_best}");
}
