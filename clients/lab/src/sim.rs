//! `npid sim --config FILE [--plant FILE] [--seed N] [--duration S] --out DIR`: the controller in
//! closed loop around the virtual actuator (daemon/plant) through the real packet codec and
//! master, in virtual time at the configured rate.
//!
//! Each cycle does what the daemon does on the bus: one Sync Read of the present block (address
//! 126, 10 bytes), the controller step, one Goal Current write; then the plant advances by
//! 1/rate. Before the run the joint is pre-centred in position mode and switched to current
//! mode with the same sequences the daemon uses (dynamixel::sequence).

use std::error::Error;
use std::io::Write as _;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use dynamixel::control_table::{addr, PRESENT_BLOCK};
use dynamixel::sequence::{self, CurrentMode, Precentre};
use dynamixel::units::PresentBlock;
use dynamixel::{Master, Model};
use npid::config::Config;
use npid::metrics::RunMetrics;
use npid::{Joint as Controller, Measurement, Sample};
use plant::virtual_time::{Advance, VirtualBus, VirtualPort};
use plant::{Bus, Device, Joint, JointParams};

use crate::output;

#[derive(clap::Args)]
pub struct Args {
    /// Controller config (TOML), e.g. config/headline.toml.
    #[arg(long)]
    config: PathBuf,
    /// Plant parameters (TOML); default: the NED3 Pro wrist calibrated in closed loop
    /// (config/plant/ned3pro-wrist.toml, built in). The datasheet defaults are
    /// config/plant/xm430-w350.toml.
    #[arg(long)]
    plant: Option<PathBuf>,
    /// Seed of the run: the plant's measurement noise and, where the plant file sets a spread,
    /// this run's friction and start position (what differs between hardware runs).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Run length (s); default: the config's run.duration.
    #[arg(long)]
    duration: Option<f64>,
    /// Output folder for samples.csv and summary.json (created).
    #[arg(long)]
    out: PathBuf,
    /// Actuator model of the virtual device.
    #[arg(long, default_value = "XM430-W350")]
    model: String,
    /// Joint angle (deg) where the plant rests before pre-centring; default 4 deg below the
    /// config's start_center_deg (so the pre-centring does some work) plus the seed's draw
    /// within the plant's start_spread_deg. Given, it overrides the draw.
    #[arg(long)]
    initial_deg: Option<f64>,
    /// Dynamixel ID of the virtual device.
    #[arg(long, default_value_t = 6)]
    id: u8,
}

/// What one run produced.
pub struct SimRun {
    pub samples: Vec<Sample>,
    pub registers: Vec<PresentBlock>,
    pub goal_registers: Vec<i16>,
    pub trip: Option<String>,
    pub wall: Duration,
}

pub fn run(a: Args) -> Result<(), Box<dyn Error>> {
    let cfg = Config::load(&a.config)?;
    let plant_params = match &a.plant {
        Some(p) => JointParams::load(p)?,
        None => fitted_wrist(),
    };
    let model = Model::from_name(&a.model).ok_or_else(|| {
        format!("--model {}: unknown (XM430-W350, XM430-W210, XH430-W350, XH430-W210)", a.model)
    })?;
    let duration = a.duration.unwrap_or(cfg.run.duration);
    if !(duration.is_finite() && duration > 0.0 && duration <= 86_400.0) {
        return Err(format!("--duration {duration}: outside (0, 86400] s").into());
    }
    let initial_deg =
        a.initial_deg.unwrap_or_else(|| default_initial_deg(&cfg, &plant_params, a.seed));
    let r = simulate(&cfg, plant_params.clone(), model, a.id, a.seed, duration, initial_deg)?;
    std::fs::create_dir_all(&a.out).map_err(|e| format!("{}: {e}", a.out.display()))?;
    let csv = a.out.join("samples.csv");
    output::write_samples(&csv, &cfg, &r.samples, &r.registers, &r.goal_registers)?;
    let metrics = RunMetrics::compute(&r.samples, &output::metrics_context(&cfg));
    // This run's draw of the plant's run-to-run spread (the same draw the simulation made).
    let drawn = Joint::try_new(plant_params.clone(), a.seed, initial_deg.to_radians())?;
    let summary = serde_json::json!({
        "tool": "npid sim",
        "version": env!("CARGO_PKG_VERSION"),
        "config": a.config.display().to_string(),
        "plant": a.plant.as_ref().map_or("config/plant/ned3pro-wrist.toml (built in)".to_string(), |p| p.display().to_string()),
        "plant_params": plant_params,
        "model": model.name(),
        "seed": a.seed,
        "rate_hz": cfg.run.rate,
        "duration_s": duration,
        "initial_deg": initial_deg,
        "run_friction": {
            "static_friction_n_m": drawn.params().static_friction_n_m,
            "coulomb_friction_n_m": drawn.params().coulomb_friction_n_m,
        },
        "trip": r.trip,
        "virtual_time_s": r.samples.len() as f64 / cfg.run.rate,
        "wall_time_s": r.wall.as_secs_f64(),
        "metrics": metrics,
    });
    let summary_path = a.out.join("summary.json");
    std::fs::write(&summary_path, serde_json::to_string_pretty(&summary)? + "\n")
        .map_err(|e| format!("{}: {e}", summary_path.display()))?;
    let mut out = std::io::stdout().lock();
    output::print_metrics(&mut out, &metrics)?;
    writeln!(
        out,
        "virtual {:.1} s in {:.1} ms wall ({:.0}x real time)",
        duration,
        r.wall.as_secs_f64() * 1e3,
        duration / r.wall.as_secs_f64()
    )?;
    if let Some(t) = &r.trip {
        writeln!(out, "guard trip: {t}")?;
    }
    writeln!(out, "wrote {} and {}", csv.display(), summary_path.display())?;
    Ok(())
}

