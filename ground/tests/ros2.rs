//! The ground's ROS 2 bridge core (issue 17 item 1): what it publishes,
//! decoded back, and which setpoints it takes. The same payloads decoded
//! by an independent CDR implementation (rosbags) are in
//! `tests/live_ros2.rs`.

mod ch5_support;

use ch5_support::{info, wire_state};
use nalgebra::{Rotation3, Vector3};
use teleop_ground::reference::ReferenceConfig;
use teleop_ground::ros2::{Ros2Bridge, Ros2Config, Ros2Refused};
use teleop_ground::station::{GroundConfig, StationCore};
use teleop_model::RigidBodyState;
use teleop_protocol::keys::{ros2_key, Ros2Topic};
use teleop_protocol::ros2::{self, Header, Odometry, Point, Pose, PoseStamped, Quaternion, RosTime};
use teleop_protocol::Time;

const UNIX_AT_ZERO_S: i64 = 1_797_000_000;

fn ms(v: i64) -> Time {
    Time::from_millis(v)
}

fn station() -> StationCore {
    let config = GroundConfig { wait_for_clock_estimate: false, ..GroundConfig::default() };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    station
}

fn bridge() -> Ros2Bridge {
    let config = Ros2Config { enabled: true, accept_setpoints: true, ..Ros2Config::default() };
    Ros2Bridge::new(config, Time::from_nanos(UNIX_AT_ZERO_S * 1_000_000_000))
}

/// Level, turned 90 degrees left (facing north in ENU), moving east at
/// 1 m/s and yawing at 0.5 rad/s.
fn turned_state() -> RigidBodyState {
    RigidBodyState {
        position_m: Vector3::new(1.0, 2.0, 3.0),
        velocity_m_s: Vector3::new(1.0, 0.0, 0.0),
        world_from_body: *Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2)
            .matrix(),
        omega_body_rad_s: Vector3::new(0.0, 0.0, 0.5),
    }
}

#[test]
fn odometry_carries_the_pose_in_the_world_frame_and_the_twist_in_the_body_frame() {
    let mut station = station();
    let mut bridge = bridge();
    station.on_state(ms(30), 1, &wire_state(1, ms(20), &turned_state()));
    let out = bridge.poll(ms(40), &station);
    // No tick yet: only the measurement.
    assert_eq!(out.len(), 1, "{out:?}");
    assert_eq!(out[0].key, "teleop/v1/odometry");
    let odometry: Odometry = ros2::decode(&out[0].payload).unwrap();
    assert_eq!(odometry.header.frame_id, "map");
    assert_eq!(odometry.child_frame_id, "v1/base_link");
    let (sample_time, sample_ground) =
        station.latest_state(1).map(|(s, t)| (s.sample_time_vehicle, t)).unwrap();
    // Stamped with the sample time on the ground clock (here the clocks
    // are one: no estimate awaited), plus the Unix time of its zero.
    assert_eq!(sample_time, ms(20));
    assert_eq!(
        odometry.header.stamp,
        RosTime { sec: UNIX_AT_ZERO_S as i32, nanosec: sample_ground.as_nanos() as u32 }
    );
    let p = odometry.pose.pose.position;
    assert_eq!([p.x, p.y, p.z], [1.0, 2.0, 3.0]);
    // A quarter turn about z: q = [0, 0, sin 45, cos 45] (x, y, z, w), 1e-12.
    let q = odometry.pose.pose.orientation;
    let half = std::f64::consts::FRAC_1_SQRT_2;
    for (got, want) in [(q.x, 0.0), (q.y, 0.0), (q.z, half), (q.w, half)] {
        assert!((got - want).abs() < 1e-12, "{q:?}");
    }
    // East at 1 m/s is to the body's right when it faces north: -y (FLU).
    let v = odometry.twist.twist.linear;
    assert!((v.x).abs() < 1e-12 && (v.y + 1.0).abs() < 1e-12 && v.z.abs() < 1e-12, "{v:?}");
    assert_eq!(odometry.twist.twist.angular.z, 0.5);
    // Within the period (50 Hz: 20 ms), nothing more; after it, the same
    // state is not published again (its stamp is not newer: counted), a
    // newer one is.
    assert!(bridge.poll(ms(50), &station).is_empty());
    assert!(bridge.poll(ms(60), &station).is_empty());
    assert_eq!(bridge.stats().not_newer, 1);
    station.on_state(ms(75), 1, &wire_state(2, ms(70), &turned_state()));
    assert_eq!(bridge.poll(ms(80), &station).len(), 1);
    assert_eq!(bridge.stats().published, 2);
}

#[test]
fn once_the_station_ticks_the_prediction_and_the_reference_follow_at_their_apply_time() {
    let mut station = station();
    let mut bridge = bridge();
    station.on_state(ms(1), 1, &wire_state(1, ms(0), &RigidBodyState::default()));
    station.tick(ms(2));
    let record = *station.last_record(1).expect("commanded");
    let out = bridge.poll(ms(2), &station);
    let keys: Vec<&str> = out.iter().map(|s| s.key.as_str()).collect();
    assert_eq!(keys, ["teleop/v1/odometry", "teleop/v1/odometry/predicted", "teleop/v1/reference"]);
    let predicted: Odometry = ros2::decode(&out[1].payload).unwrap();
    let apply_ns = record.apply_at_ground.as_nanos();
    assert_eq!(predicted.header.stamp.nanosec as i64, apply_ns % 1_000_000_000);
    assert_eq!(predicted.pose.pose.position.z, record.predicted.position_m.z);
    let reference: PoseStamped = ros2::decode(&out[2].payload).unwrap();
    // The default hover reference, [0, 0, 1] facing east.
    let p = reference.pose.position;
    assert_eq!([p.x, p.y, p.z], [0.0, 0.0, 1.0]);
    assert_eq!(reference.pose.orientation, Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 });
    assert_eq!(reference.header.stamp, predicted.header.stamp);
}

