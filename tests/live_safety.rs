//! Issue 13, end to end with spawned `teleop` processes on loopback: a
//! vehicle with no ground stays disarmed with its motors still; it flies
//! only once a ground arms it (with a key derived for that vehicle alone);
//! a second ground with the same fleet key is refused while the first holds
//! the control lease; a key derived for another vehicle cannot command it;
//! a captured command stream replayed after both nodes restart is refused;
//! the pilot ignores a spoofed unsigned state.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};
use support::*;
use teleop_protocol::keys::{self, Topic};
use teleop_protocol::{encode, Envelope, Message, State, Time, VehicleMode};

const TARGET: [f64; 3] = [0.0, 0.0, 1.0];
const VEHICLE: &str = "4";

fn ground<'a>(ground_ep: &'a str, key: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args =
        hover_ground_args(ground_ep, key, &["--arm", "--set", "ground.reference.position_m=[0.0,0.0,1.0]"]);
    args.extend_from_slice(extra);
    args
}

/// Vehicle 4 on its own key, disarmed on the ground plane, with motors,
/// fenced within 2 m of the origin.
fn vehicle(vehicle_ep: &str) -> Vec<&str> {
    vehicle_args(
        VEHICLE,
        "v4.key",
        vehicle_ep,
        &[
            "--set",
            "vehicle.ground_plane=true",
            "--set",
            "vehicle.actuation.kind=\"motors\"",
            "--set",
            "vehicle.envelope.geofence.radius_m=2.0",
        ],
    )
}

fn keygen(dir: &std::path::Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "keygen {args:?}: {out:?}");
}

