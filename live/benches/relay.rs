//! What the relay adds beyond its configured delay, on loopback.
//!
//! A pinger publishes `teleop/v/1/ping`, an echo answers every ping on
//! `teleop/v/1/pong` from a subscriber callback; one round trip crosses the
//! relay twice (forward, backward). Two topologies in the same run:
//! * direct: pinger and echo on one network, no relay (the baseline);
//! * relay: pinger on the ground network, echo on the vehicle network, the
//!   relay in between with zero configured delay (and, for the timer's
//!   cost, a 2 ms one each way), its delivery threads at the default
//!   real-time priority and, as the baseline, at normal priority;
//! * both again over zenoh's low-latency unicast transport (every session
//!   with `transport/unicast/lowlatency = true` and QoS off, which it
//!   requires), which the nodes take through `--zenoh-config`.
//!
//! Criterion measures means; p50/p99 over 2000 round trips (200 for the
//! 2 ms case) are printed first, with the relay/direct ratio. Each crossing
//! is also timed on its own: the echo runs in this process and stamps, on
//! the process's monotonic clock, when the ping reached it and when it sent
//! the pong, so the forward and backward one-way latencies are measured,
//! not halved from the round trip.

use criterion::{criterion_group, criterion_main, Criterion};
use std::hint::black_box;
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use teleop_live::relay::{Relay, RelayConfig};
use teleop_netsim::{LinkConfig, NetsimConfig};
use teleop_protocol::keys::{vehicle_key, Topic};
use tokio::runtime::Runtime;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// The process's clock origin: the echo and the pinger stamp nanoseconds
/// since it, so one-way latencies need no clock synchronisation.
fn since_epoch_ns() -> u64 {
    static EPOCH: OnceLock<Instant> = OnceLock::new();
    EPOCH.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

/// One round trip, and each of its crossings.
#[derive(Clone, Copy)]
struct Trip {
    round: Duration,
    forward: Duration,
    backward: Duration,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// zenoh's low-latency unicast transport (no batching queues, no QoS
/// priorities: the two cannot be had together), against its default.
#[derive(Clone, Copy, PartialEq)]
enum Transport {
    Default,
    LowLatency,
}

async fn open_peer(listen: Option<&str>, connect: Option<&str>, transport: Transport) -> Session {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"").unwrap();
    let list = |e: Option<&str>| e.map(|e| format!("[\"{e}\"]")).unwrap_or_else(|| "[]".into());
    config.insert_json5("listen/endpoints", &list(listen)).unwrap();
    config.insert_json5("connect/endpoints", &list(connect)).unwrap();
    config.insert_json5("scouting/multicast/enabled", "false").unwrap();
    if transport == Transport::LowLatency {
        config.insert_json5("transport/unicast/lowlatency", "true").unwrap();
        config.insert_json5("transport/unicast/qos/enabled", "false").unwrap();
    }
    zenoh::open(config).await.unwrap()
}

/// The pinger's side of one topology; keeps everything it needs alive.
struct Pinger {
    ping: Publisher<'static>,
    pong: Subscriber<FifoChannelHandler<Sample>>,
    _echo: Subscriber<()>,
    _sessions: Vec<Session>,
    relay: Option<Relay>,
    seq: u64,
}

/// Same QoS as the relay's data publishers.
async fn publisher(session: &Session, key: String, priority: Priority) -> Publisher<'static> {
    session
        .declare_publisher(key)
        .priority(priority)
        .express(teleop_live::relay::link_express())
        .congestion_control(CongestionControl::Drop)
        .await
        .unwrap()
}

async fn pinger(
    pinger_session: Session,
    echo_session: Session,
    others: Vec<Session>,
    relay: Option<Relay>,
) -> Pinger {
    let pong_out = publisher(&echo_session, vehicle_key(1, Topic::Pong), Priority::InteractiveHigh).await;
    let echo = echo_session
        .declare_subscriber(vehicle_key(1, Topic::Ping))
        .callback(move |sample: Sample| {
            // Bytes 8..16: when the ping arrived; 16..24: when the pong left.
            let arrived = since_epoch_ns();
            let mut bytes = sample.payload().to_bytes().into_owned();
            if bytes.len() == 64 {
                bytes[8..16].copy_from_slice(&arrived.to_le_bytes());
                bytes[16..24].copy_from_slice(&since_epoch_ns().to_le_bytes());
            }
            let _ = pong_out.put(bytes).wait();
        })
        .await
        .unwrap();
    let pong = pinger_session.declare_subscriber(vehicle_key(1, Topic::Pong)).await.unwrap();
    let ping = publisher(&pinger_session, vehicle_key(1, Topic::Ping), Priority::RealTime).await;
    let mut sessions = vec![pinger_session, echo_session];
    sessions.extend(others);
    let mut p = Pinger { ping, pong, _echo: echo, _sessions: sessions, relay, seq: 0 };
    // Routes come up asynchronously: ping until one answer comes back.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        assert!(Instant::now() < deadline, "no echo within 10 s");
        if p.round_trip_timeout(Duration::from_millis(200)).await.is_some() {
            break;
        }
    }
    p
}

