//! The ground's MAVLink GCS endpoint (issue 17) against a ground control
//! station nobody here wrote: `tests/interop/gcs.py`, pymavlink (from the
//! tests' own environment, teleop-testkit). A relay with 20 ms each way,
//! vehicle 1 hovering at 1 m and vehicle 2 disarmed on the ground 2 m east,
//! and a ground with `ground.gcs` sending to the script's port, MAVLink 2
//! signed both ways with the fleet key (pymavlink verifies the ground's
//! frames, the ground the script's).

mod support;

use std::io::{BufRead, BufReader};
use std::process::Stdio;
use std::time::Duration;
use support::*;

#[test]
fn a_pymavlink_gcs_sees_each_vehicle_and_moves_lands_and_arms_them() {
    let _serial = exclusive();
    let dir = workdir("gcs");
    let mut gcs = teleop_testkit::python_script(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/gcs.py"))
        .arg(dir.join("k.key"))
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the test environment's python");
    let mut lines = BufReader::new(gcs.stdout.take().unwrap()).lines();
    let first: serde_json::Value = serde_json::from_str(&lines.next().unwrap().unwrap()).unwrap();
    let port = first["port"].as_u64().expect("the script's port");

    let relay = spawn_relay(&dir, "20ms", "0ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let ground_plane = ["--set", "vehicle.ground_plane=true"];
    let mut v1 =
        vec!["--set", "vehicle.initial.position_m=[0.0,0.0,1.0]", "--set", "vehicle.armed_at_start=true"];
    v1.extend(ground_plane);
    let mut v2 = vec!["--set", "vehicle.initial.position_m=[2.0,0.0,0.0]"];
    v2.extend(ground_plane);
    let _vehicle1 = Node::spawn("vehicle1", &vehicle_args("1", "k.key", vehicle_ep, &v1), &dir);
    let _vehicle2 = Node::spawn("vehicle2", &vehicle_args("2", "k.key", vehicle_ep, &v2), &dir);
    let connection = format!("ground.gcs.connection=\"udpout:127.0.0.1:{port}\"");
    let _ground = Node::spawn(
        "ground",
        &hover_ground_args(
            ground_ep,
            "k.key",
            &[
                "--set",
                "ground.reference.position_m=[0.0,0.0,1.0]",
                "--set",
                &connection,
                "--set",
                "ground.gcs.accept_commands=true",
                "--set",
                "ground.gcs.signing_key_path=\"k.key\"",
            ],
        ),
        &dir,
    );
    let report: serde_json::Value =
        serde_json::from_str(&lines.next().expect("the report").unwrap()).unwrap();
    let status = gcs.wait().unwrap();
    assert!(status.success(), "gcs.py: {status} {report}");
    println!("{report:#}");

    assert_eq!(report["all_messages_seen"], true, "{report}");
    assert_eq!(report["systems"], serde_json::json!([1, 2]), "one system per vehicle: {report}");
    for (id, ned, armed) in [("1", [0.0, 0.0, -1.0], true), ("2", [0.0, 2.0, 0.0], false)] {
        let v = &report[id];
        assert_eq!(v["type"], 2, "MAV_TYPE_QUADROTOR: {v}");
        assert_eq!(v["armed"], armed, "{v}");
        // Level and facing east (yaw 0 in ENU): in NED/FRD a turn of 90
        // degrees about down, q = [cos 45, 0, 0, sin 45] (0.03: the hover's wobble).
        let q: Vec<f64> = v["q"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        let half = std::f64::consts::FRAC_1_SQRT_2;
        let expected = [half, 0.0, 0.0, half];
        assert!(q.iter().zip(expected).all(|(a, b)| (a - b).abs() < 0.03), "{v}");
        // Where it is, in NED (ENU x east is NED y), within 5 cm.
        let p: Vec<f64> = v["local_ned"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
        assert!(p.iter().zip(ned).all(|(a, b)| (a - b).abs() < 0.05), "{v}");
        // On the globe from the default home (Zurich): 2 m east is 2.6e-5
        // degrees of longitude there; within 1e-6 degrees (about 10 cm).
        let east_m = ned[1];
        let lon = 8.545594 + (east_m / (6_371_000.0 * 47.397742f64.to_radians().cos())).to_degrees();
        assert!((v["lat_deg"].as_f64().unwrap() - 47.397742).abs() < 1e-6, "{v}");
        assert!((v["lon_deg"].as_f64().unwrap() - lon).abs() < 1e-6, "{v}");
        assert!((v["relative_alt_m"].as_f64().unwrap() + ned[2]).abs() < 0.05, "{v}");
        // The link's one-way delays: the relay's 20 ms, within 15 ms; no
        // forward delay for the disarmed vehicle 2 (no command timed it).
        for name in ["fwd_dly_s", "bwd_dly_s"] {
            if name == "fwd_dly_s" && !armed {
                assert!(v[name].is_null(), "{v}");
                continue;
            }
            let d = v[name].as_f64().unwrap_or(-1.0);
            assert!((0.005..0.035).contains(&d), "{name} {d}: {v}");
        }
        assert_eq!(v["drop_rate_comm"], 0, "nothing lost on loopback: {v}");
    }
    assert!(report["goto_reached_s"].as_f64().is_some(), "the position target took effect: {report}");
    assert!(report["goto_settled_s"].as_f64().is_some(), "and held: {report}");
    assert!(report["land_disarmed_s"].as_f64().is_some(), "landed and disarmed: {report}");
    assert!(report["arm_s"].as_f64().is_some(), "armed: {report}");
    let acks = report["acks"].as_array().unwrap();
    for (system, command) in [(1, 21), (2, 400)] {
        assert!(
            acks.iter().any(|a| a["system"] == system && a["command"] == command && a["result"] == 0),
            "accepted ACK of {command} from {system}: {acks:?}"
        );
    }
    std::thread::sleep(Duration::from_millis(100));
}
