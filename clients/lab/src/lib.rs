//! The `npid` tool's subcommands, as a library so benchmarks and other tools can call them.

pub mod demo;
pub mod import;
pub mod output;
pub mod replay;
pub mod sim;
