//! The controller's long-run check (issue 8, "24 h in virtual time for the controller state: no
//! drift, no NaN"): the headline controller on the virtual plant for HOURS of virtual time, with
//! the closed loop of `npid sim` (lab::sim): the daemon's bus cycle (one Sync Read of the present
//! block, the controller step, one Goal Current write through the real codec and master), then
//! the plant advances by 1/rate.
//!
//! Why an example of clients/lab and not `npid sim --duration 86400`: `lab::sim::simulate` keeps
//! every sample for the CSV and the metrics (about 0.5 kB each, so 1 GB for 2,073,600 cycles);
//! this program keeps per-hour statistics only. And an example, not a bench or a test: it takes
//! tens of seconds to minutes and is a benchmark in the sense of ops/bench (run by hand, never in
//! CI); examples are built by `--all-targets` (so it cannot rot) but never run by `cargo test`.
//!
//! ```text
//! cargo run --release -p lab --example soak_virtual -- [--config config/headline.toml]
//!     [--hours 24] [--seed 1] [--json OUT.json]
//! ```
//!
//! Output: one line per virtual hour (MAE of e, zeta and |psi_hat| mean/min/max, saturation
//! share, the largest |goal current|), then the drift lines (hour 1 vs hour N, and hour 2 vs
//! hour N since hour 1 holds the adaptation transient; the least-squares slope of the hourly
//! means over hours 2..N), the count of non-finite values in the controller state, and the wall
//! time. Exit 1 if any state value was NaN/inf, a guard tripped, or the bus failed.

use std::error::Error;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use dynamixel::control_table::{addr, PRESENT_BLOCK};
use dynamixel::sequence::{self, CurrentMode, Precentre};
use dynamixel::units::PresentBlock;
use dynamixel::{Master, Model};
use npid::config::Config;
use npid::{Joint as Controller, Measurement, Sample};
use plant::virtual_time::{Advance, VirtualBus, VirtualPort};
use plant::{Bus, Device, Joint};

struct Args {
    config: PathBuf,
    hours: f64,
    seed: u64,
    json: Option<PathBuf>,
}

fn args() -> Result<Args, String> {
    let mut a = Args {
        config: PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/headline.toml")),
        hours: 24.0,
        seed: 1,
        json: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut v = || it.next().ok_or_else(|| format!("{k}: needs a value"));
        match k.as_str() {
            "--config" => a.config = PathBuf::from(v()?),
            "--hours" => a.hours = v()?.parse().map_err(|e| format!("--hours: {e}"))?,
            "--seed" => a.seed = v()?.parse().map_err(|e| format!("--seed: {e}"))?,
            "--json" => a.json = Some(PathBuf::from(v()?)),
            _ => return Err(format!("unknown argument {k}; see the file's header")),
        }
    }
    if !(a.hours.is_finite() && a.hours > 0.0 && a.hours <= 240.0) {
        return Err(format!("--hours {}: outside (0, 240]", a.hours));
    }
    Ok(a)
}

/// Running statistics of one quantity over one window.
#[derive(Clone, Copy)]
struct Stat {
    n: u64,
    sum: f64,
    min: f64,
    max: f64,
}

impl Default for Stat {
    fn default() -> Self {
        Stat { n: 0, sum: 0.0, min: f64::INFINITY, max: f64::NEG_INFINITY }
    }
}

impl Stat {
    fn add(&mut self, v: f64) {
        self.n += 1;
        self.sum += v;
        self.min = self.min.min(v);
        self.max = self.max.max(v);
    }
    fn mean(&self) -> f64 {
        self.sum / self.n.max(1) as f64
    }
}

#[derive(Clone, Copy, Default)]
struct Window {
    abs_e_deg: Stat,
    zeta: Stat,
    psi_norm: Stat,
    abs_goal: Stat,
    saturated: u64,
}

