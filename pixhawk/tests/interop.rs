//! What the backend sends, decoded by an independent MAVLink
//! implementation: pymavlink (pinned in `tests/python-requirements.txt`,
//! from the tests' own environment, teleop-testkit) through
//! `pixhawk/tests/interop/decode.py`, compared field for field.

use mavlink::dialects::common::*;
use mavlink::MavHeader;
use nalgebra::Vector3;
use teleop_pixhawk::codec::{encode_into, Framer};
use teleop_pixhawk::offboard::setpoint_message;
use teleop_pixhawk::*;
use teleop_protocol::Time;
use teleop_vehicle::{PlantBackend, PlantInput, Preset, VehicleConfig, Wrench};

fn pymavlink_decode(bytes: &[u8]) -> Vec<serde_json::Value> {
    let dir = std::env::temp_dir().join(format!("teleop-interop-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("frames.bin");
    std::fs::write(&file, bytes).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/decode.py");
    let out = teleop_testkit::python_script(script)
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("cannot run the test environment's python ({e})"));
    assert!(
        out.status.success(),
        "decode.py failed ({}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn close(a: &serde_json::Value, b: f64) -> bool {
    // f32 on the wire, printed by Python as the f32's exact double: 1e-6 relative.
    a.as_f64().is_some_and(|a| (a - b).abs() <= 1e-6 * b.abs().max(1.0))
}

#[test]
fn pymavlink_decodes_what_the_backend_sends_field_for_field() {
    let config = VehicleConfig { preset: Preset::F4501kg, plant: PlantKind::Px4Emu, ..Default::default() };
    let (backend_end, mut autopilot) = memory_pair();
    let mut backend = PixhawkBackend::new(&config, backend_end).unwrap();
    let ap = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
    let mut to_backend = Vec::new();
    encode_into(
        &mut to_backend,
        ap,
        &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 1 << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        }),
    );
    autopilot.send(&to_backend).unwrap();
    let wrench = Wrench { thrust_n: 12.0, torque_body_nm: Vector3::new(0.05, -0.04, 0.01) };
    let mut sent = Vec::new();
    let mut framer = Framer::new();
    let mut ours = Vec::new();
    // Run until offboard and arm have been asked, acknowledging each command.
    for _ in 0..3000 {
        backend.step(0.001, &PlantInput::Wrench(wrench));
        let mut bytes = Vec::new();
        autopilot.recv(&mut bytes, usize::MAX).unwrap();
        sent.extend_from_slice(&bytes);
        framer.push(&bytes);
        while let Some((h, m)) = framer.next_message() {
            if let MavMessage::COMMAND_LONG(c) = &m {
                let mut ack = Vec::new();
                let data = COMMAND_ACK_DATA {
                    command: c.command,
                    result: MavResult::MAV_RESULT_ACCEPTED,
                    ..Default::default()
                };
                encode_into(&mut ack, ap, &MavMessage::COMMAND_ACK(data));
                autopilot.send(&ack).unwrap();
            }
            ours.push((h, m));
        }
    }
    assert_eq!(backend.offboard().phase(), OffboardPhase::Active);
    // And one attitude-target setpoint, as the attitude-target path sends it.
    let sp = Setpoint::AttitudeTarget { thrust: 0.4, body_rates_frd_rad_s: [0.1, -0.2, 0.3] };
    let att = setpoint_message(&config.pixhawk, Time(2_000_000_000), &sp);
    let h = MavHeader { system_id: 245, component_id: 191, sequence: 99 };
    encode_into(&mut sent, h, &att);
    ours.push((h, att));

    let theirs = pymavlink_decode(&sent);
    assert_eq!(theirs.len(), ours.len(), "pymavlink decoded {} of {} frames", theirs.len(), ours.len());
    let mut seen = std::collections::BTreeSet::new();
    for ((h, m), t) in ours.iter().zip(&theirs) {
        assert_eq!(t["_sysid"], h.system_id);
        assert_eq!(t["_compid"], h.component_id);
        assert_eq!(t["_seq"], h.sequence);
        let name = t["mavpackettype"].as_str().unwrap().to_string();
        match m {
            MavMessage::HEARTBEAT(d) => {
                assert_eq!(name, "HEARTBEAT");
                assert_eq!(t["type"], MavType::MAV_TYPE_ONBOARD_CONTROLLER as u32);
                assert_eq!(t["autopilot"], d.autopilot as u32);
                assert_eq!(t["mavlink_version"], 3);
            }
            MavMessage::COMMAND_LONG(d) => {
                assert_eq!(name, "COMMAND_LONG");
                assert_eq!(t["command"], d.command as u32);
                assert_eq!(t["target_system"], 1);
                assert_eq!(t["target_component"], 1);
                assert_eq!(t["confirmation"], d.confirmation);
                for (k, v) in [("param1", d.param1), ("param2", d.param2), ("param3", d.param3)] {
                    assert!(close(&t[k], v as f64), "{k}: {} vs {v}", t[k]);
                }
                seen.insert(format!("{:?}", d.command));
            }
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) => {
                assert_eq!(name, "SET_ACTUATOR_CONTROL_TARGET");
                assert_eq!(t["group_mlx"], 0);
                assert_eq!(t["time_usec"], d.time_usec);
                for i in 0..8 {
                    assert!(close(&t["controls"][i], d.controls[i] as f64), "controls[{i}]");
                }
            }
            MavMessage::SET_ATTITUDE_TARGET(d) => {
                assert_eq!(name, "SET_ATTITUDE_TARGET");
                assert_eq!(t["type_mask"], d.type_mask.bits());
                assert!(close(&t["body_roll_rate"], 0.1) && close(&t["body_pitch_rate"], -0.2));
                assert!(close(&t["body_yaw_rate"], 0.3) && close(&t["thrust"], 0.4));
                // pymavlink 2.4.50's common.xml predates the thrust_body
                // extension: it reads the base fields and skips the extension
                // bytes (CRC_EXTRA covers base fields only). Checked when present.
                if let Some(tb) = t.get("thrust_body") {
                    assert!(close(&tb[2], -0.4) && close(&tb[0], 0.0), "{t}");
                }
            }
            MavMessage::TIMESYNC(d) => {
                assert_eq!(name, "TIMESYNC");
                assert_eq!(t["ts1"], d.ts1);
            }
            other => panic!("unexpected message from the backend: {other:?}"),
        }
        seen.insert(name);
    }
    for needed in [
        "HEARTBEAT",
        "COMMAND_LONG",
        "MAV_CMD_SET_MESSAGE_INTERVAL",
        "MAV_CMD_DO_SET_MODE",
        "MAV_CMD_COMPONENT_ARM_DISARM",
        "SET_ACTUATOR_CONTROL_TARGET",
        "SET_ATTITUDE_TARGET",
    ] {
        assert!(seen.contains(needed), "{needed} not exercised: {seen:?}");
    }
}
