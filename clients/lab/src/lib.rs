//! The `npid` tool's subcommands, as a library so benchmarks and other tools can call them.

pub mod calibrate;
pub mod demo;
pub mod import;
pub mod output;
pub mod replay;
pub mod sim;
pub mod twin;
pub mod twin_check;
