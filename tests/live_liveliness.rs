//! Issue 14: strangers' zenoh peers on the ground's network, without TLS.
//! Found in session 8: a raw zenoh 1.10 peer that merely joined the
//! ground network while a vehicle flew stopped the ground's control loop
//! for good (its task parked, never woken; no error; every thread idle),
//! and the vehicle fell into its failsafe. Two things were at work:
//! - the reproduction's own monitor took states through a bounded channel
//!   it did not drain while the stranger ran; once full, it blocked the
//!   zenoh thread delivering to it, and with it this process's stranger,
//!   which then stopped reading its sockets: a deaf peer;
//! - a deaf peer stalled the ground's loop while the loop ran as a task on
//!   the process's shared tokio runtime. Since the loop runs on a thread
//!   and runtime of its own (`teleop_live::sched::spawn_control_loop`),
//!   all four strangers below leave the flight alone; with the loop back
//!   on the shared runtime, all four stop it.
//!
//! The strangers: one that comes and goes twice with the vehicle's token;
//! one stopped with SIGSTOP while subscribed to everything; one alive that
//! never reads (its stdout a full pipe); one deaf that holds the vehicle's
//! token.

mod support;

use std::time::Duration;
use support::*;
use teleop_protocol::keys;
use teleop_protocol::VehicleMode;

const TARGET: [f64; 3] = [0.0, 0.0, 1.2];

/// Vehicle 3, armed at start at `TARGET`, on the relay's vehicle side.
fn spawn_vehicle_3(dir: &std::path::Path, vehicle_ep: &str) -> Node {
    Node::spawn(
        "vehicle",
        &vehicle_args(
            "3",
            "k.key",
            vehicle_ep,
            &["--set", "vehicle.initial.position_m=[0.0,0.0,1.2]", "--set", "vehicle.armed_at_start=true"],
        ),
        dir,
    )
}

/// A ground holding every vehicle at `TARGET`, with `extra` arguments.
fn spawn_hover_ground(dir: &std::path::Path, ground_ep: &str, extra: &[&str]) -> Node {
    let mut args = extra.to_vec();
    args.extend(["--set", "ground.reference.position_m=[0.0,0.0,1.2]"]);
    Node::spawn("ground", &hover_ground_args(ground_ep, "k.key", &args), dir)
}

/// Vehicle 3 has held `TARGET` within 5 cm for 1 s and is in Remote.
fn wait_flying(monitor: &Monitor, dir: &std::path::Path) {
    let settled = monitor.wait_settled(3, TARGET, 0.05, Duration::from_secs(1), Duration::from_secs(30));
    assert!(settled.is_some(), "never held ({}); logs in {}", monitor.describe_latest(3), dir.display());
    let remote = monitor.wait_for(3, Duration::from_secs(10), |s| s.mode == VehicleMode::Remote);
    assert!(remote.is_some(), "the ground never took control; logs in {}", dir.display());
}

