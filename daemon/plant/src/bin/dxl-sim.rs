//! `dxl-sim`: a virtual DYNAMIXEL bus on a pseudo-terminal.
//!
//! `dxl-sim --link PATH --id 6 --model XM430-W350 --baud 1000000` creates PATH as a symlink to
//! the PTY, prints `link=PATH pty=/dev/pts/K` when ready, serves until SIGINT or SIGTERM, and
//! removes the link (and its control socket PATH.ctl) on exit.

use std::os::unix::net::UnixListener;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use clap::Parser;
use serde::Deserialize;

use dynamixel::control_table::code_from_baud;
use dynamixel::Model;
use plant::pty::{self, LineConfig, Pty, Server};
use plant::{Bus, Device, Joint, JointParams};

#[derive(Parser, Debug)]
#[command(
    name = "dxl-sim",
    version,
    about = "A virtual DYNAMIXEL (Protocol 2.0) bus on a pseudo-terminal"
)]
struct Cli {
    /// Path of the symlink to create to the PTY (the port a master opens).
    #[arg(long)]
    link: PathBuf,
    /// Device ID; repeat for several devices (each with its --model, or one --model for all).
    #[arg(long = "id")]
    ids: Vec<u8>,
    /// Model of each device: XM430-W350, XM430-W210, XH430-W350, XH430-W210.
    #[arg(long = "model")]
    models: Vec<String>,
    /// Baud rate of the line (for the Baud Rate register and pacing).
    #[arg(long)]
    baud: Option<u32>,
    /// Plant parameters (TOML), for every device without its own.
    #[arg(long)]
    plant: Option<PathBuf>,
    /// Bus description (TOML): baud, pace, seed and [[device]] tables.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of measurement noise and fault injection.
    #[arg(long)]
    seed: Option<u64>,
    /// Delay each reply by its wire time (and the request's) at the baud rate.
    #[arg(long)]
    pace: bool,
    /// Initial joint angle (deg, q = ticks * 360/4096) of every device without its own.
    #[arg(long)]
    initial_deg: Option<f64>,
    /// Fault to inject at start, as on the control socket: "ID KIND [VALUE]"; repeatable.
    #[arg(long = "fault")]
    faults: Vec<String>,
    /// Silence after which a partial packet is dropped (ms).
    #[arg(long)]
    interbyte_timeout_ms: Option<f64>,
}

#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
struct FileConfig {
    baud: Option<u32>,
    pace: Option<bool>,
    seed: Option<u64>,
    interbyte_timeout_ms: Option<f64>,
    plant: Option<PathBuf>,
    initial_deg: Option<f64>,
    #[serde(default)]
    device: Vec<DeviceConfig>,
}

#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
struct DeviceConfig {
    id: u8,
    model: String,
    plant: Option<PathBuf>,
    initial_deg: Option<f64>,
}

/// The paper's start: the wrist pre-centred at 140 deg.
const DEFAULT_INITIAL_DEG: f64 = 140.0;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("dxl-sim: {e}");
            ExitCode::from(2)
        }
    }
}

fn load_file_config(path: &Path) -> Result<FileConfig, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut c: FileConfig =
        toml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    // Plant paths are relative to the config file's folder.
    let dir = path.parent().unwrap_or(Path::new("."));
    if let Some(p) = c.plant.as_mut() {
        *p = dir.join(&*p);
    }
    for d in &mut c.device {
        if let Some(p) = d.plant.as_mut() {
            *p = dir.join(&*p);
        }
    }
    Ok(c)
}

/// Plant defaults are the XM430-W350's; other models take their datasheet motor figures.
fn plant_for(model: Model, file: Option<&Path>) -> Result<JointParams, String> {
    if let Some(f) = file {
        return JointParams::load(f).map_err(|e| e.to_string());
    }
    let mut p = JointParams::default();
    if model != Model::Xm430W350 {
        let s = model.spec();
        p.torque_constant_n_m_per_a = s.torque_constant_nm_per_a();
        p.rail_stall_current_a = s.stall_current_a;
        p.rail_no_load_speed_rad_s = s.no_load_speed_rpm * std::f64::consts::TAU / 60.0;
    }
    Ok(p)
}