/// Every number of the controller's state and output that must stay finite. The controller
/// checks its inputs, not its own state: a NaN that crept into zeta or psi_hat would give a NaN
/// command that the deployment layer's clamp turns into a rail (NaN.clamp is NaN; f64::max picks
/// the other operand), so it is looked for here directly.
fn non_finite(s: &Sample) -> usize {
    let l = &s.law;
    let e = &s.errors;
    let c = &s.current;
    let scalars = [
        l.kappa_delta,
        l.nussbaum_n,
        l.zeta,
        l.zeta_dot,
        l.u_aux,
        l.u_fric,
        l.tail_activation,
        l.u_raw,
        l.u_cmd,
        l.psi_hat_norm,
        e.qd_f,
        e.q_pred,
        e.e,
        e.e_dot,
        e.e_int,
        e.psi,
        e.psi_dot,
        c.current_from_u_raw,
        c.target_raw,
        c.goal_current_raw,
        s.reference.q_ref,
        s.reference.qd_ref,
    ];
    scalars.iter().chain(l.psi_hat().iter()).filter(|v| !v.is_finite()).count()
}

struct Outcome {
    hours: Vec<Window>,
    cycles: u64,
    non_finite: u64,
    first_non_finite_t: Option<f64>,
    trip: Option<String>,
    wall_loop: Duration,
    wall_total: Duration,
}

async fn run(
    cfg: &Config,
    vb: &VirtualBus<Joint>,
    id: u8,
    hours: f64,
) -> Result<Outcome, Box<dyn Error>> {
    let started = Instant::now();
    let model = Model::Xm430W350;
    let mut m: Master<VirtualPort<Joint>> = Master::new(vb.port(), 1_000_000);
    // The start of `npid sim` (lab::sim::closed_loop), which is the daemon's.
    sequence::identify(&mut m, id, Some(model)).await?;
    let st = &cfg.startup;
    if !st.no_set_current_mode {
        let pre = Precentre {
            target_rad: st.start_center_deg.to_radians(),
            tolerance_rad: st.start_center_tol_deg.to_radians(),
            wait: Duration::from_secs_f64(st.start_center_wait_sec),
            hold: Duration::from_secs_f64(st.start_center_hold_sec),
            max_travel_rad: st.start_center_max_travel_deg.to_radians(),
            bus_watchdog: 5,
        };
        sequence::precentre(&mut m, id, &pre, &mut Advance(vb)).await?;
    }
    sequence::enter_current_mode(&mut m, id, CurrentMode { return_delay: 0, bus_watchdog: 5 })
        .await?;

    let params = cfg.to_params();
    let rate = params.rate;
    let dt = 1.0 / rate;
    let n = (hours * 3600.0 * rate).round() as u64;
    let per_hour = (3600.0 * rate).round() as u64;
    let mut ctl = Controller::new(params);
    let mut out = Outcome {
        hours: Vec::new(),
        cycles: 0,
        non_finite: 0,
        first_non_finite_t: None,
        trip: None,
        wall_loop: Duration::ZERO,
        wall_total: Duration::ZERO,
    };
    let mut w = Window::default();
    let mut block = [0u8; 10];
    let loop_start = Instant::now();
    for k in 0..n {
        m.sync_read(PRESENT_BLOCK.0, PRESENT_BLOCK.1, &[id], &mut block).await?;
        let p = PresentBlock::decode(&block);
        // t = k dt, as the daemon's run clock (schedule time, not an accumulated sum).
        let meas = Measurement {
            t: k as f64 * dt,
            q: p.position_rad(),
            qd_raw: p.velocity_rad_s(),
            present_current_raw: Some(p.current as f64),
        };
        let s = ctl.step(&meas)?;
        let bad = non_finite(&s);
        if bad > 0 {
            out.non_finite += bad as u64;
            out.first_non_finite_t.get_or_insert(s.t);
        }
        w.abs_e_deg.add(s.errors.e.abs().to_degrees());
        w.zeta.add(s.law.zeta);
        w.psi_norm.add(s.law.psi_hat_norm);
        w.saturated += s.law.saturated as u64;
        out.cycles += 1;
        match s.goal_register() {
            Some(g) => {
                w.abs_goal.add((g as f64).abs());
                m.write_i16(id, addr::GOAL_CURRENT, g as i16).await?;
            }
            None => {
                sequence::make_safe(&mut m, id).await?;
                out.trip = s.trip.map(|t| format!("{t:?} at t = {:.3} s", s.t));
                break;
            }
        }
        vb.advance(dt);
        if (k + 1) % per_hour == 0 {
            out.hours.push(std::mem::take(&mut w));
        }
    }
    if w.zeta.n > 0 {
        out.hours.push(w); // a partial last hour (a trip, or --hours not whole)
    }
    out.wall_loop = loop_start.elapsed();
    sequence::make_safe(&mut m, id).await?;
    out.wall_total = started.elapsed();
    Ok(out)
}