#[test]
fn a_strangers_peer_on_the_ground_network_does_not_stop_the_flight() {
    let _serial = exclusive();
    let dir = workdir("liveliness");
    let relay = spawn_relay(&dir, "50ms", "0ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = spawn_vehicle_3(&dir, vehicle_ep);
    let monitor = Monitor::connect(vehicle_ep);
    let _ground = spawn_hover_ground(&dir, ground_ep, &[]);
    wait_flying(&monitor, &dir);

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

/// A stranger's peer that joins the ground's network and then stops
/// reading (its process stopped with SIGSTOP for 9 s, within zenoh's 10 s
/// lease) must not stall the ground. The ground publishes its records too
/// (`--telemetry`, 500 a second), so that what it sends the stranger
/// (about 0.7 MB/s) fills the loopback socket's 4 MB send buffer well
/// before the stop ends: from then on the ground's sends to the stranger
/// are dropped (data is published with congestion control `drop`); they
/// never block the control loop.
#[test]
fn a_strangers_peer_that_stops_reading_does_not_stop_the_flight() {
    let _serial = exclusive();
    let dir = workdir("stalled-peer");
    let relay = spawn_relay(&dir, "50ms", "10ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = spawn_vehicle_3(&dir, vehicle_ep);
    let monitor = Monitor::connect(vehicle_ep);
    let _ground = spawn_hover_ground(&dir, ground_ep, &["--telemetry"]);
    wait_flying(&monitor, &dir);

    // The stranger: `teleop echo` subscribed to everything, unauthenticated,
    // on the ground network; heard from for 1 s, then stopped for 9 s.
    let stranger = Node::spawn("stranger", &["echo", "teleop/**", "--connect", ground_ep], &dir);
    std::thread::sleep(Duration::from_secs(1));
    let pid = stranger.pid().to_string();
    assert!(std::process::Command::new("kill").args(["-STOP", &pid]).status().unwrap().success());
    monitor.drain();
    std::thread::sleep(Duration::from_secs(9));
    let during = monitor.drain();
    assert!(std::process::Command::new("kill").args(["-CONT", &pid]).status().unwrap().success());
    assert!(during.len() > 300, "{} states in 9 s", during.len());
    let modes: Vec<VehicleMode> = during.iter().map(|(_, s)| s.mode).collect();
    assert!(
        modes.iter().all(|m| *m == VehicleMode::Remote),
        "left Remote while the stranger was stopped; logs in {}",
        dir.display()
    );
    let worst = during.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.05, "moved {worst} m off target");
}

/// A stranger's peer that stays alive but stops reading: `teleop echo`
/// subscribed to everything, its stdout a pipe nobody reads. Once the
/// pipe is full its printing blocks, its subscriber's channel fills and
/// its zenoh stops reading the socket, while its keep-alives keep its
/// session open for as long as it likes. The ground must fly on.
#[test]
fn a_strangers_peer_that_never_reads_but_stays_alive_does_not_stop_the_flight() {
    let _serial = exclusive();
    let dir = workdir("deaf-peer");
    let relay = spawn_relay(&dir, "50ms", "10ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = spawn_vehicle_3(&dir, vehicle_ep);
    let monitor = Monitor::connect(vehicle_ep);
    let _ground = spawn_hover_ground(&dir, ground_ep, &["--telemetry"]);
    wait_flying(&monitor, &dir);

    let mut stranger = std::process::Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["echo", "teleop/**", "--connect", ground_ep])
        .current_dir(&dir)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    monitor.drain();
    std::thread::sleep(Duration::from_secs(10));
    let during = monitor.drain();
    let alive = stranger.try_wait().unwrap().is_none();
    let _ = stranger.kill();
    let _ = stranger.wait();
    assert!(alive, "the stranger exited: the test did not test");
    assert!(during.len() > 500, "{} states in 10 s", during.len());
    let modes: Vec<VehicleMode> = during.iter().map(|(_, s)| s.mode).collect();
    assert!(
        modes.iter().all(|m| *m == VehicleMode::Remote),
        "left Remote while the stranger would not read: {:?}; logs in {}",
        modes.iter().filter(|m| **m != VehicleMode::Remote).take(3).collect::<Vec<_>>(),
        dir.display()
    );
    let worst = during.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.05, "moved {worst} m off target");
}

/// The stranger of the first test, deaf: its subscriber's callback blocks
/// (as a full bounded channel would), so its zenoh stops reading while its
/// session stays open; and it holds a liveliness token for the flying
/// vehicle's id. This test has no monitor: the stranger's zenoh, blocked,
/// is this process's. The vehicle's own log says whether it left Remote.
#[test]
fn a_deaf_strangers_peer_holding_the_vehicles_token_does_not_stop_the_flight() {
    let _serial = exclusive();
    let dir = workdir("deaf-token");
    let relay = spawn_relay(&dir, "50ms", "10ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let vehicle = spawn_vehicle_3(&dir, vehicle_ep);
    let ground = spawn_hover_ground(&dir, ground_ep, &[]);
    let deadline = std::time::Instant::now() + Duration::from_secs(20);
    while !plain_log(&dir.join("vehicle.log")).contains("to=Remote") {
        assert!(
            std::time::Instant::now() < deadline,
            "the ground never took control; logs in {}",
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let (release, blocked) = std::sync::mpsc::channel::<()>();
    let blocked = std::sync::Mutex::new(blocked);
    let (stranger, token, subscriber) = runtime.block_on(async {
        let mut config = zenoh::Config::default();
        config.insert_json5("mode", "\"peer\"").unwrap();
        config.insert_json5("connect/endpoints", &format!("[\"{ground_ep}\"]")).unwrap();
        config.insert_json5("scouting/multicast/enabled", "false").unwrap();
        let stranger = zenoh::open(config).await.unwrap();
        let token = stranger.liveliness().declare_token(keys::vehicle_alive_key(3)).await.unwrap();
        let subscriber = stranger
            .declare_subscriber("teleop/**")
            .callback(move |_| {
                let _ = blocked.lock().unwrap().recv();
            })
            .await
            .unwrap();
        (stranger, token, subscriber)
    });
    std::thread::sleep(Duration::from_secs(8));
    let vehicle_log = plain_log(&dir.join("vehicle.log"));
    let ground_alive = plain_log(&dir.join("ground.log"));
    drop(release);
    drop(subscriber);
    drop(token);
    runtime.block_on(async { stranger.close().await.unwrap() });
    assert!(
        !vehicle_log.contains("to=Failsafe"),
        "the vehicle fell into its failsafe while the stranger was deaf:\n{vehicle_log}"
    );
    assert!(!ground_alive.contains("vehicle detached"), "the ground detached its vehicle:\n{ground_alive}");
    assert!(vehicle.interrupt(Duration::from_secs(10)).is_some());
    assert!(ground.interrupt(Duration::from_secs(10)).is_some());
}

/// Without TLS a stranger can declare any number of vehicle tokens on the
/// ground network: the ground tracks at most 1,024 (vehicle 3's among
/// them, from the relay's mirror), ignores the rest and counts them, and
/// flies on.
#[test]
fn the_ground_tracks_a_bounded_number_of_liveliness_tokens_and_counts_the_rest() {
    let _serial = exclusive();
    let dir = workdir("many-tokens");
    let relay = spawn_relay(&dir, "20ms", "5ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = spawn_vehicle_3(&dir, vehicle_ep);
    let monitor = Monitor::connect(vehicle_ep);
    let ground = spawn_hover_ground(&dir, ground_ep, &[]);
    let remote = monitor.wait_for(3, Duration::from_secs(20), |s| s.mode == VehicleMode::Remote);
    assert!(remote.is_some(), "the ground never took control; logs in {}", dir.display());

    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    const STRANGER_TOKENS: u32 = 1_500;
    let (stranger, tokens) = runtime.block_on(async {
        let mut config = zenoh::Config::default();
        config.insert_json5("mode", "\"peer\"").unwrap();
        config.insert_json5("connect/endpoints", &format!("[\"{ground_ep}\"]")).unwrap();
        config.insert_json5("scouting/multicast/enabled", "false").unwrap();
        let stranger = zenoh::open(config).await.unwrap();
        let mut tokens = Vec::new();
        for n in 0..STRANGER_TOKENS {
            tokens
                .push(stranger.liveliness().declare_token(keys::vehicle_alive_key(1_000 + n)).await.unwrap());
        }
        (stranger, tokens)
    });
    monitor.drain();
    std::thread::sleep(Duration::from_secs(2));
    let after = monitor.drain();
    assert!(after.len() > 100, "{} states in 2 s", after.len());
    assert!(
        after.iter().all(|(_, s)| s.mode == VehicleMode::Remote),
        "left Remote; logs in {}",
        dir.display()
    );
    assert!(ground.interrupt(Duration::from_secs(10)).is_some(), "the ground did not stop");
    drop(tokens);
    runtime.block_on(async { stranger.close().await.unwrap() });
    let log = plain_log(&dir.join("ground.log"));
    let down = log.lines().find(|l| l.contains("ground node down")).unwrap_or_else(|| panic!("{log}"));
    // 1,024 tracked: vehicle 3's and the stranger's first 1,023.
    let expected = STRANGER_TOKENS - 1_023;
    assert!(down.contains(&format!("tokens_ignored={expected}")), "{down}");
    assert!(log.contains("liveliness tokens past the bound are ignored"), "{log}");
}