impl Pinger {
    async fn round_trip_timeout(&mut self, timeout: Duration) -> Option<Trip> {
        self.seq += 1;
        let mut payload = [0u8; 64];
        payload[..8].copy_from_slice(&self.seq.to_le_bytes());
        let sent = Instant::now();
        let sent_ns = since_epoch_ns();
        self.ping.put(payload.to_vec()).await.unwrap();
        let until = sent + timeout;
        loop {
            let left = until.checked_duration_since(Instant::now())?;
            let sample = tokio::time::timeout(left, self.pong.recv_async()).await.ok()?.ok()?;
            let received_ns = since_epoch_ns();
            let bytes = sample.payload().to_bytes();
            if bytes.len() == 64 && bytes[..8] == self.seq.to_le_bytes() {
                let stamp = |at: usize| u64::from_le_bytes(bytes[at..at + 8].try_into().unwrap());
                let (arrived_ns, left_ns) = (stamp(8), stamp(16));
                return Some(Trip {
                    round: sent.elapsed(),
                    forward: Duration::from_nanos(arrived_ns.saturating_sub(sent_ns)),
                    backward: Duration::from_nanos(received_ns.saturating_sub(left_ns)),
                });
            }
        }
    }

    async fn round_trip(&mut self) -> Trip {
        self.round_trip_timeout(Duration::from_secs(2)).await.expect("echo lost on loopback")
    }
}

async fn unrelayed(transport: Transport) -> Pinger {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let echo = open_peer(Some(&endpoint), None, transport).await;
    let pinger_session = open_peer(None, Some(&endpoint), transport).await;
    pinger(pinger_session, echo, Vec::new(), None).await
}

async fn relayed(delay_s: f64, delivery_priority: u8, transport: Transport) -> Pinger {
    let ground_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let vehicle_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let relay_ground = open_peer(Some(&ground_endpoint), None, transport).await;
    let relay_vehicle = open_peer(Some(&vehicle_endpoint), None, transport).await;
    let ground = open_peer(None, Some(&ground_endpoint), transport).await;
    let vehicle = open_peer(None, Some(&vehicle_endpoint), transport).await;
    let link = LinkConfig { delay_s, ..LinkConfig::default() };
    let netsim = NetsimConfig { forward: link.clone(), backward: link };
    let config = RelayConfig { stats_interval_s: 60.0, delivery_priority, ..RelayConfig::default() };
    let relay = Relay::start(relay_ground.clone(), relay_vehicle.clone(), &netsim, &config).await.unwrap();
    pinger(ground, vehicle, vec![relay_ground, relay_vehicle], Some(relay)).await
}

fn percentiles_us(samples: &mut [Duration]) -> (f64, f64) {
    samples.sort();
    let at = |q: f64| {
        let rank = ((q * samples.len() as f64).ceil() as usize).clamp(1, samples.len());
        samples[rank - 1].as_secs_f64() * 1e6
    };
    (at(0.5), at(0.99))
}

async fn sample(p: &mut Pinger, count: usize) -> (f64, f64) {
    let mut samples = Vec::with_capacity(count);
    for _ in 0..count {
        samples.push(p.round_trip().await.round);
    }
    percentiles_us(&mut samples)
}

fn runtime() -> Runtime {
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap()
}

