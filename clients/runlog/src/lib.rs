//! Run outputs shared by `npid sim` (clients/lab) and `npid-logger` (clients/logger), so both
//! write the same samples CSV:
//!
//! - [`csv`]: the CSV writer. `t`, `q_meas_rad`, every column of [`npid::replay::COLUMNS`] (the
//!   companion log's names and units), then the register columns, then caller-specific extras.
//! - [`state`] (feature `ipc`): [`state::to_sample`], an [`ipc::State`] as an [`npid::Sample`]
//!   so that [`npid::metrics::RunMetrics::compute`] and the CSV getters apply to a live stream.

pub mod csv;
#[cfg(feature = "ipc")]
pub mod state;

pub use csv::{Registers, SampleCsv, Value, COMPANION_COLUMNS};
