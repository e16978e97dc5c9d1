//! Issue 14 item 4: two hosts for real. Three Linux network namespaces
//! joined by veth pairs stand for a ground host, a vehicle host and the
//! relay's host at the boundary between their networks:
//!
//! ```text
//! [ground ns] 10.77.1.2 --veth-- 10.77.1.1 [relay ns] 10.77.2.1 --veth-- 10.77.2.2 [vehicle ns]
//! ```
//!
//! No namespace forwards IP (a new namespace's default), so the ground
//! host cannot reach the vehicle host but through the relay. The nodes run
//! with mutual TLS and the fleet's access control (`--tls-dir`), on the
//! sample configurations in `docs/deploy/` (the README's recipe), and the
//! relay adds 40 ms each way with 10 ms pareto-normal jitter. Needs root
//! (CI runs as root).
//!
//! Also here: the relay refuses to run when its two sessions reach each
//! other (one network), with the reason.

mod support;

use std::path::Path;
use std::process::Command;
use std::time::Duration;
use support::*;

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().expect("ip (iproute2) runs");
    assert!(out.status.success(), "ip {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

/// The three namespaces, deleted (with their veths) on drop.
struct Hosts {
    names: [String; 3],
}

impl Hosts {
    fn ground(&self) -> &str {
        &self.names[0]
    }
    fn relay(&self) -> &str {
        &self.names[1]
    }
    fn vehicle(&self) -> &str {
        &self.names[2]
    }

    fn new() -> Hosts {
        let tag = std::process::id() % 100_000;
        let names = [format!("tg{tag}"), format!("tr{tag}"), format!("tv{tag}")];
        for name in &names {
            let _ = Command::new("ip").args(["netns", "del", name]).output();
            ip(&["netns", "add", name]);
            ip(&["-n", name, "link", "set", "lo", "up"]);
        }
        let hosts = Hosts { names };
        // (host, its end, the relay's end, host address, relay address)
        for (host, end, relay_end, host_addr, relay_addr) in [
            (hosts.ground(), format!("g{tag}"), format!("rg{tag}"), "10.77.1.2/24", "10.77.1.1/24"),
            (hosts.vehicle(), format!("v{tag}"), format!("rv{tag}"), "10.77.2.2/24", "10.77.2.1/24"),
        ] {
            ip(&[
                "link",
                "add",
                &end,
                "netns",
                host,
                "type",
                "veth",
                "peer",
                "name",
                &relay_end,
                "netns",
                hosts.relay(),
            ]);
            ip(&["-n", host, "addr", "add", host_addr, "dev", &end]);
            ip(&["-n", host, "link", "set", &end, "up"]);
            ip(&["-n", hosts.relay(), "addr", "add", relay_addr, "dev", &relay_end]);
            ip(&["-n", hosts.relay(), "link", "set", &relay_end, "up"]);
        }
        hosts
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for name in &self.names {
            let _ = Command::new("ip").args(["netns", "del", name]).output();
        }
    }
}

fn teleop(dir: &Path, args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "teleop {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn deploy(file: &str) -> String {
    format!("{}/docs/deploy/{file}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn a_vehicle_on_another_host_flies_through_the_relay_at_the_boundary_over_mutual_tls() {
    let _serial = exclusive();
    let dir = workdir("netns");
    let hosts = Hosts::new();
    // Two hosts indeed: the ground host has no route to the vehicle host.
    let route =
        Command::new("ip").args(["-n", hosts.ground(), "route", "get", "10.77.2.2"]).output().unwrap();
    assert!(!route.status.success(), "the ground host reaches the vehicle host directly");

    teleop(&dir, &["keygen", "--vehicle", "1", "--fleet-key", "k.key", "v1.key"]);
    teleop(&dir, &["certs", "certs", "--host", "10.77.1.1", "--host", "10.77.2.1"]);
    let relay = Node::spawn_in(
        hosts.relay(),
        "netsim",
        &[
            "netsim",
            "--tls-dir",
            "certs",
            "--ground-zenoh-config",
            &deploy("relay-ground-side.json5"),
            "--vehicle-zenoh-config",
            &deploy("relay-vehicle-side.json5"),
            "--delay",
            "40ms",
            "--jitter",
            "10ms",
            "--distribution",
            "pareto-normal",
        ],
        &dir,
    );
    std::thread::sleep(Duration::from_millis(500));
    let vehicle = Node::spawn_in(
        hosts.vehicle(),
        "vehicle1",
        &[
            "vehicle",
            "--id",
            "1",
            "--key",
            "v1.key",
            "--tls-dir",
            "certs",
            "--zenoh-config",
            &deploy("vehicle.json5"),
            "--set",
            "vehicle.ground_plane=true",
        ],
        &dir,
    );
    let ground = Node::spawn_in(
        hosts.ground(),
        "ground",
        &[
            "ground",
            "--key",
            "k.key",
            "--tls-dir",
            "certs",
            "--zenoh-config",
            &deploy("ground.json5"),
            "--arm",
            "--duration",
            "60",
            "--set",
            "ground.reference.kind=\"hover\"",
            "--set",
            "ground.reference.position_m=[0.0,0.0,1.0]",
            "--set",
            "ground.forward_delay_nominal_s=0.045",
            "--set",
            "ground.backward_delay_nominal_s=0.045",
        ],
        &dir,
    );
    // Ten seconds of flight; then the vehicle is stopped while the ground
    // still flies it (so any failsafe in its log is the link's), then the
    // ground and the relay, each printing its summary.
    std::thread::sleep(Duration::from_secs(10));
    assert!(vehicle.interrupt(Duration::from_secs(10)).is_some(), "the vehicle did not stop");
    assert!(ground.interrupt(Duration::from_secs(10)).is_some(), "the ground did not stop");
    assert!(relay.interrupt(Duration::from_secs(10)).is_some(), "the relay did not stop");
    let ground_log = plain_log(&dir.join("ground.log"));
    let vehicle_log = plain_log(&dir.join("vehicle1.log"));
    let relay_log = plain_log(&dir.join("netsim.log"));

    // "vehicle 1: states received N commands sent M pongs P"
    let line =
        ground_log.lines().find(|l| l.starts_with("vehicle 1:")).unwrap_or_else(|| panic!("{ground_log}"));
    let count = |word: &str| -> u64 {
        let rest = line.split(word).nth(1).unwrap_or_else(|| panic!("{line}"));
        rest.split_whitespace().next().unwrap().parse().unwrap()
    };
    // Ten seconds at 200 Hz states and 250 Hz commands, less the start
    // (sessions, clock sync, arming: about 3 s): far more than these.
    assert!(count("states received ") > 1000, "{line}\n{vehicle_log}");
    assert!(count("commands sent ") > 1200, "{line}\n{vehicle_log}");
    assert_eq!(strangers_refused_by_the_ground(&ground_log), 0, "{ground_log}");
    assert!(vehicle_log.contains("to=Remote"), "never flew: {vehicle_log}");
    let summary =
        vehicle_log.lines().find(|l| l.starts_with("vehicle 1:")).unwrap_or_else(|| panic!("{vehicle_log}"));
    assert!(summary.contains("rejected 0;") && summary.ends_with("failsafe events 0"), "{summary}");
    // The relay's measured delay: 40 ms plus pareto-normal jitter (10 ms
    // spread) each way: the median within 40 +- 8 ms.
    let final_stats = relay_log.split("final statistics:").nth(1).unwrap_or_else(|| panic!("{relay_log}"));
    for direction in ["forward", "backward"] {
        let row = final_stats.lines().find(|l| l.trim_start().starts_with(direction)).unwrap();
        let p50: f64 = row.split("p50 ").nth(1).unwrap().split_whitespace().next().unwrap().parse().unwrap();
        assert!((p50 - 40.0).abs() < 8.0, "{direction} p50 {p50} ms: {row}");
    }
}

#[test]
fn the_relay_refuses_when_its_two_sides_are_one_network() {
    let _serial = exclusive();
    let dir = workdir("joined");
    let port = free_port();
    let listen = endpoint(port);
    let mut relay = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--ground-listen",
            &listen,
            "--vehicle-listen",
            &endpoint(free_port()),
            "--vehicle-connect",
            &listen,
        ],
        &dir,
    );
    let status = relay.wait_exit(Duration::from_secs(15));
    let log = plain_log(&dir.join("netsim.log"));
    assert!(status.is_some_and(|s| !s.success()), "the relay kept running ({status:?}): {log}");
    assert!(log.contains("refusing to relay") && log.contains("reach each other"), "{log}");
}
