//! The per-cycle bus transaction (read 10 bytes at address 126 + write Goal Current) between our
//! master and `dxl-sim` over its PTY, against the wire time at 1 Mbps.
//!
//! Prints median and p99 of single transactions as a ratio to the wire time, for dxl-sim
//! unpaced (the PTY and the two processes only) and paced (replies delayed by their wire time,
//! as a real line would). Criterion then times the unpaced transaction.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use criterion::{criterion_group, criterion_main, Criterion};
use dynamixel::control_table::{addr, PRESENT_BLOCK};
use dynamixel::instruction::{Instruction, Read, Write};
use dynamixel::master::serial;
use dynamixel::packet::wire_len;
use dynamixel::units::wire_time_s;
use dynamixel::Master;

const BAUD: u32 = 1_000_000;

struct Sim(Child, std::path::PathBuf);
impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
        let _ = std::fs::remove_file(&self.1);
    }
}

fn start(pace: bool) -> Sim {
    let link = std::env::temp_dir().join(format!("dxl-bench-{}-{pace}", std::process::id()));
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_dxl-sim"));
    cmd.arg("--link").arg(&link).args(["--id", "6", "--model", "XM430-W350", "--baud", "1000000"]);
    if pace {
        cmd.arg("--pace");
    }
    let mut child = cmd.stdout(Stdio::piped()).spawn().unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    Sim(child, link)
}

/// Bytes on the wire of one cycle: Read request + its reply, Write request + its ack.
fn cycle_wire_time() -> f64 {
    let mut v = Vec::new();
    Instruction::Read(Read { address: PRESENT_BLOCK.0, length: 10 }).encode(6, &mut v);
    let read = v.len();
    v.clear();
    Instruction::Write(Write { address: addr::GOAL_CURRENT, data: &[0, 0] }).encode(6, &mut v);
    let write = v.len();
    let read_reply = wire_len(2 + 10);
    let ack = wire_len(2);
    wire_time_s(read + read_reply + write + ack, BAUD)
}

async fn setup(link: &std::path::Path) -> Master<tokio_serial::SerialStream> {
    let mut m = Master::new(serial::open(link.to_str().unwrap(), BAUD).unwrap(), BAUD);
    m.set_margin(Duration::from_millis(200));
    m.write_u8(6, addr::RETURN_DELAY_TIME, 0).await.unwrap();
    m.set_return_delay(0);
    m.write_u8(6, addr::OPERATING_MODE, 0).await.unwrap();
    m.write_i16(6, addr::GOAL_CURRENT, 0).await.unwrap();
    m.write_u8(6, addr::TORQUE_ENABLE, 1).await.unwrap();
    m
}

async fn cycle(m: &mut Master<tokio_serial::SerialStream>, buf: &mut [u8; 10]) {
    m.read(6, PRESENT_BLOCK.0, buf).await.unwrap();
    m.write_i16(6, addr::GOAL_CURRENT, 3).await.unwrap();
}

fn percentiles(pace: bool, rt: &tokio::runtime::Runtime) {
    let sim = start(pace);
    rt.block_on(async {
        let mut m = setup(&sim.1).await;
        let mut buf = [0u8; 10];
        for _ in 0..200 {
            cycle(&mut m, &mut buf).await;
        }
        let mut t: Vec<f64> = (0..3000)
            .map(|_| 0.0)
            .collect();
        for x in t.iter_mut() {
            let s = Instant::now();
            cycle(&mut m, &mut buf).await;
            *x = s.elapsed().as_secs_f64();
        }
        t.sort_by(f64::total_cmp);
        let wire = cycle_wire_time();
        let p = |q: f64| t[((t.len() - 1) as f64 * q) as usize];
        println!(
            "cycle transaction, dxl-sim {}: wire time {:.0} us; median {:.0} us = {:.2}x wire; p99 {:.0} us = {:.2}x wire; max {:.0} us",
            if pace { "paced" } else { "unpaced" },
            wire * 1e6,
            p(0.5) * 1e6,
            p(0.5) / wire,
            p(0.99) * 1e6,
            p(0.99) / wire,
            t[t.len() - 1] * 1e6
        );
    });
}

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    percentiles(false, &rt);
    percentiles(true, &rt);
    let sim = start(false);
    let mut m = rt.block_on(setup(&sim.1));
    let mut buf = [0u8; 10];
    c.bench_function("cycle_transaction_pty_unpaced", |b| {
        b.iter(|| rt.block_on(cycle(&mut m, &mut buf)))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
