//! The relay over real zenoh sessions on loopback: two separate networks
//! (ground, vehicle), each a relay session listening on a port chosen at
//! run time and an application session connecting to it; multicast
//! scouting off, so nothing but the relay joins the two networks.

use std::collections::HashMap;
use std::time::{Duration, Instant};
use teleop_live::relay::{Relay, RelayConfig};
use teleop_netsim::{LinkConfig, LossConfig, LossModel, NetsimConfig};
use teleop_protocol::keys::{self, Topic};
use teleop_protocol::{decode, Message, StatsSource};
use zenoh::bytes::Encoding;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::{Sample, SampleKind};
use zenoh::Session;

/// A TCP port free at the time of the call (bound, read back, released).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn json_list(items: &[String]) -> String {
    format!("[{}]", items.iter().map(|e| format!("\"{e}\"")).collect::<Vec<_>>().join(","))
}

async fn open_peer(listen: &[String], connect: &[String]) -> Session {
    let mut config = zenoh::Config::default();
    config.insert_json5("mode", "\"peer\"").unwrap();
    config.insert_json5("listen/endpoints", &json_list(listen)).unwrap();
    config.insert_json5("connect/endpoints", &json_list(connect)).unwrap();
    config.insert_json5("scouting/multicast/enabled", "false").unwrap();
    zenoh::open(config).await.unwrap()
}

/// The four sessions of one test.
struct Networks {
    ground: Session,
    vehicle: Session,
    relay_ground: Session,
    relay_vehicle: Session,
}

async fn networks() -> Networks {
    let ground_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let vehicle_endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let relay_ground = open_peer(std::slice::from_ref(&ground_endpoint), &[]).await;
    let relay_vehicle = open_peer(std::slice::from_ref(&vehicle_endpoint), &[]).await;
    let ground = open_peer(&[], &[ground_endpoint]).await;
    let vehicle = open_peer(&[], &[vehicle_endpoint]).await;
    Networks { ground, vehicle, relay_ground, relay_vehicle }
}

async fn start_relay(n: &Networks, netsim: &NetsimConfig, config: &RelayConfig) -> Relay {
    Relay::start(n.relay_ground.clone(), n.relay_vehicle.clone(), netsim, config).await.unwrap()
}

async fn subscriber(session: &Session, key: &str) -> Subscriber<FifoChannelHandler<Sample>> {
    session.declare_subscriber(key.to_string()).await.unwrap()
}

/// Publishes probes on `key` from `from` until one arrives at `to` (zenoh
/// propagates declarations asynchronously, the relay declares its
/// publishers on first use), then drains the probes still in flight.
async fn wait_for_route(from: &Session, to: &Session, key: &str) {
    let sub = subscriber(to, key).await;
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        assert!(Instant::now() < deadline, "no route for {key} within 5 s");
        from.put(key.to_string(), b"probe".to_vec()).await.unwrap();
        if tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await.is_ok() {
            break;
        }
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
}

