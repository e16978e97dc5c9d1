//! encode+sign and verify+decode of a state and a command packet (issue 2).
//! Also unsigned encode/decode in the same run as the baseline, so the cost
//! of authentication reads as a ratio.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use teleop_protocol::*;

#[path = "../tests/common/mod.rs"]
mod common;

fn bench(c: &mut Criterion) {
    for (name, message) in
        [("state", Message::State(common::state())), ("command", Message::Command(common::command()))]
    {
        let env = common::envelope(message);
        let mut buf = Vec::with_capacity(256);
        c.bench_function(&format!("{name}/encode"), |b| {
            b.iter(|| encode_into(&mut buf, black_box(&env), None, Time::ZERO).unwrap())
        });
        // Signed by the role that may sign this kind (states: a vehicle's link).
        let role = Role::signer_of(message.kind()).expect("states and commands have a signer");
        let mut signer = Signer::new(common::test_key(), role.link_id(0));
        let mut t = 0i64;
        c.bench_function(&format!("{name}/encode+sign"), |b| {
            b.iter(|| {
                t += 1;
                encode_into(&mut buf, black_box(&env), Some(&mut signer), Time::from_micros(t)).unwrap()
            })
        });
        let plain = encode(&env, None, Time::ZERO).unwrap();
        c.bench_function(&format!("{name}/decode"), |b| b.iter(|| decode(black_box(&plain), None).unwrap()));
        // Verification needs a fresh timestamp each time: pre-sign a batch
        // and cycle a fresh verifier per batch, outside the timed part.
        let packets: Vec<Vec<u8>> = (1..=1000)
            .map(|i| encode(&env, Some(&mut signer), Time::from_micros(1 << 40 | i)).unwrap())
            .collect();
        c.bench_function(&format!("{name}/verify+decode"), |b| {
            b.iter_batched_ref(
                || Verifier::new(common::test_key(), true).with_now(Time::from_micros(1 << 40)),
                |verifier| {
                    for p in &packets {
                        black_box(decode(p, Some(verifier)).unwrap());
                    }
                },
                criterion::BatchSize::LargeInput,
            )
        });
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