/// For `span`, every state of vehicle 4 says disarmed, rotors still, on
/// the ground; returns how many states that was.
fn assert_stays_disarmed(monitor: &Monitor, span: Duration, during: &str) -> usize {
    let start = Instant::now();
    let mut seen = 0;
    while start.elapsed() < span {
        for (id, s) in monitor.drain() {
            if id == 4 {
                seen += 1;
                assert_eq!(s.mode, VehicleMode::Disarmed, "armed {during}: {s:?}");
                assert_eq!(s.motor_speeds_rad_s, [0.0; 4], "motors spun {during}: {s:?}");
                assert!(s.position_m[2].abs() < 1e-9, "left the ground {during}: {s:?}");
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    seen
}

#[test]
fn only_the_arming_ground_in_control_flies_the_vehicle() {
    let _serial = exclusive();
    let dir = workdir("safety");
    // Vehicle 4 gets its own key; vehicle 5's key is the "stolen" one.
    keygen(&dir, &["keygen", "--vehicle", "4", "--fleet-key", "k.key", "v4.key"]);
    keygen(&dir, &["keygen", "--vehicle", "5", "--fleet-key", "k.key", "v5.key"]);
    let relay = spawn_relay(&dir, "20ms", "5ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let first_vehicle = Node::spawn("vehicle", &vehicle(vehicle_ep), &dir);
    let monitor = Monitor::connect(vehicle_ep);

    // 1. No ground, then a ground holding only vehicle 5's key (it cannot
    // sign for vehicle 4): 10 s on end disarmed, rotors still, on the ground.
    let thief = Node::spawn("thief", &ground(ground_ep, "v5.key", &[]), &dir);
    let seen =
        assert_stays_disarmed(&monitor, Duration::from_secs(10), "by a ground with another vehicle's key");
    assert!(seen > 100, "too few states seen ({seen}); logs in {}", dir.display());
    thief.kill();

    // 2. The fleet's ground arms it and flies it to 1 m.
    let first = Node::spawn("ground1", &ground(ground_ep, "k.key", &[]), &dir);
    let settled = monitor.wait_settled(4, TARGET, 0.1, Duration::from_secs(1), Duration::from_secs(30));
    assert!(
        settled.is_some(),
        "the armed vehicle never held 1 m ({}); logs in {}",
        monitor.describe_latest(4),
        dir.display()
    );
    let holder =
        monitor.wait_for(4, Duration::from_secs(2), |s| s.lease_ground_id != 0).map(|s| s.lease_ground_id);
    let holder = holder.expect("the states name the ground in control");

    // A pilot's setpoint outside the vehicle's 2 m fence is refused by the
    // ground (with the reason in its log); the vehicle keeps holding.
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args([
            "pilot",
            "--id",
            VEHICLE,
            "--key",
            "k.key",
            "--connect",
            ground_ep,
            "--listen",
            "tcp/127.0.0.1:0",
        ])
        .args(["--once", "3,0,1,0"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(out.status.success(), "pilot --once: {out:?}");
    let log = std::fs::read_to_string(dir.join("ground1.log")).unwrap();
    assert!(
        log.contains("outside vehicle 4's geofence"),
        "the ground took the setpoint; logs in {}",
        dir.display()
    );
    let after = monitor.drain();
    assert!(after.iter().all(|(_, s)| distance(s.position_m, TARGET) < 0.1), "the refused setpoint moved it");

    // 3. A second ground with the same fleet key and another target is refused.
    let second = Node::spawn(
        "ground2",
        &ground(ground_ep, "k.key", &["--set", "ground.reference.position_m=[3.0,0.0,2.0]"]),
        &dir,
    );
    std::thread::sleep(Duration::from_secs(4));
    let during = monitor.drain();
    assert!(!during.is_empty());
    let worst = during.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.1, "the second ground moved the vehicle {worst} m; logs in {}", dir.display());
    assert!(during.iter().all(|(_, s)| s.lease_ground_id == holder && s.mode == VehicleMode::Remote));

    // A third ground takes control explicitly and flies toward 3 m, out of
    // the fence: the vehicle lands itself on leaving it, whatever the
    // commands say, and stays disarmed.
    let third = Node::spawn(
        "ground3",
        &ground(ground_ep, "k.key", &["--takeover", "--set", "ground.reference.position_m=[3.0,0.0,1.0]"]),
        &dir,
    );
    let taken = monitor
        .wait_for(4, Duration::from_secs(10), |s| s.lease_ground_id != holder && s.lease_ground_id != 0);
    assert!(taken.is_some(), "no takeover ({}); logs in {}", monitor.describe_latest(4), dir.display());
    let exit = monitor.wait_for(4, Duration::from_secs(20), |s| s.mode == VehicleMode::Failsafe);
    let exit = exit.unwrap_or_else(|| {
        panic!("no fence landing ({}); logs in {}", monitor.describe_latest(4), dir.display())
    });
    let radius = exit.position_m[0].hypot(exit.position_m[1]);
    assert!((1.9..2.5).contains(&radius), "the landing began {radius} m out");
    let landed = monitor.wait_for(4, Duration::from_secs(15), |s| s.mode == VehicleMode::Disarmed);
    assert!(
        landed.is_some_and(|s| s.position_m[2].abs() < 1e-9),
        "no touchdown ({})",
        monitor.describe_latest(4)
    );
    monitor.drain();
    std::thread::sleep(Duration::from_secs(2));
    assert!(
        monitor.drain().iter().all(|(_, s)| s.mode == VehicleMode::Disarmed),
        "flew again after the fence landing"
    );
    third.kill();

    // 4. Both nodes restart; the command stream captured on the vehicle's
    // network (Arms included) is replayed into the new vehicle at its old
    // pace: refused, the vehicle stays disarmed.
    let captured = monitor.drain_commands();
    assert!(captured.len() > 1000, "captured only {} commands", captured.len());
    second.kill();
    first.kill();
    first_vehicle.kill();
    // Until the old vehicle's last states are out of the monitor's queue.
    let mut quiet_since = Instant::now();
    while quiet_since.elapsed() < Duration::from_secs(1) {
        if !monitor.drain().is_empty() {
            quiet_since = Instant::now();
        }
        std::thread::sleep(Duration::from_millis(50));
    }

    // 5. Meanwhile the pilot, with no vehicle up, is fed forged unsigned
    // states on the ground's network: it keeps waiting for a verified one.
    let ground_side = Monitor::connect(ground_ep);
    let mut pilot = Node::spawn(
        "pilot",
        &["pilot", "--id", VEHICLE, "--key", "k.key", "--connect", ground_ep, "--listen", "tcp/127.0.0.1:0"],
        &dir,
    );
    let forged =
        State { seq: 1, position_m: [50.0, 50.0, 50.0], mode: VehicleMode::Remote, ..monitor_state() };
    let state_key = keys::vehicle_key(4, Topic::State);
    for seq in 1..=100 {
        let message = Message::State(State { seq, ..forged });
        ground_side.put(&state_key, encode(&Envelope { vehicle_id: 4, message }, None, Time::ZERO).unwrap());
        std::thread::sleep(Duration::from_millis(30));
    }
    assert!(pilot.exited().is_none(), "the pilot took a forged state; logs in {}", dir.display());

    let _vehicle = Node::spawn("vehicle-restarted", &vehicle(vehicle_ep), &dir);
    monitor.wait_for(4, Duration::from_secs(10), |_| true).expect("the restarted vehicle publishes");
    let replay_start = Instant::now();
    let cmd_key = keys::vehicle_key(4, Topic::Cmd);
    for (i, bytes) in captured.iter().enumerate().take(1500) {
        monitor.put(&cmd_key, bytes.clone());
        if i % 10 == 0 {
            std::thread::sleep(Duration::from_millis(20));
        }
    }
    let replay_s = replay_start.elapsed().as_secs_f64();
    assert_stays_disarmed(&monitor, Duration::from_secs(3), "by a replayed command stream");
    assert!(replay_s > 2.0, "the replay took {replay_s} s: too fast to stand for a stream");

    // The pilot, given a verified state at last, moves on (and, with no
    // terminal here, stops saying so).
    let deadline = Instant::now() + Duration::from_secs(10);
    while pilot.exited().is_none() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(100));
    }
    let log = std::fs::read_to_string(dir.join("pilot.log")).unwrap_or_default();
    assert!(log.contains("needs a terminal"), "the pilot never took the genuine state: {log}");
}

/// A plausible state to forge from.
fn monitor_state() -> State {
    State {
        seq: 0,
        sample_time_vehicle: Time::ZERO,
        position_m: [0.0; 3],
        velocity_m_s: [0.0; 3],
        world_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
        omega_body_rad_s: [0.0; 3],
        motor_speeds_rad_s: [0.0; 4],
        mode: VehicleMode::Disarmed,
        acting_cmd_seq: 0,
        acting_since_vehicle: Time::ZERO,
        arrival_cmd_seq: 0,
        arrival_vehicle: Time::ZERO,
        lease_ground_id: 0,
    }
}

/// A minute with no ground at all: a simulated vehicle and a Pixhawk
/// vehicle (the PX4 emulator, `teleop px4-emu`, over UDP) stay disarmed;
/// the autopilot never receives a setpoint, an OFFBOARD or an ARM request.
#[test]
fn without_a_ground_neither_plant_arms_in_a_minute() {
    let _serial = exclusive();
    let dir = workdir("no-ground");
    for id in ["6", "7"] {
        keygen(&dir, &["keygen", "--vehicle", id, "--fleet-key", "k.key", &format!("v{id}.key")]);
    }
    let relay = spawn_relay(&dir, "20ms", "5ms");
    let vehicle_ep = relay.vehicle_ep.as_str();
    let udp_port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (listen, connect) = (format!("udp:127.0.0.1:{udp_port}"), format!("udpout:127.0.0.1:{udp_port}"));
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch3-flight-pixhawk.toml");
    let _emu = Node::spawn("px4-emu", &["px4-emu", "--listen", &listen, "--scenario", scenario], &dir);
    std::thread::sleep(Duration::from_millis(300));
    let _pixhawk = Node::spawn(
        "vehicle-pixhawk",
        &vehicle_args(
            "6",
            "v6.key",
            vehicle_ep,
            &["--scenario", scenario, "--plant", "pixhawk", "--mavlink", &connect],
        ),
        &dir,
    );
    let _sim = Node::spawn(
        "vehicle-sim",
        &vehicle_args("7", "v7.key", vehicle_ep, &["--set", "vehicle.ground_plane=true"]),
        &dir,
    );
    let monitor = Monitor::connect(vehicle_ep);
    let start = Instant::now();
    let mut seen = [0usize; 2];
    while start.elapsed() < Duration::from_secs(60) {
        for (id, s) in monitor.drain() {
            assert_eq!(s.mode, VehicleMode::Disarmed, "vehicle {id} armed with no ground: {s:?}");
            if id == 7 {
                assert_eq!(s.motor_speeds_rad_s, [0.0; 4], "motors spun: {s:?}");
                assert!(s.position_m[2].abs() < 1e-9, "left the ground: {s:?}");
            }
            if let Some(n) = [6, 7].iter().position(|v| *v == id).map(|i| &mut seen[i]) {
                *n += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(seen.iter().all(|n| *n > 1000), "states seen per vehicle: {seen:?}; logs in {}", dir.display());
    // The emulator reports once a second what it received.
    let log = without_ansi_colours(&std::fs::read_to_string(dir.join("px4-emu.log")).unwrap());
    let reports: Vec<&str> = log.lines().filter(|l| l.contains("arm_requests")).collect();
    assert!(reports.len() >= 55, "{} emulator reports; logs in {}", reports.len(), dir.display());
    let linked = reports.iter().filter(|l| l.contains("peer=Some")).count();
    assert!(linked >= 50, "the backend never reached the emulator ({linked} reports with a peer)");
    for line in &reports {
        assert!(line.contains("armed false"), "the autopilot armed: {line}");
        for field in ["setpoints=0", "offboard_requests=0", "arm_requests=0"] {
            assert!(line.contains(field), "{field} expected: {line}");
        }
    }
}

/// The log's text without the terminal colour codes `tracing` writes.
fn without_ansi_colours(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // ESC [ ... m
            for c in chars.by_ref() {
                if c == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}
