//! Samplers with the semantics of Optuna 5.1: `RandomSampler` and `TPESampler` with its 5.x
//! defaults (multivariate, constant liar, n_startup_trials 10, n_ei_candidates 24,
//! gamma(n) = min(ceil(0.1 n), 25), prior weight 1, magic clip on, endpoints off, the ramped
//! default weights). Written from Optuna's documented behaviour and its algorithm; the random
//! streams differ from numpy's, so the numbers differ, the distributions do not.
//!
//! Values are in Optuna's internal representation (floats; ints as floats; categoricals as the
//! choice index), so the same code serves every distribution.

use std::collections::BTreeMap;
use std::f64::consts::{PI, SQRT_2};

use rand::{Rng, RngCore};

use crate::space::Distribution;

/// ln(sqrt(2 pi)).
const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum State {
    Running,
    Complete,
    Pruned,
    Fail,
    Waiting,
}

/// A trial as the sampler sees it.
#[derive(Debug, Clone, PartialEq)]
pub struct Observed {
    pub number: u64,
    pub state: State,
    /// The objective value of a COMPLETE trial (minimised).
    pub value: Option<f64>,
    /// Internal values by parameter name (for RUNNING trials: what has been sampled so far).
    pub params: BTreeMap<String, f64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TpeSettings {
    pub n_startup_trials: usize,
    pub n_ei_candidates: usize,
    pub multivariate: bool,
    pub constant_liar: bool,
    pub prior_weight: f64,
}

impl Default for TpeSettings {
    fn default() -> Self {
        TpeSettings {
            n_startup_trials: 10,
            n_ei_candidates: 24,
            multivariate: true,
            constant_liar: true,
            prior_weight: 1.0,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampler {
    Random,
    Tpe(TpeSettings),
}

/// Optuna's default_gamma: the number of "good" trials among n finished ones.
pub fn default_gamma(n: usize) -> usize {
    (n.div_ceil(10)).min(25)
}

/// Optuna's default_weights: flat for fewer than 25 observations, else a linear ramp from 1/n
/// over the oldest n - 25 and 1 for the newest 25 (observations in trial-number order).
pub fn default_weights(n: usize) -> Vec<f64> {
    if n < 25 {
        return vec![1.0; n];
    }
    let m = n - 25;
    let lo = 1.0 / n as f64;
    let mut w: Vec<f64> = (0..m)
        .map(|i| if m == 1 { lo } else { lo + (1.0 - lo) * i as f64 / (m - 1) as f64 })
        .collect();
    w.extend(std::iter::repeat_n(1.0, 25));
    w
}

/// The sampler's random stream for trial `number` of a study seeded with `seed`: a function of
/// both only, so a serial run with a seed repeats its trial sequence exactly.
pub fn trial_rng(seed: u64, number: u64) -> rand_chacha::ChaCha8Rng {
    use rand::SeedableRng;
    // SplitMix64 finaliser: neighbouring (seed, number) pairs give unrelated streams.
    let mut z = seed ^ number.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    rand_chacha::ChaCha8Rng::seed_from_u64(z ^ (z >> 31))
}

impl Sampler {
    /// Internal values for every parameter of `space` for trial `current` given the study's
    /// other trials.
    pub fn sample(
        &self,
        space: &[(String, Distribution)],
        history: &[Observed],
        current: u64,
        rng: &mut dyn RngCore,
    ) -> Vec<f64> {
        match self {
            Sampler::Random => space.iter().map(|(_, d)| sample_random(d, rng)).collect(),
            Sampler::Tpe(s) => sample_tpe(s, space, history, current, rng),
        }
    }
}

/// Optuna's RandomSampler: uniform in the (log-)transformed range; stepped and int
/// distributions widen the range by half a step each side and round to the grid.
pub fn sample_random(d: &Distribution, rng: &mut dyn RngCore) -> f64 {
    let u: f64 = rng.random();
    match *d {
        Distribution::Categorical { ref choices } => {
            ((u * choices.len() as f64) as usize).min(choices.len() - 1) as f64
        }
        _ => {
            let (low, high, log, step) = numeric(d);
            let (a, b) = adapted_bounds(low, high, log, step);
            let x = a + u * (b - a);
            let x = if log { x.exp() } else { x };
            snap(x, low, high, step)
        }
    }
}

fn numeric(d: &Distribution) -> (f64, f64, bool, f64) {
    match *d {
        Distribution::Float { low, high, log, step } => (low, high, log, step.unwrap_or(0.0)),
        Distribution::Int { low, high, log, step } => (low as f64, high as f64, log, step as f64),
        Distribution::Categorical { .. } => unreachable!("numeric() on a categorical"),
    }
}

/// The kernel's support in the transformed space: +-step/2 for discrete, log for log scales.
fn adapted_bounds(low: f64, high: f64, log: bool, step: f64) -> (f64, f64) {
    let (l, h) = (low - step / 2.0, high + step / 2.0);
    if log {
        (l.ln(), h.ln())
    } else {
        (l, h)
    }
}

/// Onto the step grid (round half to even, as numpy), inside [low, high]; continuous values
/// only need the clamp against rounding at the log/exp boundary.
fn snap(x: f64, low: f64, high: f64, step: f64) -> f64 {
    if step > 0.0 {
        (low + ((x - low) / step).round_ties_even() * step).clamp(low, high)
    } else {
        x.clamp(low, high)
    }
}

fn sample_tpe(
    s: &TpeSettings,
    space: &[(String, Distribution)],
    history: &[Observed],
    current: u64,
    rng: &mut dyn RngCore,
) -> Vec<f64> {
    let finished = history
        .iter()
        .filter(|t| t.number != current && matches!(t.state, State::Complete | State::Pruned))
        .count();
    // Start-up: independent random sampling until enough trials have finished.
    if finished < s.n_startup_trials {
        return space.iter().map(|(_, d)| sample_random(d, rng)).collect();
    }
    let mut out = vec![f64::NAN; space.len()];
    let active: Vec<usize> = (0..space.len()).filter(|&i| !space[i].1.single()).collect();
    for (i, (_, d)) in space.iter().enumerate() {
        if d.single() {
            out[i] = match *d {
                Distribution::Categorical { .. } => 0.0,
                _ => numeric(d).0,
            };
        }
    }
    let groups: Vec<Vec<usize>> =
        if s.multivariate { vec![active] } else { active.into_iter().map(|i| vec![i]).collect() };
    for g in groups {
        if g.is_empty() {
            continue;
        }
        let sub: Vec<(String, Distribution)> = g.iter().map(|&i| space[i].clone()).collect();
        let x = tpe_group(s, &sub, history, current, rng);
        for (k, &i) in g.iter().enumerate() {
            out[i] = x[k];
        }
    }
    out
}

/// One TPE draw over `space` (all dimensions jointly).
fn tpe_group(
    s: &TpeSettings,
    space: &[(String, Distribution)],
    history: &[Observed],
    current: u64,
    rng: &mut dyn RngCore,
) -> Vec<f64> {
    let considered: Vec<&Observed> = history
        .iter()
        .filter(|t| t.number != current)
        .filter(|t| match t.state {
            State::Complete | State::Pruned => true,
            // Constant liar: trials still running count as bad ones, so parallel workers
            // do not all sample the same promising point.
            State::Running => s.constant_liar,
            _ => false,
        })
        .collect();
    let n = considered.iter().filter(|t| t.state != State::Running).count();
    let (below, above) = split(&considered, default_gamma(n));
    let obs = |ts: &[&Observed]| -> Vec<Vec<f64>> {
        ts.iter()
            .filter_map(|t| {
                space
                    .iter()
                    .map(|(name, d)| t.params.get(name).copied().filter(|v| d.contains(*v)))
                    .collect::<Option<Vec<f64>>>()
            })
            .collect()
    };
    let pe_below = Parzen::new(space, &obs(&below), s.prior_weight);
    let pe_above = Parzen::new(space, &obs(&above), s.prior_weight);
    let candidates: Vec<Vec<f64>> =
        (0..s.n_ei_candidates.max(1)).map(|_| pe_below.sample(rng)).collect();
    let mut best = 0;
    let mut best_acq = f64::NEG_INFINITY;
    for (i, c) in candidates.iter().enumerate() {
        let acq = pe_below.log_pdf(c) - pe_above.log_pdf(c);
        // First maximum wins, as numpy's argmax; NaN never wins.
        if acq > best_acq || (i == 0 && acq.is_nan()) {
            best_acq = if acq.is_nan() { f64::NEG_INFINITY } else { acq };
            best = i;
        }
    }
    candidates.into_iter().nth(best).expect("at least one candidate")
}

/// Optuna's _split_trials for one objective: the n_below best COMPLETE trials (then PRUNED ones,
/// here in trial order, as this tuner never prunes) are "below"; the rest and every RUNNING trial
/// are "above"; both in trial-number order.
fn split<'a>(trials: &[&'a Observed], n_below: usize) -> (Vec<&'a Observed>, Vec<&'a Observed>) {
    let mut complete: Vec<&Observed> =
        trials.iter().copied().filter(|t| t.state == State::Complete).collect();
    // Stable sort by value keeps trial order among ties, as Python's sorted().
    complete.sort_by(|a, b| {
        a.value.unwrap_or(f64::INFINITY).total_cmp(&b.value.unwrap_or(f64::INFINITY))
    });
    let k = n_below.min(complete.len());
    let mut below: Vec<&Observed> = complete[..k].to_vec();
    let mut above: Vec<&Observed> = complete[k..].to_vec();
    let mut rest = n_below - k;
    for t in trials.iter().copied().filter(|t| t.state == State::Pruned) {
        if rest > 0 {
            below.push(t);
            rest -= 1;
        } else {
            above.push(t);
        }
    }
    above.extend(trials.iter().copied().filter(|t| t.state == State::Running));
    below.sort_by_key(|t| t.number);
    above.sort_by_key(|t| t.number);
    (below, above)
}

/// One dimension of the Parzen mixture: a kernel per observation plus the prior (last).
#[derive(Debug, Clone)]
enum Kernels {
    Numeric {
        mu: Vec<f64>,
        sigma: Vec<f64>,
        /// ln of each kernel's mass inside the range (its truncation normaliser), computed once:
        /// it does not depend on the point, and it is most of the cost of a density.
        log_norm: Vec<f64>,
        low: f64,
        high: f64,
        log: bool,
        step: f64,
    },
    Categorical {
        weights: Vec<Vec<f64>>,
    },
}

/// A mixture of product distributions (Optuna's _ParzenEstimator, multivariate form).
#[derive(Debug, Clone)]
pub struct Parzen {
    weights: Vec<f64>,
    dims: Vec<Kernels>,
}

impl Parzen {
    pub fn new(space: &[(String, Distribution)], obs: &[Vec<f64>], prior_weight: f64) -> Parzen {
        let n = obs.len();
        let mut weights = if n == 0 {
            vec![1.0]
        } else {
            let mut w = default_weights(n);
            w.push(prior_weight);
            w
        };
        let total: f64 = weights.iter().sum();
        weights.iter_mut().for_each(|w| *w /= total);
        let dims = space
            .iter()
            .enumerate()
            .map(|(j, (_, d))| {
                let col: Vec<f64> = obs.iter().map(|o| o[j]).collect();
                match d {
                    Distribution::Categorical { choices } => {
                        categorical_kernels(&col, choices.len(), prior_weight)
                    }
                    _ => numeric_kernels(&col, d),
                }
            })
            .collect();
        Parzen { weights, dims }
    }

