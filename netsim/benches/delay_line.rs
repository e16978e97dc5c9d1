//! Delay-line throughput: push + pop of packets for a typical link
//! (100 ms base delay, 10 ms normal jitter, 1 % Bernoulli loss), 1 kHz
//! packets, with ~100 packets in flight in steady state.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use std::hint::black_box;
use teleop_netsim::{DelayLine, Distribution, LinkConfig, LossConfig, LossModel};
use teleop_protocol::Time;

const PACKETS: u64 = 10_000;

fn typical() -> LinkConfig {
    LinkConfig {
        delay_s: 0.1,
        jitter_s: 0.01,
        distribution: Distribution::Normal,
        loss: LossConfig { model: LossModel::Bernoulli, p: 0.01, ..LossConfig::default() },
        ..LinkConfig::default()
    }
}

fn push_pop(c: &mut Criterion) {
    let config = typical();
    let mut group = c.benchmark_group("delay_line");
    group.throughput(Throughput::Elements(PACKETS));
    group.bench_function("push_pop_100ms_10ms_normal_1pct_loss", |b| {
        let mut out: Vec<u64> = Vec::with_capacity(64);
        b.iter(|| {
            let mut line = DelayLine::new(&config, 7).expect("valid config");
            let mut delivered = 0usize;
            for i in 0..PACKETS {
                let now = Time::from_millis(i as i64);
                line.push(now, 200, i);
                out.clear();
                line.pop_ready_into(now, &mut out);
                delivered += out.len();
            }
            black_box(delivered)
        });
    });
    group.finish();
}

criterion_group!(benches, push_pop);
criterion_main!(benches);
