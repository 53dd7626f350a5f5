//! `npid-supervisor`: the second, independent line of defence (ARCHITECTURE.md §2, §8).
//!
//! - [`monitor`]: pure re-check of every `State` sample (envelope, NaN, lateness, overruns,
//!   stale stream).
//! - [`liveness`]: pure verdict from iceoryx2 node liveness, the heartbeat deadline and the
//!   stream's freshness.
//! - [`limits`]: settings from the daemon config with command-line overrides, range-checked.
//! - [`bus`]: the take-over (flock, then `dynamixel::sequence::make_safe` on every joint).
//! - [`metrics`]: the Prometheus `/metrics` endpoint.
//! - [`run`]: the main loop tying them to iceoryx2.

pub mod bus;
pub mod limits;
pub mod liveness;
pub mod metrics;
pub mod monitor;
pub mod run;
