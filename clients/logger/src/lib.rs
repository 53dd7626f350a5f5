//! `npid-logger`: attaches to npidd's IPC (before or during a run) and writes, per run,
//! `OUT/<yyyymmdd-hhmmss>-r<run_id>/` with samples.csv, summary.json, overview.png and
//! overview.svg (with more than one joint, one subdirectory per joint). See README.md.

pub mod context;
pub mod engine;
pub mod plot;
pub mod record;
pub mod split;