fn setpoint_payload(frame: &str, position: [f64; 3], yaw_rad: f64, stamp_s: i32) -> Vec<u8> {
    let (s, c) = (yaw_rad / 2.0).sin_cos();
    ros2::encode(&PoseStamped {
        header: Header { stamp: RosTime { sec: stamp_s, nanosec: 0 }, frame_id: frame.to_string() },
        pose: Pose {
            position: Point { x: position[0], y: position[1], z: position[2] },
            orientation: Quaternion { x: 0.0, y: 0.0, z: s, w: c },
        },
    })
    .unwrap()
}

fn hover_of(station: &StationCore) -> ([f64; 3], f64) {
    match station.reference(1) {
        Some(ReferenceConfig::Hover(h)) => (h.position_m, h.yaw_rad),
        other => panic!("{other:?}"),
    }
}

#[test]
fn a_setpoint_moves_the_vehicle_and_every_bad_one_is_refused_and_counted() {
    let mut station = station();
    let mut bridge = bridge();
    let key = ros2_key(1, Ros2Topic::Setpoint);
    assert_eq!(
        bridge.on_setpoint(
            Time::ZERO,
            &key,
            &setpoint_payload("map", [1.0, 2.0, 1.5], 0.4, 10),
            &mut station
        ),
        Ok(1)
    );
    let (position, yaw) = hover_of(&station);
    assert_eq!(position, [1.0, 2.0, 1.5]);
    assert!((yaw - 0.4).abs() < 1e-12, "{yaw}");

    let refusals: Vec<(String, Vec<u8>, &str)> = vec![
        // Stamped before the one applied: a late sample must not undo it.
        (key.clone(), setpoint_payload("map", [5.0, 5.0, 1.0], 0.0, 9), "before the last setpoint"),
        (key.clone(), setpoint_payload("odom", [5.0, 5.0, 1.0], 0.0, 11), "frame `odom`"),
        (key.clone(), setpoint_payload("map", [1e6, 0.0, 1.0], 0.0, 11), "geofence"),
        (key.clone(), setpoint_payload("map", [f64::NAN, 0.0, 1.0], 0.0, 11), "not finite"),
        (ros2_key(7, Ros2Topic::Setpoint), setpoint_payload("map", [0.0, 0.0, 1.0], 0.0, 11), "no vehicle 7"),
        (
            ros2_key(1, Ros2Topic::Reference),
            setpoint_payload("map", [0.0, 0.0, 1.0], 0.0, 11),
            "not a setpoint topic",
        ),
        (key.clone(), vec![0, 1, 0, 0, 1, 2], "PoseStamped"),
        (key.clone(), Vec::new(), "PoseStamped"),
    ];
    for (key, payload, says) in &refusals {
        let refused = bridge.on_setpoint(Time::ZERO, key, payload, &mut station).unwrap_err();
        assert!(refused.to_string().contains(says), "{says}: {refused}");
    }
    // A zero quaternion (an unset orientation) is no heading.
    let mut zero: PoseStamped = ros2::decode(&setpoint_payload("map", [0.0, 0.0, 1.0], 0.0, 12)).unwrap();
    zero.pose.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
    let refused =
        bridge.on_setpoint(Time::ZERO, &key, &ros2::encode(&zero).unwrap(), &mut station).unwrap_err();
    assert!(matches!(refused, Ros2Refused::NotARotation(_)), "{refused}");
    // None of them moved it.
    assert_eq!(hover_of(&station).0, [1.0, 2.0, 1.5]);
    let stats = bridge.stats();
    assert_eq!((stats.setpoints_applied, stats.setpoints_refused), (1, refusals.len() as u64 + 1));
    // The same stamp again is taken (a publisher that never stamps).
    assert_eq!(
        bridge.on_setpoint(
            Time::ZERO,
            &key,
            &setpoint_payload("map", [0.5, 0.0, 1.0], 0.0, 10),
            &mut station
        ),
        Ok(1)
    );
    assert_eq!(hover_of(&station).0, [0.5, 0.0, 1.0]);
}

#[test]
fn the_section_defaults_off_and_refuses_what_cannot_work() {
    let config: GroundConfig = toml::from_str("[ros2]\nenabled = true\n").unwrap();
    assert_eq!(config.ros2, Ros2Config { enabled: true, ..Ros2Config::default() });
    assert!(!GroundConfig::default().ros2.enabled && !GroundConfig::default().ros2.accept_setpoints);
    for (section, field) in [
        ("[ros2]\naccept_setpoints = true\n", "ros2.accept_setpoints"),
        ("[ros2]\nenabled = true\nrate_hz = 0.0\n", "ros2.rate_hz"),
        ("[ros2]\nenabled = true\nworld_frame_id = \"/map\"\n", "ros2.world_frame_id"),
    ] {
        let config: GroundConfig = toml::from_str(section).unwrap();
        let error = config.validate().unwrap_err().to_string();
        assert!(error.starts_with(field), "{section}: {error}");
    }
    assert!(toml::from_str::<GroundConfig>("[ros2]\nnamespace = \"x\"\n").is_err(), "unknown fields refused");
}
