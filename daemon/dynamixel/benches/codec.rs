//! Encode and decode cost per packet.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use std::hint::black_box;

use dynamixel::control_table::addr;
use dynamixel::instruction::{Instruction, Read, SyncRead, Write};
use dynamixel::packet::encode_status;
use dynamixel::{Decoder, ErrorByte};

fn encode(c: &mut Criterion) {
    let mut g = c.benchmark_group("encode");
    g.throughput(Throughput::Elements(1));
    let mut out = Vec::with_capacity(256);
    g.bench_function("write_goal_current", |b| {
        b.iter(|| {
            out.clear();
            Instruction::Write(Write {
                address: addr::GOAL_CURRENT,
                data: black_box(&[0xD8, 0xFF]),
            })
            .encode(6, &mut out)
        })
    });
    g.bench_function("sync_read_present_block", |b| {
        b.iter(|| {
            out.clear();
            Instruction::SyncRead(SyncRead { address: 126, length: 10, ids: black_box(&[6]) })
                .encode(0xFE, &mut out)
        })
    });
    g.bench_function("status_present_block", |b| {
        let data = [0x05, 0x00, 0xFD, 0xFF, 0xFF, 0xFF, 0x39, 0x06, 0x00, 0x00];
        b.iter(|| {
            out.clear();
            encode_status(6, ErrorByte::OK, black_box(&data), &mut out)
        })
    });
    g.bench_function("status_64_bytes_all_ff_fd", |b| {
        let data: Vec<u8> = (0..64).map(|i| if i % 3 == 2 { 0xFD } else { 0xFF }).collect();
        b.iter(|| {
            out.clear();
            encode_status(6, ErrorByte::OK, black_box(&data), &mut out)
        })
    });
    g.finish();
}

fn decode(c: &mut Criterion) {
    let mut g = c.benchmark_group("decode");
    g.throughput(Throughput::Elements(1));
    let mut status = Vec::new();
    encode_status(
        6,
        ErrorByte::OK,
        &[0x05, 0x00, 0xFD, 0xFF, 0xFF, 0xFF, 0x39, 0x06, 0x00, 0x00],
        &mut status,
    );
    let mut read = Vec::new();
    Instruction::Read(Read { address: 126, length: 10 }).encode(6, &mut read);
    let mut heavy = Vec::new();
    let data: Vec<u8> = (0..64).map(|i| if i % 3 == 2 { 0xFD } else { 0xFF }).collect();
    encode_status(6, ErrorByte::OK, &data, &mut heavy);
    let mut d = Decoder::default();
    for (name, bytes) in [
        ("status_present_block", &status),
        ("read_instruction", &read),
        ("status_64_bytes_all_ff_fd", &heavy),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                d.push(black_box(bytes));
                let f = d.next_frame().unwrap().unwrap();
                black_box(f.params.len())
            })
        });
    }
    // With garbage in front: the resynchronisation path.
    let mut garbage = vec![0xFF, 0x00, 0xFF, 0xFF, 0xFD, 0x11, 0x42, 0xFF];
    garbage.extend_from_slice(&status);
    g.bench_function("status_after_8_garbage_bytes", |b| {
        b.iter_batched(
            || garbage.clone(),
            |bytes| {
                d.push(&bytes);
                loop {
                    if let Some(Ok(f)) = d.next_frame() {
                        break black_box(f.id);
                    }
                }
            },
            BatchSize::SmallInput,
        )
    });
    g.finish();
}

criterion_group!(benches, encode, decode);
criterion_main!(benches);
