//! `teleop list` and `teleop echo` against a live run (issue 17): a relay,
//! vehicle 3 and a ground, spawned on loopback ports picked at run time.
//! `list` on the ground network names the vehicle (mirrored by the relay),
//! the ground and the relay; on the vehicle network, the vehicle and the
//! relay only. `echo` decodes the vehicle's states, verifies them with the
//! fleet key, and refuses every one with another fleet's key.

mod support;

use std::process::Command;
use std::time::Duration;
use support::*;

fn teleop_json(dir: &std::path::Path, args: &[&str]) -> Vec<serde_json::Value> {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "teleop {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

#[test]
fn list_names_who_is_alive_and_echo_decodes_and_verifies_what_flies() {
    let _serial = exclusive();
    let dir = workdir("tools");
    let relay = spawn_relay(&dir, "20ms", "0ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = Node::spawn(
        "vehicle",
        &vehicle_args(
            "3",
            "k.key",
            vehicle_ep,
            &["--set", "vehicle.initial.position_m=[0.0,0.0,1.0]", "--set", "vehicle.armed_at_start=true"],
        ),
        &dir,
    );
    let _ground = Node::spawn(
        "ground",
        &hover_ground_args(ground_ep, "k.key", &["--set", "ground.reference.position_m=[0.0,0.0,1.0]"]),
        &dir,
    );
    std::thread::sleep(Duration::from_secs(2));

    let session =
        |ep: &'static str| -> Vec<&'static str> { vec!["--connect", ep, "--listen", "tcp/127.0.0.1:0"] };
    let ground_ep: &'static str = Box::leak(ground_ep.to_string().into_boxed_str());
    let vehicle_ep: &'static str = Box::leak(vehicle_ep.to_string().into_boxed_str());
    let list = |ep| {
        let mut args = vec!["list", "--json", "--wait", "1.5s"];
        args.extend(session(ep));
        teleop_json(&dir, &args).remove(0)
    };
    let on_ground = list(ground_ep);
    assert_eq!(on_ground["vehicles"], serde_json::json!([3]), "{on_ground}");
    assert_eq!(on_ground["grounds"].as_array().map(Vec::len), Some(1), "{on_ground}");
    assert_eq!(on_ground["relays"], serde_json::json!(["netsim"]), "{on_ground}");
    let on_vehicle = list(vehicle_ep);
    assert_eq!(on_vehicle["vehicles"], serde_json::json!([3]), "{on_vehicle}");
    assert_eq!(on_vehicle["grounds"], serde_json::json!([]), "ground tokens do not cross: {on_vehicle}");
    assert_eq!(on_vehicle["relays"], serde_json::json!(["netsim"]), "{on_vehicle}");

    // The vehicle's states, verified with the fleet key.
    let mut args =
        vec!["echo", "teleop/v/3/state", "--json", "--count", "20", "--duration", "10s", "--key", "k.key"];
    args.extend(session(vehicle_ep));
    let states = teleop_json(&dir, &args);
    assert_eq!(states.len(), 20, "{states:?}");
    for s in &states {
        assert_eq!(
            (s["kind"].as_str(), s["vehicle_id"].as_u64(), s["verified"].as_bool()),
            (Some("State"), Some(3), Some(true)),
            "{s}"
        );
        let z = s["message"]["position_m"][2].as_f64().unwrap();
        assert!((z - 1.0).abs() < 0.5, "a hovering vehicle near 1 m: {s}");
    }
    let seqs: Vec<u64> = states.iter().map(|s| s["message"]["seq"].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "in order on one link: {seqs:?}");

    // With another fleet's key every one is refused, and says why.
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["keygen", "other.key"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(out.status.success());
    let mut args = vec![
        "echo",
        "teleop/v/3/state",
        "--json",
        "--count",
        "10",
        "--duration",
        "10s",
        "--key",
        "other.key",
    ];
    args.extend(session(vehicle_ep));
    let refused = teleop_json(&dir, &args);
    assert_eq!(refused.len(), 10);
    for r in &refused {
        assert_eq!(r["verified"].as_bool(), Some(false), "{r}");
        assert!(r["error"].as_str().is_some_and(|e| !e.is_empty()), "{r}");
    }
}