/// Least-squares slope of y over x = 0, 1, 2, ... (units of y per hour).
fn slope(y: &[f64]) -> f64 {
    let n = y.len() as f64;
    if y.len() < 2 {
        return f64::NAN;
    }
    let mx = (n - 1.0) / 2.0;
    let my = y.iter().sum::<f64>() / n;
    let (mut sxy, mut sxx) = (0.0, 0.0);
    for (i, v) in y.iter().enumerate() {
        let dx = i as f64 - mx;
        sxy += dx * (v - my);
        sxx += dx * dx;
    }
    sxy / sxx
}

fn main() -> Result<(), Box<dyn Error>> {
    let a = args()?;
    let cfg = Config::load(&a.config)?;
    let id = 6;
    let initial_deg = cfg.startup.start_center_deg - 4.0; // as `npid sim` by default
    let joint = Joint::try_new(lab::sim::fitted_wrist(), a.seed, initial_deg.to_radians())?;
    let vb = VirtualBus::new(Bus::new(vec![Device::new(id, Model::Xm430W350, joint)], a.seed));
    let rt = tokio::runtime::Builder::new_current_thread().enable_time().build()?;
    let o = rt.block_on(run(&cfg, &vb, id, a.hours))?;

    println!(
        "# {} at {} Hz, {} h virtual requested; plant: fitted NED3 Pro wrist, seed {}",
        a.config.display(),
        cfg.run.rate,
        a.hours,
        a.seed
    );
    println!(
        "{:>4} {:>9} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>7} {:>8}",
        "hour",
        "mae_deg",
        "zeta_avg",
        "zeta_min",
        "zeta_max",
        "psi_avg",
        "psi_min",
        "psi_max",
        "sat_%",
        "|goal|max"
    );
    for (h, w) in o.hours.iter().enumerate() {
        println!(
            "{:>4} {:>9.4} {:>9.5} {:>9.5} {:>9.5} {:>10.5} {:>10.5} {:>10.5} {:>7.2} {:>8.0}",
            h + 1,
            w.abs_e_deg.mean(),
            w.zeta.mean(),
            w.zeta.min,
            w.zeta.max,
            w.psi_norm.mean(),
            w.psi_norm.min,
            w.psi_norm.max,
            100.0 * w.saturated as f64 / w.zeta.n.max(1) as f64,
            w.abs_goal.max
        );
    }
    let full: Vec<&Window> = o.hours.iter().filter(|w| w.zeta.n > 0).collect();
    let (first, second, last) = (full.first().copied(), full.get(1).copied(), full.last().copied());
    let rel = |a: f64, b: f64| if a != 0.0 { (b - a) / a.abs() } else { f64::NAN };
    let mut drift = serde_json::Map::new();
    if let (Some(f), Some(l)) = (first, last) {
        for (name, fv, lv) in [
            ("zeta_mean", f.zeta.mean(), l.zeta.mean()),
            ("psi_hat_norm_mean", f.psi_norm.mean(), l.psi_norm.mean()),
            ("mae_deg", f.abs_e_deg.mean(), l.abs_e_deg.mean()),
        ] {
            println!(
                "drift {name}: hour 1 {fv:.6} -> hour {} {lv:.6} ({:+.3} %)",
                full.len(),
                100.0 * rel(fv, lv)
            );
            drift.insert(
                format!("{name}_h1_vs_last"),
                serde_json::json!({ "first": fv, "last": lv, "rel": rel(fv, lv) }),
            );
        }
    }
    if let (Some(s2), Some(l)) = (second, last) {
        let tail = &full[1..];
        for (name, sv, lv, ys) in [
            (
                "zeta_mean",
                s2.zeta.mean(),
                l.zeta.mean(),
                tail.iter().map(|w| w.zeta.mean()).collect::<Vec<_>>(),
            ),
            (
                "psi_hat_norm_mean",
                s2.psi_norm.mean(),
                l.psi_norm.mean(),
                tail.iter().map(|w| w.psi_norm.mean()).collect(),
            ),
            (
                "mae_deg",
                s2.abs_e_deg.mean(),
                l.abs_e_deg.mean(),
                tail.iter().map(|w| w.abs_e_deg.mean()).collect(),
            ),
        ] {
            let sl = slope(&ys);
            println!(
                "drift {name}: hour 2 {sv:.6} -> hour {} {lv:.6} ({:+.3} %); slope over hours 2..{} {sl:+.3e} per hour",
                full.len(),
                100.0 * rel(sv, lv),
                full.len()
            );
            drift.insert(
                format!("{name}_h2_vs_last"),
                serde_json::json!({ "first": sv, "last": lv, "rel": rel(sv, lv), "slope_per_hour": sl }),
            );
        }
    }
    let virt_s = o.cycles as f64 / cfg.run.rate;
    println!(
        "cycles {} ({:.1} h virtual); non-finite state values: {}{}",
        o.cycles,
        virt_s / 3600.0,
        o.non_finite,
        o.first_non_finite_t.map_or(String::new(), |t| format!(" (first at t = {t:.3} s)"))
    );
    println!("trip: {}", o.trip.as_deref().unwrap_or("none"));
    println!(
        "wall {:.1} s (loop {:.1} s, {:.0}x real time; {:.2} us per cycle)",
        o.wall_total.as_secs_f64(),
        o.wall_loop.as_secs_f64(),
        virt_s / o.wall_loop.as_secs_f64(),
        o.wall_loop.as_secs_f64() * 1e6 / o.cycles.max(1) as f64
    );
    if let Some(p) = &a.json {
        let hours: Vec<serde_json::Value> = o
            .hours
            .iter()
            .map(|w| {
                serde_json::json!({
                    "samples": w.zeta.n,
                    "mae_deg": w.abs_e_deg.mean(),
                    "zeta": { "mean": w.zeta.mean(), "min": w.zeta.min, "max": w.zeta.max },
                    "psi_hat_norm": { "mean": w.psi_norm.mean(), "min": w.psi_norm.min, "max": w.psi_norm.max },
                    "saturated_ratio": w.saturated as f64 / w.zeta.n.max(1) as f64,
                    "abs_goal_max": w.abs_goal.max,
                })
            })
            .collect();
        let v = serde_json::json!({
            "config": a.config.display().to_string(),
            "rate_hz": cfg.run.rate,
            "hours_requested": a.hours,
            "seed": a.seed,
            "cycles": o.cycles,
            "virtual_s": virt_s,
            "non_finite": o.non_finite,
            "first_non_finite_t": o.first_non_finite_t,
            "trip": o.trip,
            "wall_s": o.wall_total.as_secs_f64(),
            "wall_loop_s": o.wall_loop.as_secs_f64(),
            "drift": drift,
            "hours": hours,
        });
        std::fs::write(p, serde_json::to_string_pretty(&v)? + "\n")
            .map_err(|e| format!("{}: {e}", p.display()))?;
    }
    if o.non_finite > 0 || o.trip.is_some() {
        eprintln!("FAIL: non-finite controller state or a guard trip (see above)");
        std::process::exit(1);
    }
    Ok(())
}
