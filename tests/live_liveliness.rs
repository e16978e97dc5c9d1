//! Issue 14, open: a stranger's zenoh peer on the ground's network. Found
//! in session 8 and kept here as its reproduction (ignored until fixed):
//! a raw zenoh 1.10 peer (default configuration) that merely connects to
//! the relay's ground-side listener while a vehicle flies stops the
//! ground's control loop for good: its task parks in `Publisher::put`
//! (gdb: every thread idle), no error, the process alive; the vehicle
//! times out into its failsafe and lands. The same happens with liveliness
//! tokens for the vehicle's id and without, with and without the stranger
//! closing its session, and with gossip scouting off in the ground
//! (`{ scouting: { gossip: { enabled: false } } }`). Run with `cargo test
//! --test live_liveliness -- --ignored`.

mod support;

use std::time::Duration;
use support::*;
use teleop_protocol::keys;
use teleop_protocol::VehicleMode;

const TARGET: [f64; 3] = [0.0, 0.0, 1.2];

#[test]
#[ignore = "issue 14: a stranger peer joining the ground network stalls the ground (reproduction)"]
fn a_strangers_peer_on_the_ground_network_does_not_stop_the_flight() {
    let _serial = exclusive();
    let dir = workdir("liveliness");
    let relay = spawn_relay(&dir, "50ms", "0ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = Node::spawn(
        "vehicle",
        &vehicle_args(
            "3",
            "k.key",
            vehicle_ep,
            &["--set", "vehicle.initial.position_m=[0.0,0.0,1.2]", "--set", "vehicle.armed_at_start=true"],
        ),
        &dir,
    );
    let monitor = Monitor::connect(vehicle_ep);
    let _ground = Node::spawn(
        "ground",
        &hover_ground_args(ground_ep, "k.key", &["--set", "ground.reference.position_m=[0.0,0.0,1.2]"]),
        &dir,
    );
    let settled = monitor.wait_settled(3, TARGET, 0.05, Duration::from_secs(1), Duration::from_secs(30));
    assert!(settled.is_some(), "never held ({}); logs in {}", monitor.describe_latest(3), dir.display());

    // The stranger: a default zenoh peer on the ground's network, with a
    // liveliness token for the flying vehicle's id, held 1 s, twice.
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    for _ in 0..2 {
        runtime.block_on(async {
            let mut config = zenoh::Config::default();
            config.insert_json5("mode", "\"peer\"").unwrap();
            config.insert_json5("connect/endpoints", &format!("[\"{ground_ep}\"]")).unwrap();
            config.insert_json5("scouting/multicast/enabled", "false").unwrap();
            let stranger = zenoh::open(config).await.unwrap();
            let mut tokens = Vec::new();
            for id in [3u32] {
                tokens.push(stranger.liveliness().declare_token(keys::vehicle_alive_key(id)).await.unwrap());
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
            for token in tokens {
                token.undeclare().await.unwrap();
            }
            stranger.close().await.unwrap();
        });
    }
    // The vehicle keeps its ground: Remote and on target for the next 3 s
    // (a detached vehicle falls into its failsafe 0.5 s after the last
    // command).
    monitor.drain();
    std::thread::sleep(Duration::from_secs(3));
    let after = monitor.drain();
    assert!(after.len() > 100, "{} states in 3 s", after.len());
    let modes: Vec<VehicleMode> = after.iter().map(|(_, s)| s.mode).collect();
    assert!(
        modes.iter().all(|m| *m == VehicleMode::Remote),
        "left Remote: {modes:?}; logs in {}",
        dir.display()
    );
    let worst = after.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.05, "moved {worst} m off target");
    let log = std::fs::read_to_string(dir.join("ground.log")).unwrap();
    assert!(!log.contains("vehicle detached"), "the ground detached its vehicle:\n{log}");
}