fn relay_latency(c: &mut Criterion) {
    let rt = runtime();
    let mut direct = rt.block_on(unrelayed(Transport::Default));
    let default_priority = RelayConfig::default().delivery_priority;
    let mut relay0 = rt.block_on(relayed(0.0, default_priority, Transport::Default));
    let mut relay0_normal = rt.block_on(relayed(0.0, 0, Transport::Default));
    let mut relay2 = rt.block_on(relayed(0.002, default_priority, Transport::Default));
    let mut relay2_normal = rt.block_on(relayed(0.002, 0, Transport::Default));
    let mut direct_low = rt.block_on(unrelayed(Transport::LowLatency));
    let mut relay0_low = rt.block_on(relayed(0.0, default_priority, Transport::LowLatency));

    // Interleave the zero-delay samples in chunks so machine load hits all.
    let (mut d, mut r, mut n, mut dl, mut rl) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    rt.block_on(async {
        for _ in 0..20 {
            for (p, out) in [
                (&mut direct, &mut d),
                (&mut relay0, &mut r),
                (&mut relay0_normal, &mut n),
                (&mut direct_low, &mut dl),
                (&mut relay0_low, &mut rl),
            ] {
                for _ in 0..100 {
                    out.push(p.round_trip().await);
                }
            }
        }
    });
    let crossings = |trips: &[Trip], of: fn(&Trip) -> Duration| -> (f64, f64) {
        percentiles_us(&mut trips.iter().map(of).collect::<Vec<_>>())
    };
    let ((df50, df99), (db50, db99)) = (crossings(&d, |t| t.forward), crossings(&d, |t| t.backward));
    let ((rf50, rf99), (rb50, rb99)) = (crossings(&r, |t| t.forward), crossings(&r, |t| t.backward));
    let (d50, d99) = crossings(&d, |t| t.round);
    let (r50, r99) = crossings(&r, |t| t.round);
    let (n50, n99) = crossings(&n, |t| t.round);
    let (dl50, dl99) = crossings(&dl, |t| t.round);
    let (rl50, rl99) = crossings(&rl, |t| t.round);
    let (t50, t99) = rt.block_on(sample(&mut relay2, 200));
    let (u50, u99) = rt.block_on(sample(&mut relay2_normal, 200));
    println!("round trips on loopback, {} samples each (us):", d.len());
    println!("  direct (no relay)        p50 {d50:8.1}  p99 {d99:8.1}");
    println!(
        "  relay, 0 ms delay        p50 {r50:8.1}  p99 {r99:8.1}  ratio p50 {:.2} p99 {:.2}",
        r50 / d50,
        r99 / d99
    );
    println!(
        "  added by the relay (2 crossings): p50 {:.1} us, p99 {:.1} us; per crossing p99 {:.1} us",
        r50 - d50,
        r99 - d99,
        (r99 - d99) / 2.0
    );
    println!("  one crossing, timed on its own (one clock: the echo is in this process):");
    println!(
        "    forward  direct p50 {df50:7.1}  p99 {df99:7.1}; relay p50 {rf50:7.1}  p99 {rf99:7.1}; \
         added p50 {:.1} us, p99 {:.1} us",
        rf50 - df50,
        rf99 - df99
    );
    println!(
        "    backward direct p50 {db50:7.1}  p99 {db99:7.1}; relay p50 {rb50:7.1}  p99 {rb99:7.1}; \
         added p50 {:.1} us, p99 {:.1} us",
        rb50 - db50,
        rb99 - db99
    );
    println!(
        "  relay, 0 ms, delivery at normal priority: p50 {n50:8.1}  p99 {n99:8.1}  added p50 {:.1} us, p99 {:.1} us",
        n50 - d50,
        n99 - d99
    );
    println!("  low-latency transport (no QoS priorities), same run:");
    println!("    direct (no relay)      p50 {dl50:8.1}  p99 {dl99:8.1}");
    println!(
        "    relay, 0 ms delay      p50 {rl50:8.1}  p99 {rl99:8.1}  added p50 {:.1} us, p99 {:.1} us; per crossing p99 {:.1} us",
        rl50 - dl50,
        rl99 - dl99,
        (rl99 - dl99) / 2.0
    );
    for (name, p50, p99) in [("", t50, t99), (", normal priority", u50, u99)] {
        println!(
            "  relay, 2 ms each way{name}: p50 {p50:8.1}  p99 {p99:8.1}  beyond 4 ms configured: p50 {:.1} us, p99 {:.1} us (200 samples)",
            p50 - 4000.0,
            p99 - 4000.0
        );
    }

    let mut group = c.benchmark_group("round_trip");
    group.sample_size(20).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_millis(500));
    group.bench_function("direct", |b| b.iter(|| black_box(rt.block_on(direct.round_trip()))));
    group.bench_function("relay_zero_delay", |b| b.iter(|| black_box(rt.block_on(relay0.round_trip()))));
    group.finish();

    rt.block_on(async {
        for p in [relay0, relay0_normal, relay2, relay2_normal, relay0_low] {
            if let Some(relay) = p.relay {
                relay.stop().await;
            }
        }
    });
}

criterion_group!(benches, relay_latency);
criterion_main!(benches);
