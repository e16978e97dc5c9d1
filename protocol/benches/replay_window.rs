//! The anti-replay check per packet (issue 12): the window alone on an
//! in-order stream and on a jittered (reordered) one, and the whole verify
//! (tag + window + decode) of the same streams, so the window's share of a
//! packet's cost reads directly. Each iteration runs a whole stream through
//! a fresh window (made outside the timed part); criterion's throughput is
//! in packets, so ns per packet = time per iteration / `PACKETS`.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use std::hint::black_box;
use teleop_protocol::*;

#[path = "../tests/common/mod.rs"]
mod common;

/// Packets per stream: 5 s at 200 Hz.
const PACKETS: usize = 1000;
/// 200 Hz in timestamp units (10 us).
const SPACING_UNITS: u64 = 500;
/// Receiver's clock at the stream's start, timestamp units since the signing epoch.
const START_UNITS: u64 = 1_000_000_000;

/// Send timestamps of a 200 Hz stream, in arrival order: in order, or each
/// packet delayed 50..350 ms (deterministic), which reorders about half of
/// the adjacent pairs. Returns (arrival, timestamp) pairs.
fn stream(jittered: bool) -> Vec<(u64, u64)> {
    let mut seed: u64 = 0x2545_F491_4F6C_DD1D;
    let mut packets: Vec<(u64, u64)> = (0..PACKETS as u64)
        .map(|i| {
            let sent = START_UNITS + i * SPACING_UNITS;
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let delay = if jittered { 5_000 + seed % 30_000 } else { 5_000 };
            (sent + delay, sent)
        })
        .collect();
    packets.sort_unstable();
    packets
}

fn units_to_time(units: u64) -> Time {
    Time::from_micros(units as i64 * 10)
}

fn bench(c: &mut Criterion) {
    let env = common::envelope(Message::Command(common::command()));
    let mut group = c.benchmark_group("replay");
    group.throughput(Throughput::Elements(PACKETS as u64));
    for (name, jittered) in [("in_order", false), ("jittered", true)] {
        let packets = stream(jittered);
        group.bench_function(format!("window/{name}"), |b| {
            b.iter_batched_ref(
                || Box::new(TimestampWindow::new()),
                |window| {
                    for &(_, timestamp) in &packets {
                        assert!(window.check(black_box(timestamp)).accepted());
                    }
                },
                BatchSize::SmallInput,
            )
        });
        // The same stream signed: each packet by a sender whose clock read
        // its send time, so the timestamps are exactly those above.
        let signed: Vec<(u64, Vec<u8>)> = packets
            .iter()
            .map(|&(arrival, sent)| {
                let mut signer = Signer::new(common::test_key(), 1);
                (arrival, encode(&env, Some(&mut signer), units_to_time(sent)).unwrap())
            })
            .collect();
        group.bench_function(format!("verify+decode/{name}"), |b| {
            b.iter_batched_ref(
                || Verifier::new(common::test_key(), true),
                |verifier| {
                    for (arrival, bytes) in &signed {
                        verifier.set_now(units_to_time(*arrival));
                        black_box(decode(black_box(bytes), Some(verifier)).unwrap());
                    }
                },
                BatchSize::SmallInput,
            )
        });
    }
    // Baseline: the same packets decoded without verification (no tag, no window).
    let plain: Vec<Vec<u8>> = stream(false)
        .iter()
        .map(|&(_, sent)| {
            encode(&env, Some(&mut Signer::new(common::test_key(), 1)), units_to_time(sent)).unwrap()
        })
        .collect();
    group.bench_function("decode_unverified/in_order", |b| {
        b.iter(|| {
            for bytes in &plain {
                black_box(decode(black_box(bytes), None).unwrap());
            }
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
