//! Real-time building blocks of the control cycle (ARCHITECTURE.md §4).
//!
//! A cycle on the RT thread looks like this (every call below is allocation-free and lock-free):
//!
//! ```no_run
//! use npidd::rt::{clock::Period, ring, stats, thread};
//! use std::time::Duration;
//!
//! #[derive(Clone, Copy, Default)]
//! struct State { seq: u64 }
//! #[derive(Clone, Copy)]
//! struct Command { stop: bool }
//!
//! let (mut state_tx, mut state_rx) = ring::channel::<State>(1024);
//! let (mut cmd_tx, mut cmd_rx) = ring::channel::<Command>(64);
//! let (mut rec, mut reader) = stats::channel(stats::StatsConfig::default()).unwrap();
//! let cfg = thread::RtConfig { priority: 80, ..Default::default() };
//! let rt = thread::spawn(cfg, move |_applied| {
//!     let mut period = Period::new(Duration::from_millis(1)).unwrap();
//!     loop {
//!         let tick = period.wait_next();
//!         // ... bus read, controller step, bus write ...
//!         let cycle_ns = period.now().saturating_sub(tick.woke);
//!         rec.record(stats::CycleSample::from_tick(&tick, cycle_ns, 0));
//!         state_tx.push(State { seq: tick.k });
//!         if let Some(c) = cmd_rx.pop() { if c.stop { break; } }
//!         if period.consecutive_overruns() >= 5 { break; /* trip */ }
//!         if tick.k % 1000 == 0 { rec.publish(); }
//!     }
//! }).unwrap();
//! for w in &rt.applied().warnings { eprintln!("WARNING: {w}"); }
//! # let _ = (&mut state_rx, &mut cmd_tx, &mut reader);
//! ```

pub mod clock;
pub mod ring;
pub mod stats;
pub mod thread;