/// Where run `seed` rests before pre-centring when no start is given: 4 deg below the
/// pre-centring target plus the plant's drawn run-to-run offset.
pub fn default_initial_deg(cfg: &Config, plant: &JointParams, seed: u64) -> f64 {
    cfg.startup.start_center_deg - 4.0 + plant.drawn_start_offset_deg(seed)
}

/// The embedded default plant: the NED3 Pro wrist calibrated in closed loop against the hardware
/// (`npid calibrate`; `npid twin-check` shows how well it ranks).
pub fn fitted_wrist() -> JointParams {
    const TEXT: &str = include_str!("../../../config/plant/ned3pro-wrist.toml");
    JointParams::from_toml_str(TEXT, "config/plant/ned3pro-wrist.toml (built in)")
        .expect("the shipped plant file is valid")
}

/// The closed loop in virtual time. Public for the benchmark and the tuner.
pub fn simulate(
    cfg: &Config,
    plant_params: JointParams,
    model: Model,
    id: u8,
    seed: u64,
    duration: f64,
    initial_deg: f64,
) -> Result<SimRun, Box<dyn Error>> {
    let joint = Joint::try_new(plant_params, seed, initial_deg.to_radians())?;
    let vb = VirtualBus::new(Bus::new(vec![Device::new(id, model, joint)], seed));
    let rt = tokio::runtime::Builder::new_current_thread().enable_time().build()?;
    rt.block_on(closed_loop(cfg, &vb, model, id, duration))
}

async fn closed_loop(
    cfg: &Config,
    vb: &VirtualBus<Joint>,
    model: Model,
    id: u8,
    duration: f64,
) -> Result<SimRun, Box<dyn Error>> {
    let mut m: Master<VirtualPort<Joint>> = Master::new(vb.port(), 1_000_000);
    let started = Instant::now();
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
    // Watchdog 5 = 100 ms: more than two periods at 24 Hz.
    sequence::enter_current_mode(&mut m, id, CurrentMode { return_delay: 0, bus_watchdog: 5 })
        .await?;

    let params = cfg.to_params();
    let dt = 1.0 / params.rate;
    let n = (duration * params.rate).round() as usize;
    let mut ctl = Controller::new(params);
    let mut samples = Vec::with_capacity(n);
    let mut registers = Vec::with_capacity(n);
    let mut goal_registers = Vec::with_capacity(n);
    let mut trip = None;
    let mut block = [0u8; 10];
    for k in 0..n {
        m.sync_read(PRESENT_BLOCK.0, PRESENT_BLOCK.1, &[id], &mut block).await?;
        let p = PresentBlock::decode(&block);
        let meas = Measurement {
            t: k as f64 * dt,
            q: p.position_rad(),
            qd_raw: p.velocity_rad_s(),
            present_current_raw: Some(p.current as f64),
        };
        let s = ctl.step(&meas)?;
        registers.push(p);
        match s.goal_register() {
            Some(g) => {
                let g = g as i16;
                m.write_i16(id, addr::GOAL_CURRENT, g).await?;
                goal_registers.push(g);
                samples.push(s);
            }
            None => {
                // A guard tripped: the safe state at once, and the run ends.
                sequence::make_safe(&mut m, id).await?;
                goal_registers.push(0);
                trip = s.trip.map(|t| format!("{t:?} at t = {:.3} s", s.t));
                samples.push(s);
                break;
            }
        }
        vb.advance(dt);
    }
    sequence::make_safe(&mut m, id).await?;
    Ok(SimRun { samples, registers, goal_registers, trip, wall: started.elapsed() })
}
