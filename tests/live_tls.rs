//! Issue 14 end to end: the README's by-hand recipe with mutual TLS
//! (`teleop certs`, then `--tls-dir` on the relay, a vehicle and the ground,
//! over QUIC), spawned as separate processes on loopback ports picked at
//! run time. The vehicle is armed by the ground and flown for six seconds:
//! it never falls into its failsafe (a flapping secure link would put it
//! there: zenoh 1.10's TLS-over-TCP did), and the ground both sent commands
//! and received states the whole time. A vehicle whose certificate comes
//! from another CA is never attached.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};
use support::*;

fn teleop(dir: &std::path::Path, args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "teleop {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn quic(port: u16) -> String {
    format!("quic/127.0.0.1:{port}")
}

#[test]
fn a_vehicle_flies_through_the_relay_over_mutual_tls_and_a_foreign_one_is_kept_out() {
    let _serial = exclusive();
    let dir = workdir("tls");
    teleop(&dir, &["keygen", "--vehicle", "1", "--fleet-key", "k.key", "v1.key"]);
    teleop(&dir, &["keygen", "--vehicle", "2", "--fleet-key", "k.key", "v2.key"]);
    teleop(&dir, &["certs", "certs"]);
    // Another fleet's CA and vehicle certificate.
    teleop(&dir, &["certs", "other", "--node", "vehicle-2"]);
    let (ground_ep, vehicle_ep) = (quic(free_port()), quic(free_port()));
    let _relay = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--tls-dir",
            "certs",
            "--delay",
            "50ms",
            "--ground-listen",
            &ground_ep,
            "--vehicle-listen",
            &vehicle_ep,
        ],
        &dir,
    );
    std::thread::sleep(Duration::from_millis(500));
    let vehicle = |id: &'static str, key: &'static str, certs: &'static str| {
        vec![
            "vehicle",
            "--id",
            id,
            "--key",
            key,
            "--tls-dir",
            certs,
            "--connect",
            &vehicle_ep,
            "--listen",
            "quic/127.0.0.1:0",
            "--set",
            "vehicle.ground_plane=true",
        ]
        .into_iter()
        .map(str::to_string)
        .collect::<Vec<_>>()
    };
    let args = vehicle("1", "v1.key", "certs");
    let _own = Node::spawn("vehicle1", &args.iter().map(String::as_str).collect::<Vec<_>>(), &dir);
    let args = vehicle("2", "v2.key", "other");
    let _foreign = Node::spawn("vehicle2", &args.iter().map(String::as_str).collect::<Vec<_>>(), &dir);
    let started = Instant::now();
    let ground = teleop(
        &dir,
        &[
            "ground",
            "--key",
            "k.key",
            "--tls-dir",
            "certs",
            "--connect",
            &ground_ep,
            "--listen",
            "quic/127.0.0.1:0",
            "--arm",
            "--duration",
            "9",
            "--set",
            "ground.reference.kind=\"hover\"",
            "--set",
            "ground.reference.position_m=[0.0,0.0,1.0]",
            "--set",
            "ground.forward_delay_nominal_s=0.055",
            "--set",
            "ground.backward_delay_nominal_s=0.055",
        ],
    );
    assert!(started.elapsed() < Duration::from_secs(30), "the ground ran {:?}", started.elapsed());
    let stdout = String::from_utf8_lossy(&ground.stdout);
    let log = plain_log(&dir.join("vehicle1.log"));
    let relay_log = plain_log(&dir.join("netsim.log"));
    // "vehicle 1: states received N commands sent M pongs P"
    let line = stdout.lines().find(|l| l.starts_with("vehicle 1:")).unwrap_or_else(|| panic!("{stdout}"));
    let count = |word: &str| -> u64 {
        let rest = line.split(word).nth(1).unwrap_or_else(|| panic!("{line}"));
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    // Nine seconds at the default 200 Hz states and 250 Hz commands, less
    // the clock-sync and arming start (about 3 s): far more than these.
    assert!(count("states received ") > 800, "{line}\n{log}");
    assert!(count("commands sent ") > 1000, "{line}\n{log}");
    assert!(log.contains("to=Remote"), "never flew: {log}");
    assert!(!log.contains("to=Failsafe"), "the secure link dropped: {log}");
    assert!(!relay_log.contains("vehicle gone"), "the vehicle's link flapped: {relay_log}");
    assert!(!stdout.contains("vehicle 2:"), "the foreign vehicle was attached: {stdout}");
    let foreign = plain_log(&dir.join("vehicle2.log"));
    assert!(foreign.contains("to=Disarmed"), "the foreign vehicle never started: {foreign}");
    assert!(
        !foreign.contains("to=Idle") && !foreign.contains("to=Remote"),
        "the foreign vehicle was armed: {foreign}"
    );
}
