//! Jitter buffer cost per packet: one due pop at the packet's arrival time,
//! the hand-over of the due command and the insertion, for 250 Hz commands
//! arriving in order (constant 50 ms delay) and reordered (50 ms plus
//! normal jitter of 30 ms standard deviation, playout delay 150 ms: almost
//! half the packets arrive behind a newer one, a few late). The buffer
//! alone, no plant; ns per packet = time / 10,000.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::hint::black_box;
use teleop_protocol::{CommandMode, Time};
use teleop_vehicle::{BufferedCommand, JitterBuffer};

const PACKETS: usize = 10_000;
const PERIOD: Time = Time::from_millis(4);
const BASE_DELAY_S: f64 = 0.050;
const PLAYOUT: Time = Time::from_millis(150);

/// (arrival, command), sorted by arrival.
fn arrivals(jitter_sd_s: f64) -> Vec<(Time, BufferedCommand)> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let jitter = Normal::new(0.0, jitter_sd_s).unwrap();
    let mut packets: Vec<_> = (0..PACKETS)
        .map(|i| {
            let issue = Time(PERIOD.as_nanos() * i as i64);
            let delay_s = (BASE_DELAY_S + jitter.sample(&mut rng)).max(0.001);
            let cmd = BufferedCommand {
                seq: i as u64 + 1,
                issue_time_ground: issue,
                ground_id: 1,
                apply_at_vehicle: issue + PLAYOUT,
                thrust_n: 4.6,
                torque_body_nm: [0.0; 3],
                mode: CommandMode::Fly,
            };
            (issue + Time::from_secs_f64(delay_s), cmd)
        })
        .collect();
    packets.sort_by_key(|(at, _)| *at);
    packets
}

fn play(packets: &[(Time, BufferedCommand)]) -> u64 {
    let mut buffer = JitterBuffer::new();
    let mut acted = 0;
    for (at, cmd) in packets {
        buffer.pop_due(*at);
        if buffer.take_held().is_some() {
            acted += 1;
        }
        black_box(buffer.insert(*at, cmd));
    }
    acted
}

fn benches(c: &mut Criterion) {
    let mut group = c.benchmark_group("jitter_buffer");
    group.throughput(Throughput::Elements(PACKETS as u64));
    for (name, jitter_sd_s) in [("in order", 0.0), ("reordered (30 ms normal jitter)", 0.030)] {
        let packets = arrivals(jitter_sd_s);
        let overtaken = packets.windows(2).filter(|w| w[1].1.seq < w[0].1.seq).count();
        let late = packets.iter().filter(|(at, c)| *at > c.apply_at_vehicle).count();
        eprintln!("{name}: {PACKETS} packets, {overtaken} arrive behind a newer one, {late} late");
        group.bench_function(format!("insert + due pop, {PACKETS} packets, {name}"), |b| {
            b.iter(|| play(black_box(&packets)))
        });
    }
    group.finish();
}

criterion_group!(jitter_buffer, benches);
criterion_main!(jitter_buffer);
