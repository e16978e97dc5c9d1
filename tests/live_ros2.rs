//! The ground's ROS 2 topics (issue 17 item 1) against a ROS 2 user nobody
//! here wrote: `tests/interop/ros2.py`, the eclipse-zenoh Python client
//! with rosbags decoding and encoding the CDR (both from the tests' own
//! environment, teleop-testkit). Mutual TLS over QUIC (`teleop certs`): a
//! relay with 20 ms each way, 5 ms of pareto-normal jitter, 2 % loss and 5 %
//! reordering, vehicle 1 hovering at 1 m, a ground with
//! `ground.ros2` on and setpoints accepted, the script connected to the
//! ground's listener as the fleet's `pilot`; `teleop echo` as the
//! `observer` records the states teleop itself received, which every
//! measured odometry must be exactly one of.

mod support;

use std::process::{Command, Stdio};
use std::time::Duration;
use support::*;

fn quic(port: u16) -> String {
    format!("quic/127.0.0.1:{port}")
}

fn floats(value: &serde_json::Value) -> Vec<f64> {
    value
        .as_array()
        .unwrap_or_else(|| panic!("not an array: {value}"))
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn a_ros2_client_reads_odometry_decoded_by_rosbags_and_its_setpoint_moves_the_vehicle() {
    let _serial = exclusive();
    let dir = workdir("ros2");
    let certs = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["certs", "certs"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(certs.status.success(), "{}", String::from_utf8_lossy(&certs.stderr));
    let (relay_ground, relay_vehicle, ground_port) = (quic(free_port()), quic(free_port()), free_port());
    let ground_ep = quic(ground_port);
    let _relay = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--tls-dir",
            "certs",
            "--delay",
            "20ms",
            "--jitter",
            "5ms",
            "--distribution",
            "pareto-normal",
            "--loss",
            "0.02",
            "--reorder",
            "0.05",
            "--ground-listen",
            &relay_ground,
            "--vehicle-listen",
            &relay_vehicle,
        ],
        &dir,
    );
    std::thread::sleep(Duration::from_millis(500));
    let _vehicle = Node::spawn(
        "vehicle",
        &[
            "vehicle",
            "--id",
            "1",
            "--key",
            "k.key",
            "--tls-dir",
            "certs",
            "--connect",
            &relay_vehicle,
            "--listen",
            "quic/127.0.0.1:0",
            "--set",
            "vehicle.ground_plane=true",
            "--set",
            "vehicle.initial.position_m=[0.0,0.0,1.0]",
            "--set",
            "vehicle.armed_at_start=true",
        ],
        &dir,
    );
    let _ground = Node::spawn(
        "ground",
        &[
            "ground",
            "--key",
            "k.key",
            "--tls-dir",
            "certs",
            "--connect",
            &relay_ground,
            "--listen",
            &ground_ep,
            "--set",
            "ground.reference.kind=\"hover\"",
            "--set",
            "ground.reference.position_m=[0.0,0.0,1.0]",
            "--set",
            "ground.ros2.enabled=true",
            "--set",
            "ground.ros2.accept_setpoints=true",
        ],
        &dir,
    );
    std::thread::sleep(Duration::from_secs(1));
    let echo = Node::spawn(
        "echo",
        &[
            "echo",
            "teleop/v/1/state",
            "--json",
            "--duration",
            "30",
            "--tls-dir",
            "certs",
            "--tls-name",
            "observer",
            "--connect",
            &ground_ep,
            "--listen",
            "quic/127.0.0.1:0",
        ],
        &dir,
    );
    let script = teleop_testkit::python_script(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/ros2.py"))
        .args([&ground_ep, &dir.join("certs").display().to_string(), "pilot", "observer"])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .output()
        .expect("the test environment's python");
    let stdout = String::from_utf8_lossy(&script.stdout);
    let report: serde_json::Value = serde_json::from_str(stdout.lines().last().unwrap_or("{}"))
        .unwrap_or_else(|e| panic!("ros2.py printed no report ({e}): {stdout}"));
    echo.interrupt(Duration::from_secs(5));
    let ground_log = plain_log(&dir.join("ground.log"));
    assert!(script.status.success(), "ros2.py: {} {report}\n{ground_log}", script.status);

    // Everything decoded, at the configured 50 Hz (3 s watched: 150 each;
    // at least 100 for a loaded machine).
    assert_eq!(report["decode_errors"], serde_json::json!([]), "{report}");
    for (topic, count) in report["counts"].as_object().unwrap() {
        assert!(count.as_u64().unwrap() >= 100, "{topic}: {count} messages in 3 s");
    }
    assert_eq!(report["frame_id"], "map");
    assert_eq!(report["reference_frame_id"], "map");
    assert_eq!(report["child_frame_id"], "v1/base_link");
    assert_eq!(report["covariance_len"], 36);
    assert_eq!(report["stamps_increase"], true);
    // Hovering at [0, 0, 1], level, facing east: within 5 cm and 0.03 (the
    // hover's wobble); the reference exactly the configured hover.
    let measured = floats(&report["measured"]);
    assert!(distance(measured[..3].try_into().unwrap(), [0.0, 0.0, 1.0]) < 0.05, "{report}");
    let q = floats(&report["orientation_xyzw"]);
    assert!(q.iter().zip([0.0, 0.0, 0.0, 1.0]).all(|(a, b)| (a.abs() - b).abs() < 0.03), "{report}");
    assert!(report["body_speed_m_s"].as_f64().unwrap() < 0.1, "{report}");
    assert_eq!(floats(&report["reference"]), [0.0, 0.0, 1.0]);
    // The prediction: where the measurement says it is, stamped at its
    // apply time, ahead of the measurement by the round trip and playout.
    let predicted = floats(&report["predicted"]);
    assert!(
        distance(predicted[..3].try_into().unwrap(), measured[..3].try_into().unwrap()) < 0.05,
        "{report}"
    );
    let ahead = report["predicted_ahead_s"].as_f64().unwrap();
    assert!((0.02..1.0).contains(&ahead), "prediction {ahead} s ahead of the measurement");
    // Unix time stamps: a sample received just now was sampled the
    // backward delay (20 ms, jitter, a lost state's period) plus up to a
    // publication period (20 ms) and a loaded machine's wake-ups earlier;
    // 0.5 s is far from any clock mistake. Stamps never go back although
    // states arrive reordered: the newest measurement is published.
    let age = report["stamp_age_s"].as_f64().unwrap();
    assert!((0.0..0.5).contains(&age), "a fresh sample stamped {age} s ago");

    // The truth of the link: every measured odometry is one of the states
    // teleop received (echo's, from the same ground network): position to
    // the bit, orientation to 1e-12 up to its sign (a quaternion through a
    // rotation matrix and back).
    let states: Vec<[f64; 7]> = plain_log(&dir.join("echo.log"))
        .lines()
        .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
        .filter(|v| v["kind"] == "State")
        .map(|v| {
            let (p, q) = (floats(&v["message"]["position_m"]), floats(&v["message"]["world_from_body_wxyz"]));
            [p[0], p[1], p[2], q[1], q[2], q[3], q[0]]
        })
        .collect();
    assert!(states.len() > 500, "echo saw {} states", states.len());
    let poses = report["measured_poses"].as_array().unwrap();
    let matched = poses
        .iter()
        .map(floats)
        .filter(|pose| {
            states.iter().any(|s| {
                s[..3] == pose[..3]
                    && [1.0, -1.0]
                        .iter()
                        .any(|sign| s[3..].iter().zip(&pose[3..]).all(|(a, b)| (a - sign * b).abs() < 1e-12))
            })
        })
        .count();
    assert_eq!(matched, poses.len(), "measured odometry that is no state teleop received");

    // A fleet certificate without the right (observer): its setpoint never
    // reached the station. The pilot's: the reference and then the vehicle
    // moved there (5 cm).
    assert_eq!(floats(&report["reference_after_stranger"]), [0.0, 0.0, 1.0], "{report}");
    assert_eq!(report["setpoint_header_hex"], "00010000", "rosbags wrote little-endian CDR");
    assert_eq!(floats(&report["reference_after"]), [0.5, 0.0, 1.3], "{report}");
    let reached = report["setpoint_reached_s"].as_f64();
    assert!(reached.is_some(), "the vehicle never reached the ROS setpoint: {report}\n{ground_log}");
    assert!(ground_log.contains("ROS 2 setpoint applied"), "{ground_log}");
    println!("setpoint reached after {:.2} s; {} odometry messages matched", reached.unwrap(), matched);
}

#[test]
fn ros2_setpoints_without_mutual_tls_are_refused_before_anything_starts() {
    let dir = workdir("ros2-plain");
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args([
            "ground",
            "--key",
            "k.key",
            "--set",
            "ground.ros2.enabled=true",
            "--set",
            "ground.ros2.accept_setpoints=true",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a plain ground took unsigned ROS 2 setpoints: {stderr}");
    assert!(stderr.contains("accept_setpoints needs --tls-dir"), "{stderr}");
    // Setpoints with the topics off make no sense: refused at configuration.
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["ground", "--key", "k.key", "--set", "ground.ros2.accept_setpoints=true"])
        .current_dir(&dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("ros2.accept_setpoints needs enabled = true"),
        "{stderr}"
    );
}
