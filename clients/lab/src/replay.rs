//! `npid replay --config FILE --log CSV [--force COLUMN]... [--raw-t]` (DECISIONS.md "npid (fixed)").
//!
//! By default each logged t is refined within its +-0.6 us print rounding to the value whose
//! reference matches the logged q_ref/qd_ref ([`TimeStamps::Refined`], a documented deviation from
//! DECISIONS.md's "the reference uses the logged t"); `--raw-t` uses t exactly as printed.

use npid::config::Config;
use npid::replay::{replay_with, Log, TimeStamps};
use serde_json::{json, Map, Value};
use std::error::Error;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct Args {
    /// Controller config (TOML).
    #[arg(long)]
    config: PathBuf,
    /// Companion-format CSV log.
    #[arg(long)]
    log: PathBuf,
    /// Take this internal from the log instead of computing it (repeatable), e.g. kappa_delta.
    #[arg(long = "force", value_name = "COLUMN")]
    force: Vec<String>,
    /// Use each logged t exactly as printed (1 us) instead of refining it within its print
    /// rounding against the logged reference.
    #[arg(long = "raw-t")]
    raw_t: bool,
}

pub fn run(a: Args) -> Result<(), Box<dyn Error>> {
    let cfg = Config::load(&a.config)?;
    let text = std::fs::read_to_string(&a.log)
        .map_err(|e| format!("{}: cannot read: {e}", a.log.display()))?;
    let log = Log::parse(&text).map_err(|e| format!("{}: {e}", a.log.display()))?;
    let stamps = if a.raw_t { TimeStamps::Logged } else { TimeStamps::Refined };
    let report = replay_with(&cfg.to_params(), &log, &a.force, stamps)
        .map_err(|e| format!("{}: {e}", a.log.display()))?;
    let mut columns = Map::new();
    for (name, d) in &report.columns {
        columns.insert(name.to_string(), json!({"max_abs_dev": d.max_abs_dev, "row": d.row}));
    }
    let out = json!({
        "rows": report.rows,
        "columns": Value::Object(columns),
        "forced": a.force,
        "time_stamps": if a.raw_t { "logged" } else { "refined" },
        "trips": report.trips,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