fn run(cli: Cli) -> Result<(), String> {
    let file = match &cli.config {
        Some(p) => load_file_config(p)?,
        None => FileConfig::default(),
    };
    let baud = cli.baud.or(file.baud).unwrap_or(1_000_000);
    let baud_code = code_from_baud(baud).ok_or_else(|| format!("--baud {baud}: not a DYNAMIXEL X baud rate (9600, 57600, 115200, 1000000, 2000000, 3000000, 4000000, 4500000)"))?;
    let seed = cli.seed.or(file.seed).unwrap_or(1);
    let plant_default = cli.plant.clone().or(file.plant.clone());
    let initial_default = cli.initial_deg.or(file.initial_deg).unwrap_or(DEFAULT_INITIAL_DEG);

    // Devices: the command line's --id/--model, else the config's [[device]] tables.
    let mut specs: Vec<(u8, Model, Option<PathBuf>, f64)> = Vec::new();
    if !cli.ids.is_empty() {
        if !(cli.models.len() == 1 || cli.models.len() == cli.ids.len()) {
            return Err(format!(
                "{} --id but {} --model: give one --model for all, or one per --id",
                cli.ids.len(),
                cli.models.len()
            ));
        }
        for (k, &id) in cli.ids.iter().enumerate() {
            let name = &cli.models[if cli.models.len() == 1 { 0 } else { k }];
            let model = Model::from_name(name).ok_or_else(|| {
                format!("--model {name}: unknown (XM430-W350, XM430-W210, XH430-W350, XH430-W210)")
            })?;
            specs.push((id, model, plant_default.clone(), initial_default));
        }
    } else {
        for d in &file.device {
            let model = Model::from_name(&d.model)
                .ok_or_else(|| format!("device {}: unknown model '{}'", d.id, d.model))?;
            specs.push((
                d.id,
                model,
                d.plant.clone().or(plant_default.clone()),
                d.initial_deg.unwrap_or(initial_default),
            ));
        }
    }
    if specs.is_empty() {
        return Err(
            "no devices: give --id and --model, or a --config with [[device]] tables".into()
        );
    }
    let mut devices = Vec::new();
    for (k, (id, model, plant_file, initial_deg)) in specs.iter().enumerate() {
        if *id > 252 {
            return Err(format!("--id {id}: device IDs are 0..=252"));
        }
        if specs[..k].iter().any(|s| s.0 == *id) {
            return Err(format!("--id {id} given twice"));
        }
        let params = plant_for(*model, plant_file.as_deref())?;
        let joint = Joint::try_new(params, seed.wrapping_add(*id as u64), initial_deg.to_radians())
            .map_err(|e| e.to_string())?;
        let mut dev = Device::new(*id, *model, joint);
        dev.set_baud_code(baud_code);
        devices.push(dev);
    }
    let mut bus = Bus::new(devices, seed);
    for f in &cli.faults {
        let mut w = f.split_whitespace();
        let id: u8 = w
            .next()
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| format!("--fault '{f}': expected 'ID KIND [VALUE]'"))?;
        let kind = w.next().ok_or_else(|| format!("--fault '{f}': missing KIND"))?;
        pty::apply_fault(&mut bus, id, kind, w.next())
            .map_err(|e| format!("--fault '{f}': {e}"))?;
    }
    let interbyte = cli.interbyte_timeout_ms.or(file.interbyte_timeout_ms).unwrap_or(1.5);
    if !(0.1..=1000.0).contains(&interbyte) {
        return Err(format!("--interbyte-timeout-ms {interbyte}: outside 0.1..=1000"));
    }
    let line = LineConfig {
        baud,
        pace: cli.pace || file.pace.unwrap_or(false),
        interbyte_timeout: Duration::from_secs_f64(interbyte / 1000.0),
    };

    let pty = Pty::open().map_err(|e| format!("cannot open a pseudo-terminal: {e}"))?;
    let slave = pty.slave_path.clone();
    pty::make_link(&cli.link, &slave).map_err(|e| format!("--link {}: {e}", cli.link.display()))?;
    let ctl_path = pty::control_path(&cli.link);
    let _ = std::fs::remove_file(&ctl_path);
    let control =
        UnixListener::bind(&ctl_path).map_err(|e| format!("{}: {e}", ctl_path.display()))?;
    pty::stop_on_signals().map_err(|e| format!("signal handlers: {e}"))?;
    let stop = Arc::new(AtomicBool::new(false));
    let mut server = Server::new(pty, bus, line, control, stop).map_err(|e| e.to_string())?;

    println!("link={} pty={}", cli.link.display(), slave.display());
    use std::io::Write;
    let _ = std::io::stdout().flush();
    tracing::info!(devices = specs.len(), baud, "serving");

    let result = server.run();
    let _ = std::fs::remove_file(&cli.link);
    let _ = std::fs::remove_file(&ctl_path);
    result.map_err(|e| format!("serving {}: {e}", slave.display()))
}
