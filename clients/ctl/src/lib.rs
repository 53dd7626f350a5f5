//! `npidctl`: the command-line client of npidd (issue 5, item 3).
//!
//! Everything that can be tested without a daemon lives here: the command line ([`cli`]), the
//! mapping of `key=value` parameters and controller configs to [`ipc::ParamKey`]s ([`params`]),
//! the reference options ([`cli::StartArgs::reference`]), the run history folded from events
//! ([`runs`]), and the text/JSON formatting ([`show`]). [`daemon`] talks to npidd over iceoryx2
//! and [`commands`] runs each subcommand; [`watch`] is the live view.
//!
//! Exit codes ([`exit`]): 0 ok, 1 refused by the daemon, 2 usage (bad arguments, unknown
//! parameter key, unreadable or invalid config), 3 daemon not reachable.

pub mod cli;
pub mod commands;
pub mod daemon;
pub mod exit;
pub mod params;
pub mod runs;
pub mod show;
pub mod watch;

pub use exit::{Exit, Failure};