fn link(delay_s: f64) -> LinkConfig {
    LinkConfig { delay_s, ..LinkConfig::default() }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn payloads_cross_byte_for_byte_on_every_link_key_and_local_keys_do_not() {
    let n = networks().await;
    // Payload bound raised past the largest payload here (the default, one
    // teleop packet, is tested below).
    let config = RelayConfig { max_payload_bytes: 32_000, ..RelayConfig::default() };
    let relay = start_relay(&n, &NetsimConfig::default(), &config).await;
    wait_for_route(&n.ground, &n.vehicle, &keys::vehicle_key(99, Topic::Cmd)).await;
    wait_for_route(&n.vehicle, &n.ground, &keys::vehicle_key(99, Topic::State)).await;

    // Every topic that crosses, each way; payloads of every byte value and
    // of sizes 0 to 20 kB (beyond one zenoh batch, so fragmentation too).
    let payloads: Vec<Vec<u8>> = vec![
        Vec::new(),
        vec![0],
        (0..=255u8).collect(),
        (0..20_000u32).map(|i| (i * 7 % 251) as u8).collect(),
    ];
    let encoding = Encoding::from("application/x-teleop");
    for topic in [Topic::Cmd, Topic::Ping, Topic::State, Topic::Info, Topic::Pong] {
        let (from, to) = match topic.direction() {
            keys::Direction::Forward => (&n.ground, &n.vehicle),
            _ => (&n.vehicle, &n.ground),
        };
        let key = keys::vehicle_key(3, topic);
        let sub = subscriber(to, &keys::all_vehicles_key(topic)).await;
        // This key's route through the relay, proven by a probe (a blind
        // 100 ms wait missed it once on a slow machine), then the probes
        // dropped from this subscriber.
        wait_for_route(from, to, &key).await;
        let probes = sub.drain().count();
        assert!(probes >= 1, "{key}: the probe that proved the route never reached this subscriber");
        for payload in &payloads {
            from.put(key.clone(), payload.clone())
                .encoding(encoding.clone())
                .attachment(payload.len().to_le_bytes().to_vec())
                .await
                .unwrap();
        }
        for payload in &payloads {
            let sample = tokio::time::timeout(Duration::from_secs(2), sub.recv_async())
                .await
                .unwrap_or_else(|_| panic!("{key}: nothing within 2 s"))
                .unwrap();
            assert_eq!(sample.key_expr().as_str(), key);
            assert_eq!(sample.payload().to_bytes().as_ref(), payload.as_slice(), "{key}");
            assert_eq!(sample.encoding(), &encoding, "{key}");
            let attachment = sample.attachment().map(|a| a.to_bytes().to_vec());
            assert_eq!(attachment, Some(payload.len().to_le_bytes().to_vec()), "{key}");
        }
    }

    // Local topics (setpoints, stats, observer telemetry) are not relayed
    // either way: the networks are otherwise separate. A subscriber on the
    // sending side proves each put went out.
    let local: Vec<Topic> =
        Topic::ALL.into_iter().filter(|t| t.direction() == keys::Direction::Local).collect();
    assert!(
        local.contains(&Topic::Truth) && local.contains(&Topic::Record) && local.contains(&Topic::Setpoint)
    );
    for topic in local {
        for (from, to, side) in [(&n.ground, &n.vehicle, "ground"), (&n.vehicle, &n.ground, "vehicle")] {
            let across = subscriber(to, &keys::all_vehicles_key(topic)).await;
            let here = subscriber(from, &keys::all_vehicles_key(topic)).await;
            tokio::time::sleep(Duration::from_millis(100)).await;
            from.put(keys::vehicle_key(3, topic), b"stay".to_vec()).await.unwrap();
            let local_copy = tokio::time::timeout(Duration::from_secs(2), here.recv_async()).await;
            assert!(local_copy.is_ok(), "{topic:?} put on the {side} side was not seen there");
            let crossed = tokio::time::timeout(Duration::from_millis(300), across.recv_async()).await;
            assert!(crossed.is_err(), "{topic:?} crossed the relay from the {side} side");
        }
    }

    let stats = relay.stop().await;
    assert_eq!(stats.forward.publish_failures + stats.backward.publish_failures, 0);
    assert_eq!(stats.forward.link.packets_out, stats.forward.republished);
}

/// Sends `count` packets from `from` to `to` on `key` every `spacing` and
/// returns the one-way latencies (send call to receipt) in order.
async fn one_way_latencies_s(
    from: &Session,
    to: &Session,
    key: &str,
    count: u64,
    spacing: Duration,
) -> Vec<f64> {
    let sub = subscriber(to, key).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let receiver = tokio::spawn(async move {
        let mut arrivals = HashMap::new();
        while arrivals.len() < count as usize {
            match tokio::time::timeout(Duration::from_secs(3), sub.recv_async()).await {
                Ok(Ok(sample)) => {
                    let bytes = sample.payload().to_bytes();
                    if let Ok(seq) = <[u8; 8]>::try_from(bytes.as_ref()) {
                        arrivals.entry(u64::from_le_bytes(seq)).or_insert_with(Instant::now);
                    }
                }
                _ => break,
            }
        }
        arrivals
    });
    let mut sent = Vec::new();
    for seq in 0..count {
        sent.push(Instant::now());
        from.put(key.to_string(), seq.to_le_bytes().to_vec()).await.unwrap();
        tokio::time::sleep(spacing).await;
    }
    let arrivals = receiver.await.unwrap();
    assert_eq!(arrivals.len(), count as usize, "{key}: packets missing on a lossless link");
    (0..count).map(|seq| (arrivals[&seq] - sent[seq as usize]).as_secs_f64()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn measured_delay_matches_the_configured_one_in_each_direction() {
    let n = networks().await;
    // Different delays per direction, so a swapped pair would fail.
    let (forward_s, backward_s) = (0.050, 0.030);
    let netsim = NetsimConfig { forward: link(forward_s), backward: link(backward_s) };
    let relay = start_relay(&n, &netsim, &RelayConfig::default()).await;
    wait_for_route(&n.ground, &n.vehicle, &keys::vehicle_key(99, Topic::Cmd)).await;
    wait_for_route(&n.vehicle, &n.ground, &keys::vehicle_key(99, Topic::State)).await;

    let spacing = Duration::from_millis(10);
    let forward =
        one_way_latencies_s(&n.ground, &n.vehicle, &keys::vehicle_key(1, Topic::Cmd), 50, spacing).await;
    let backward =
        one_way_latencies_s(&n.vehicle, &n.ground, &keys::vehicle_key(1, Topic::State), 50, spacing).await;
    for (name, configured_s, samples) in
        [("forward", forward_s, &forward), ("backward", backward_s, &backward)]
    {
        let mean_s = samples.iter().sum::<f64>() / samples.len() as f64;
        let min_s = samples.iter().cloned().fold(f64::INFINITY, f64::min);
        println!("{name}: configured {configured_s} s, measured mean {mean_s:.6} s, min {min_s:.6} s");
        // Never early: the relay stamps a packet after the sender's put
        // started and releases it only once its line time has passed (0.1 ms
        // slack for the nanosecond rounding of the two clocks).
        assert!(min_s >= configured_s - 1e-4, "{name}: a packet arrived early ({min_s} s)");
        // Late by at most 10 ms on average: the delivery thread's condvar
        // wakes within tens of microseconds and two loopback zenoh hops take
        // well under 1 ms (about 0.5 ms in total measured here); the rest of
        // the margin absorbs scheduling on a loaded, shared 2-core machine.
        assert!(mean_s <= configured_s + 0.010, "{name}: mean {mean_s} s");
    }
    let stats = relay.stop().await;
    // Delay-line percentiles are the scheduled delays: exact with no jitter
    // (histogram precision 1/256).
    assert!((stats.forward.link.delay_p50.as_secs_f64() - forward_s).abs() <= forward_s / 256.0);
    assert!((stats.backward.link.delay_p99.as_secs_f64() - backward_s).abs() <= backward_s / 256.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bernoulli_loss_drops_about_the_configured_share() {
    let n = networks().await;
    let p = 0.25;
    let lossy = LinkConfig {
        loss: LossConfig { model: LossModel::Bernoulli, p, ..LossConfig::default() },
        ..link(0.0)
    };
    let netsim = NetsimConfig { forward: lossy, backward: link(0.0) };
    let relay = start_relay(&n, &netsim, &RelayConfig { seed: 11, ..RelayConfig::default() }).await;
    wait_for_route(&n.ground, &n.vehicle, &keys::vehicle_key(99, Topic::Cmd)).await;

    let key = keys::vehicle_key(1, Topic::Cmd);
    let sub = subscriber(&n.vehicle, &key).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let before = relay.stats().forward.link;
    let sent = 400u64;
    for seq in 0..sent {
        n.ground.put(key.clone(), seq.to_le_bytes().to_vec()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let mut received = 0u64;
    while tokio::time::timeout(Duration::from_millis(500), sub.recv_async()).await.is_ok() {
        received += 1;
    }
    let after = relay.stop().await.forward.link;
    // Binomial(400, 0.75): mean 300, sd 8.7; +-35 is 4 sd.
    let expected = sent as f64 * (1.0 - p);
    println!("sent {sent}, received {received}, expected {expected}");
    assert!((received as f64 - expected).abs() <= 35.0, "received {received} of {sent}");
    // Everything the line let out reached the vehicle (zenoh lost nothing).
    assert_eq!(after.packets_in - before.packets_in, sent);
    assert_eq!(after.packets_out - before.packets_out, received);
    assert_eq!(after.lost - before.lost, sent - received);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stats_are_published_on_the_stats_key_on_both_sides_and_decode() {
    let n = networks().await;
    let config = RelayConfig { name: "loop".into(), stats_interval_s: 0.2, ..RelayConfig::default() };
    let stats_key = keys::netsim_stats_key("loop");
    let ground_stats = subscriber(&n.ground, &stats_key).await;
    let vehicle_stats = subscriber(&n.vehicle, &stats_key).await;
    // Started and stopped on spawned tasks: the relay and its futures are
    // Send, as a runtime that spawns nodes needs.
    let (relay_ground, relay_vehicle) = (n.relay_ground.clone(), n.relay_vehicle.clone());
    let relay = tokio::spawn(async move {
        Relay::start(relay_ground, relay_vehicle, &NetsimConfig::default(), &config).await
    })
    .await
    .unwrap()
    .unwrap();
    wait_for_route(&n.ground, &n.vehicle, &keys::vehicle_key(99, Topic::Ping)).await;
    let sent_after_route = 20;
    for _ in 0..sent_after_route {
        n.ground.put(keys::vehicle_key(2, Topic::Ping), b"x".to_vec()).await.unwrap();
    }

    // Within 3 s the ground sees both directions, the forward one counting
    // at least the 20 pings sent after the route came up.
    let deadline = Instant::now() + Duration::from_secs(3);
    let (mut forward_seen, mut backward_seen) = (false, false);
    while !(forward_seen && backward_seen) {
        assert!(Instant::now() < deadline, "stats missing: forward {forward_seen}, backward {backward_seen}");
        let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_secs(1), ground_stats.recv_async()).await
        else {
            continue;
        };
        let decoded = decode(&sample.payload().to_bytes(), None).unwrap();
        let Message::LinkStats(stats) = decoded.envelope.message else { panic!("not LinkStats") };
        match stats.source {
            StatsSource::NetsimForward => forward_seen |= stats.packets_in >= sent_after_route,
            StatsSource::NetsimBackward => backward_seen = true,
            other => panic!("unexpected source {other:?}"),
        }
    }
    let sample =
        tokio::time::timeout(Duration::from_secs(1), vehicle_stats.recv_async()).await.unwrap().unwrap();
    assert!(matches!(
        decode(&sample.payload().to_bytes(), None).unwrap().envelope.message,
        Message::LinkStats(_)
    ));
    let stats = tokio::spawn(relay.stop()).await.unwrap();
    assert!(stats.forward.link.packets_in >= sent_after_route);
}

/// Issue 14's input bound: by default the relay carries payloads up to the
/// largest teleop packet and drops bigger ones on receipt, before they are
/// queued, counting each (published as `rejected`); packets after them
/// still cross.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_payloads_are_dropped_on_receipt_and_counted() {
    let n = networks().await;
    let config = RelayConfig { name: "bound".into(), stats_interval_s: 0.2, ..RelayConfig::default() };
    let limit = config.max_payload_bytes;
    assert_eq!(limit, teleop_protocol::codec::MAX_PACKET_LEN);
    let stats_sub = subscriber(&n.vehicle, &keys::netsim_stats_key("bound")).await;
    let relay = start_relay(&n, &NetsimConfig::default(), &config).await;
    let key = keys::vehicle_key(4, Topic::Cmd);
    wait_for_route(&n.ground, &n.vehicle, &key).await;
    let sub = subscriber(&n.vehicle, &key).await;
    tokio::time::sleep(Duration::from_millis(100)).await;
    let before = relay.stats().forward;
    // 20 oversized (one byte over the bound, and 100 kB: fragmented), then
    // one at the bound. Blocking congestion control: the sender's zenoh must
    // not drop the large ones itself (it did, under Drop and load), or the
    // count would vary. Not megabytes: the other tests of this file run
    // beside this one, and their own large payloads are sent under Drop.
    for i in 0..20 {
        let size = if i % 2 == 0 { limit + 1 } else { 100_000 };
        n.ground
            .put(key.clone(), vec![0xab; size])
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .unwrap();
    }
    n.ground.put(key.clone(), vec![7; limit]).await.unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(3), sub.recv_async()).await.unwrap().unwrap();
    assert_eq!(sample.payload().len(), limit, "only the payload at the bound crosses");
    let extra = tokio::time::timeout(Duration::from_millis(300), sub.recv_async()).await;
    assert!(extra.is_err(), "an oversized payload crossed");
    let after = relay.stats().forward;
    assert_eq!(after.oversized - before.oversized, 20);
    assert_eq!(after.link.packets_in - before.link.packets_in, 1, "oversized ones are never queued");
    // The published statistics say so.
    let deadline = Instant::now() + Duration::from_secs(3);
    loop {
        assert!(Instant::now() < deadline, "no forward statistics counting the 20 drops");
        let Ok(Ok(sample)) = tokio::time::timeout(Duration::from_secs(1), stats_sub.recv_async()).await
        else {
            continue;
        };
        let Message::LinkStats(stats) = decode(&sample.payload().to_bytes(), None).unwrap().envelope.message
        else {
            panic!("not LinkStats")
        };
        if stats.source == StatsSource::NetsimForward && stats.rejected >= 20 {
            break;
        }
    }
    relay.stop().await;
}

/// The ground may see a mirror token a moment before the relay counts it.
async fn wait_until_mirrored(relay: &Relay, count: usize) {
    let deadline = Instant::now() + Duration::from_secs(2);
    while relay.stats().mirrored_tokens != count {
        assert!(
            Instant::now() < deadline,
            "mirrored {} tokens, expected {count}",
            relay.stats().mirrored_tokens
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vehicle_liveliness_is_mirrored_on_the_ground_side() {
    let n = networks().await;
    let relay = start_relay(&n, &NetsimConfig::default(), &RelayConfig::default()).await;
    let alive =
        n.ground.liveliness().declare_subscriber(keys::all_vehicles_alive_key()).history(true).await.unwrap();
    let token = n.vehicle.liveliness().declare_token(keys::vehicle_alive_key(7)).await.unwrap();

    let sample = tokio::time::timeout(Duration::from_secs(5), alive.recv_async()).await.unwrap().unwrap();
    assert_eq!(sample.kind(), SampleKind::Put);
    assert_eq!(sample.key_expr().as_str(), keys::vehicle_alive_key(7));
    wait_until_mirrored(&relay, 1).await;

    token.undeclare().await.unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(5), alive.recv_async()).await.unwrap().unwrap();
    assert_eq!(sample.kind(), SampleKind::Delete);
    assert_eq!(sample.key_expr().as_str(), keys::vehicle_alive_key(7));

    // A token alive when the relay stops goes with it.
    let _token = n.vehicle.liveliness().declare_token(keys::vehicle_alive_key(8)).await.unwrap();
    let sample = tokio::time::timeout(Duration::from_secs(5), alive.recv_async()).await.unwrap().unwrap();
    assert_eq!(
        (sample.kind(), sample.key_expr().as_str()),
        (SampleKind::Put, keys::vehicle_alive_key(8).as_str())
    );
    wait_until_mirrored(&relay, 1).await;
    let stats = relay.stop().await;
    assert_eq!(stats.mirrored_tokens, 0, "mirrors undeclared at stop");
    let sample = tokio::time::timeout(Duration::from_secs(5), alive.recv_async()).await.unwrap().unwrap();
    assert_eq!(sample.kind(), SampleKind::Delete);
}

/// Issue 14: a flood of tokens on the vehicle side cannot grow the relay's
/// mirror past its bound; the excess and keys that are not a vehicle's are
/// refused and counted, and a token that leaves makes room again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_liveliness_mirror_is_bounded_and_counts_what_it_refuses() {
    let n = networks().await;
    let config = RelayConfig { max_mirrored_tokens: 8, ..RelayConfig::default() };
    let relay = start_relay(&n, &NetsimConfig::default(), &config).await;
    let mut tokens = Vec::new();
    for id in 1..=20u32 {
        tokens.push(n.vehicle.liveliness().declare_token(keys::vehicle_alive_key(id)).await.unwrap());
    }
    // Not a vehicle's key (a leading zero), though under teleop/alive/v/*.
    let _odd = n.vehicle.liveliness().declare_token("teleop/alive/v/007").await.unwrap();
    let deadline = Instant::now() + Duration::from_secs(5);
    while relay.stats().mirror_refused < 13 {
        assert!(Instant::now() < deadline, "refused {} of 13", relay.stats().mirror_refused);
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let stats = relay.stats();
    assert_eq!((stats.mirrored_tokens, stats.mirror_refused), (8, 13), "{stats:?}");
    // The ground side holds exactly the eight.
    let replies = n.ground.liveliness().get(keys::all_vehicles_alive_key()).await.unwrap();
    let mut seen = 0;
    while let Ok(reply) = tokio::time::timeout(Duration::from_secs(2), replies.recv_async()).await {
        let Ok(reply) = reply else { break };
        seen += usize::from(reply.result().is_ok());
    }
    assert_eq!(seen, 8);
    relay.stop().await;
}