    pub fn sample(&self, rng: &mut dyn RngCore) -> Vec<f64> {
        let k = pick(&self.weights, rng.random());
        self.dims
            .iter()
            .map(|d| match d {
                Kernels::Categorical { weights } => pick(&weights[k], rng.random()) as f64,
                Kernels::Numeric { mu, sigma, low, high, log, step, .. } => {
                    let (al, ah) = adapted_bounds(*low, *high, *log, *step);
                    let (m, s) = (mu[k], sigma[k]);
                    let z = truncnorm::ppf(rng.random(), (al - m) / s, (ah - m) / s);
                    let x = z * s + m;
                    let x = if *log { x.exp() } else { x };
                    snap(x, *low, *high, *step)
                }
            })
            .collect()
    }

    pub fn log_pdf(&self, x: &[f64]) -> f64 {
        let mut per_kernel: Vec<f64> = self.weights.iter().map(|w| w.ln()).collect();
        for (d, &xi) in self.dims.iter().zip(x) {
            match d {
                Kernels::Categorical { weights } => {
                    for (k, acc) in per_kernel.iter_mut().enumerate() {
                        *acc += weights[k][xi as usize].ln();
                    }
                }
                Kernels::Numeric { mu, sigma, log_norm, low, high, log, step } => {
                    let (al, ah) = adapted_bounds(*low, *high, *log, *step);
                    for (k, acc) in per_kernel.iter_mut().enumerate() {
                        let (m, s) = (mu[k], sigma[k]);
                        let norm = log_norm[k];
                        *acc += if *step > 0.0 {
                            // Discrete: the kernel's mass on the grid cell around x.
                            let (l, r) = (xi - step / 2.0, xi + step / 2.0);
                            let (l, r) = if *log { (l.ln(), r.ln()) } else { (l, r) };
                            truncnorm::log_gauss_mass((l - m) / s, (r - m) / s) - norm
                        } else {
                            let xt = if *log { xi.ln() } else { xi };
                            if xt < al || xt > ah {
                                f64::NEG_INFINITY
                            } else {
                                let z = (xt - m) / s;
                                -0.5 * z * z - LN_SQRT_2PI - norm - s.ln()
                            }
                        };
                    }
                }
            }
        }
        log_sum_exp(&per_kernel)
    }
}

fn log_sum_exp(v: &[f64]) -> f64 {
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if m == f64::NEG_INFINITY {
        return f64::NEG_INFINITY;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Index i with cumulative weight up to i at least u (weights sum to 1).
fn pick(w: &[f64], u: f64) -> usize {
    let mut acc = 0.0;
    for (i, x) in w.iter().enumerate() {
        acc += x;
        if u < acc {
            return i;
        }
    }
    w.len() - 1
}

fn categorical_kernels(col: &[f64], n_choices: usize, prior_weight: f64) -> Kernels {
    if col.is_empty() {
        return Kernels::Categorical { weights: vec![vec![1.0 / n_choices as f64; n_choices]] };
    }
    let n_kernels = col.len() + 1;
    let mut weights = vec![vec![prior_weight / n_kernels as f64; n_choices]; n_kernels];
    for (k, &c) in col.iter().enumerate() {
        weights[k][c as usize] += 1.0;
    }
    for row in &mut weights {
        let s: f64 = row.iter().sum();
        if s > 0.0 {
            row.iter_mut().for_each(|x| *x /= s);
        }
    }
    Kernels::Categorical { weights }
}

/// Kernel centres at the observations (transformed), bandwidth the larger gap to a neighbour
/// (the range ends count as neighbours, except that the outermost kernels use their inner gap),
/// clipped to [range / min(100, 1 + n_kernels), range]; the prior sits mid-range with the whole
/// range as its bandwidth.
fn numeric_kernels(col: &[f64], d: &Distribution) -> Kernels {
    let (low, high, log, step) = numeric(d);
    let (lo, hi) = adapted_bounds(low, high, log, step);
    let mut mu: Vec<f64> = col.iter().map(|&x| if log { x.ln() } else { x }).collect();
    let n = mu.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| mu[a].total_cmp(&mu[b]));
    let mut ends = Vec::with_capacity(n + 2);
    ends.push(lo);
    ends.extend(order.iter().map(|&i| mu[i]));
    ends.push(hi);
    let mut sorted_sigma: Vec<f64> =
        (1..=n).map(|i| (ends[i] - ends[i - 1]).max(ends[i + 1] - ends[i])).collect();
    if n >= 2 {
        sorted_sigma[0] = ends[2] - ends[1];
        sorted_sigma[n - 1] = ends[n] - ends[n - 1];
    }
    let range = hi - lo;
    let min_sigma = range / (100.0f64).min(1.0 + (n + 1) as f64);
    let mut sigma = vec![0.0; n];
    for (rank, &i) in order.iter().enumerate() {
        sigma[i] = sorted_sigma[rank].clamp(min_sigma, range);
    }
    mu.push(0.5 * (lo + hi));
    sigma.push(range);
    let log_norm = mu
        .iter()
        .zip(&sigma)
        .map(|(m, s)| truncnorm::log_gauss_mass((lo - m) / s, (hi - m) / s))
        .collect();
    Kernels::Numeric { mu, sigma, log_norm, low, high, log, step }
}

/// The standard normal truncated to [a, b]: log mass and quantile, accurate in the tails (the
/// kernels near a bound of the range put a and b far out).
pub mod truncnorm {
    use super::*;

    /// Phi(a).
    pub fn ndtr(a: f64) -> f64 {
        0.5 * libm::erfc(-a / SQRT_2)
    }

    /// ln Phi(a), without underflow for very negative a (asymptotic series there).
    pub fn log_ndtr(a: f64) -> f64 {
        if a > 6.0 {
            // Phi(a) = 1 - Phi(-a) with Phi(-a) < 1e-9: ln(1 - x) ~ -x.
            return -ndtr(-a);
        }
        if a > -20.0 {
            return ndtr(a).ln();
        }
        // Phi(a) ~ phi(a)/(-a) * (1 - 1/a^2 + 3/a^4 - 15/a^6 + ...), summed to convergence.
        let lead = -0.5 * a * a - (-a).ln() - LN_SQRT_2PI;
        let inv = 1.0 / (a * a);
        let (mut term, mut sum) = (1.0f64, 1.0f64);
        for k in 1..50 {
            let next = -term * (2 * k - 1) as f64 * inv;
            if next.abs() < f64::EPSILON * sum.abs() {
                break;
            }
            term = next;
            sum += term;
        }
        lead + sum.ln()
    }

    /// ln(e^x - e^y) for x >= y.
    fn log_diff(x: f64, y: f64) -> f64 {
        x + (-(y - x).exp()).ln_1p()
    }

    /// ln(Phi(b) - Phi(a)), a <= b, computed on the side of zero where it does not cancel.
    pub fn log_gauss_mass(a: f64, b: f64) -> f64 {
        if b <= 0.0 {
            log_diff(log_ndtr(b), log_ndtr(a))
        } else if a > 0.0 {
            log_diff(log_ndtr(-a), log_ndtr(-b))
        } else {
            (-ndtr(a) - ndtr(-b)).ln_1p()
        }
    }

    /// x with ln Phi(x) = y (y <= 0): a starting point from the tail asymptote or a logistic
    /// approximation, then Newton on ln Phi.
    pub fn ndtri_exp(y: f64) -> f64 {
        if y > -1e-2 {
            // Near Phi = 1 solve for the mirrored point, where ln Phi is not flat.
            return -ndtri_exp_core((-(y.exp_m1())).ln());
        }
        ndtri_exp_core(y)
    }

    fn ndtri_exp_core(z: f64) -> f64 {
        if z == f64::NEG_INFINITY {
            return f64::NEG_INFINITY;
        }
        let mut x = if z < -5.0 {
            -(-2.0 * (z + LN_SQRT_2PI)).sqrt()
        } else {
            -(3.0f64.sqrt() / PI) * (-z).exp_m1().ln()
        };
        for _ in 0..100 {
            let l = log_ndtr(x);
            let log_pdf = -0.5 * x * x - LN_SQRT_2PI;
            let dx = (l - z) * (l - log_pdf).exp();
            x -= dx;
            if dx.abs() < 1e-8 * x.abs() {
                break;
            }
        }
        x
    }

    /// Quantile q in [0, 1) of the standard normal truncated to [a, b].
    pub fn ppf(q: f64, a: f64, b: f64) -> f64 {
        if a == b {
            return f64::NAN;
        }
        if q <= 0.0 {
            return a;
        }
        if q >= 1.0 {
            return b;
        }
        let mass = log_gauss_mass(a, b);
        let lse = |x: f64, y: f64| {
            let m = x.max(y);
            if m == f64::NEG_INFINITY {
                m
            } else {
                m + ((x - m).exp() + (y - m).exp()).ln()
            }
        };
        let x = if a < 0.0 {
            ndtri_exp(lse(log_ndtr(a), q.ln() + mass))
        } else {
            -ndtri_exp(lse(log_ndtr(-b), (-q).ln_1p() + mass))
        };
        x.clamp(a, b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_and_weights_are_optunas() {
        assert_eq!(default_gamma(0), 0);
        assert_eq!(default_gamma(10), 1);
        assert_eq!(default_gamma(11), 2);
        assert_eq!(default_gamma(1000), 25);
        assert_eq!(default_weights(3), vec![1.0; 3]);
        let w = default_weights(30);
        assert_eq!(w.len(), 30);
        assert!((w[0] - 1.0 / 30.0).abs() < 1e-15);
        assert!((w[4] - 1.0).abs() < 1e-15);
        assert!(w[25..].iter().all(|x| *x == 1.0));
    }

    #[test]
    fn truncnorm_matches_closed_forms() {
        use truncnorm::*;
        assert!((ndtr(0.0) - 0.5).abs() < 1e-15);
        // Python: math.log(0.5 * math.erfc(30 / math.sqrt(2))) (erfc does not underflow there).
        assert!((log_ndtr(-30.0) - (-454.321_243_956_343_1)).abs() < 1e-9, "{}", log_ndtr(-30.0));
        assert!((log_ndtr(-25.0) - (-316.639_408_008_020_15)).abs() < 1e-9);
        assert!((log_ndtr(-19.0) - ndtr(-19.0).ln()).abs() < 1e-12);
        // Mass of [-1, 1] = erf(1/sqrt 2).
        assert!((log_gauss_mass(-1.0, 1.0).exp() - 0.682_689_492_137_086).abs() < 1e-12);
        assert!((log_gauss_mass(2.0, 3.0).exp() - (ndtr(3.0) - ndtr(2.0))).abs() < 1e-14);
        for &(a, b) in &[(-1.0, 1.0), (2.0, 8.0), (-9.0, -3.0), (-0.5, 40.0)] {
            for &q in &[0.01, 0.3, 0.5, 0.9, 0.999] {
                let x = ppf(q, a, b);
                let back = (log_gauss_mass(a, x) - log_gauss_mass(a, b)).exp();
                assert!((back - q).abs() < 1e-7, "ppf({q}, {a}, {b}) = {x}, back {back}");
            }
        }
    }
}
