//! `npid replay --config FILE --log CSV [--force COLUMN]...` (DECISIONS.md "npid (fixed)").

use npid::config::Config;
use npid::replay::{replay, Log};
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
}

pub fn run(a: Args) -> Result<(), Box<dyn Error>> {
    let cfg = Config::load(&a.config)?;
    let text = std::fs::read_to_string(&a.log).map_err(|e| format!("{}: cannot read: {e}", a.log.display()))?;
    let log = Log::parse(&text).map_err(|e| format!("{}: {e}", a.log.display()))?;
    let report = replay(&cfg.to_params(), &log, &a.force).map_err(|e| format!("{}: {e}", a.log.display()))?;
    let mut columns = Map::new();
    for (name, d) in &report.columns {
        columns.insert(name.to_string(), json!({"max_abs_dev": d.max_abs_dev, "row": d.row}));
    }
    let out = json!({
        "rows": report.rows,
        "columns": Value::Object(columns),
        "forced": a.force,
        "trips": report.trips,
    });
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}
