//! Issue 13, end to end with spawned `teleop` processes on loopback: a
//! vehicle with no ground stays disarmed with its motors still; it flies
//! only once a ground arms it (with a key derived for that vehicle alone);
//! a second ground with the same fleet key is refused while the first holds
//! the control lease; a key derived for another vehicle cannot command it.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};
use support::*;
use teleop_protocol::VehicleMode;

const TARGET: [f64; 3] = [0.0, 0.0, 1.0];

fn ground<'a>(ground_ep: &'a str, key: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "ground",
        "--key",
        key,
        "--connect",
        ground_ep,
        "--listen",
        "tcp/127.0.0.1:0",
        "--set",
        "ground.reference.kind=\"hover\"",
        "--set",
        "ground.reference.position_m=[0.0,0.0,1.0]",
    ];
    args.extend_from_slice(extra);
    args
}

fn keygen(dir: &std::path::Path, args: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "keygen {args:?}: {out:?}");
}

#[test]
fn only_the_arming_ground_in_control_flies_the_vehicle() {
    let _serial = exclusive();
    let dir = workdir("safety");
    // Vehicle 4 gets its own key; vehicle 5's key is the "stolen" one.
    keygen(&dir, &["keygen", "--vehicle", "4", "--fleet-key", "k.key", "v4.key"]);
    keygen(&dir, &["keygen", "--vehicle", "5", "--fleet-key", "k.key", "v5.key"]);
    let (gp, vp) = (free_port(), free_port());
    let (ground_ep, vehicle_ep) = (endpoint(gp), endpoint(vp));
    let _netsim = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--delay",
            "20ms",
            "--jitter",
            "5ms",
            "--ground-listen",
            &ground_ep,
            "--vehicle-listen",
            &vehicle_ep,
        ],
        &dir,
    );
    std::thread::sleep(Duration::from_millis(500));
    let _vehicle = Node::spawn(
        "vehicle",
        &[
            "vehicle",
            "--id",
            "4",
            "--key",
            "v4.key",
            "--connect",
            &vehicle_ep,
            "--listen",
            "tcp/127.0.0.1:0",
            "--set",
            "vehicle.ground_plane=true",
            "--set",
            "vehicle.actuation.kind=\"motors\"",
        ],
        &dir,
    );
    let monitor = Monitor::connect(&vehicle_ep);

    // 1. No ground, then a ground holding only vehicle 5's key (it cannot
    // sign for vehicle 4): 10 s on end disarmed, rotors still, on the ground.
    let thief = Node::spawn("thief", &ground(&ground_ep, "v5.key", &["--arm"]), &dir);
    let start = Instant::now();
    let mut seen = 0;
    while start.elapsed() < Duration::from_secs(10) {
        for (id, s) in monitor.drain() {
            if id == 4 {
                seen += 1;
                assert_eq!(s.mode, VehicleMode::Disarmed, "armed without its ground: {s:?}");
                assert_eq!(s.motor_speeds_rad_s, [0.0; 4], "motors spun: {s:?}");
                assert!(s.position_m[2].abs() < 1e-9, "left the ground: {s:?}");
            }
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(seen > 100, "too few states seen ({seen}); logs in {}", dir.display());
    thief.kill();

    // 2. The fleet's ground arms it and flies it to 1 m.
    let first = Node::spawn("ground1", &ground(&ground_ep, "k.key", &["--arm"]), &dir);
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

    // 3. A second ground with the same fleet key and another target is refused.
    let second = Node::spawn(
        "ground2",
        &ground(&ground_ep, "k.key", &["--arm", "--set", "ground.reference.position_m=[3.0,0.0,2.0]"]),
        &dir,
    );
    std::thread::sleep(Duration::from_secs(4));
    let during = monitor.drain();
    assert!(!during.is_empty());
    let worst = during.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.1, "the second ground moved the vehicle {worst} m; logs in {}", dir.display());
    assert!(during.iter().all(|(_, s)| s.lease_ground_id == holder && s.mode == VehicleMode::Remote));
    second.kill();
    first.kill();
}
