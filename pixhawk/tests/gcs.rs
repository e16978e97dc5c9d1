//! The GCS bridge's refusals (issue 17): what a GCS may not do. Commands
//! off are denied and acknowledged so; a broadcast or a stranger's system
//! id moves nothing; a target in another frame or without a position is
//! not guessed at; with a signing key, an unsigned or wrongly signed frame
//! is not read at all. And the one path that works, for contrast.

use mavlink::dialects::common::*;
use mavlink::MavHeader;
use teleop_model::RigidBodyState;
use teleop_pixhawk::codec::{encode_into, encode_signed_into, Framer, MavSigning};
use teleop_pixhawk::gcs::{GcsBridge, GcsRequest, GcsVehicle};
use teleop_pixhawk::MavSigningKey;
use teleop_protocol::{Time, VehicleMode};

const GCS: MavHeader = MavHeader { system_id: 255, component_id: 190, sequence: 0 };

fn fleet() -> Vec<GcsVehicle> {
    let vehicle = |id| GcsVehicle {
        id,
        measured: Some((RigidBodyState::default(), Time::from_millis(10))),
        mode: VehicleMode::Remote,
        forward_delay_s: Some(0.02),
        backward_delay_s: Some(0.02),
        states_received: 10,
        states_lost: 0,
    };
    vec![vehicle(1), vehicle(2)]
}

fn arm(target_system: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system,
        target_component: 1,
        ..Default::default()
    })
}

fn go_to(target_system: u8, frame: MavFrame, type_mask: u16) -> MavMessage {
    MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
        x: 1.0,
        y: 2.0,
        z: -3.0,
        type_mask: PositionTargetTypemask::from_bits_truncate(type_mask),
        target_system,
        target_component: 1,
        coordinate_frame: frame,
        ..Default::default()
    })
}

fn frames(messages: &[MavMessage]) -> Vec<u8> {
    let mut out = Vec::new();
    for m in messages {
        encode_into(&mut out, GCS, m);
    }
    out
}

/// The acknowledgements in what the bridge sent back: (system, command, result).
fn acks(bytes: &[u8]) -> Vec<(u32, MavCmd, MavResult)> {
    let mut framer = Framer::new();
    framer.push(bytes);
    std::iter::from_fn(|| framer.next_message())
        .filter_map(|(h, m)| match m {
            MavMessage::COMMAND_ACK(a) => Some((h.system_id, a.command, a.result)),
            _ => None,
        })
        .collect()
}

/// Position only: velocity, acceleration, yaw and yaw rate ignored.
const POSITION_ONLY: u16 = 0b1101_1111_1000;

#[test]
fn with_commands_on_an_addressed_arm_and_a_local_position_target_pass() {
    let mut bridge = GcsBridge::new(47.0, 8.0, 400.0, 10.0, true, None);
    let mut out = Vec::new();
    let requests = bridge.on_bytes(
        &frames(&[arm(2), go_to(1, MavFrame::MAV_FRAME_LOCAL_NED, POSITION_ONLY)]),
        &fleet(),
        &mut out,
    );
    assert_eq!(requests.len(), 2, "{requests:?}");
    assert_eq!(requests[0], GcsRequest::Arm(2));
    let GcsRequest::GoTo { id: 1, position_m, .. } = requests[1] else { panic!("{requests:?}") };
    // NED (1, 2, -3) is ENU (2, 1, 3).
    assert_eq!(position_m, [2.0, 1.0, 3.0]);
    assert_eq!(acks(&out), vec![(2, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_ACCEPTED)]);
}

#[test]
fn with_commands_off_every_command_is_denied_and_moves_nothing() {
    let mut bridge = GcsBridge::new(47.0, 8.0, 400.0, 10.0, false, None);
    let mut out = Vec::new();
    let requests = bridge.on_bytes(
        &frames(&[arm(1), go_to(1, MavFrame::MAV_FRAME_LOCAL_NED, POSITION_ONLY)]),
        &fleet(),
        &mut out,
    );
    assert!(requests.is_empty(), "{requests:?}");
    assert_eq!(acks(&out), vec![(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, MavResult::MAV_RESULT_DENIED)]);
    assert_eq!(bridge.stats().denied, 2);
}

#[test]
fn broadcasts_strangers_other_frames_and_velocity_targets_move_nothing() {
    let mut bridge = GcsBridge::new(47.0, 8.0, 400.0, 10.0, true, None);
    let mut out = Vec::new();
    let takeoff = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_NAV_TAKEOFF,
        target_system: 1,
        ..Default::default()
    });
    let requests = bridge.on_bytes(
        &frames(&[
            arm(0),                                                    // broadcast
            arm(7),                                                    // no vehicle 7
            go_to(1, MavFrame::MAV_FRAME_BODY_FRD, POSITION_ONLY),     // another frame
            go_to(1, MavFrame::MAV_FRAME_LOCAL_NED, 0b1101_1100_0111), // velocity only
            takeoff,                                                   // not supported
        ]),
        &fleet(),
        &mut out,
    );
    assert!(requests.is_empty(), "{requests:?}");
    let s = bridge.stats();
    assert_eq!((s.not_ours, s.unsupported), (2, 3), "{s:?}");
    assert_eq!(acks(&out), vec![(1, MavCmd::MAV_CMD_NAV_TAKEOFF, MavResult::MAV_RESULT_UNSUPPORTED)]);
}

#[test]
fn with_a_signing_key_unsigned_and_wrongly_signed_frames_are_not_read() {
    let key = MavSigningKey::from_bytes([7; 32]);
    let mut bridge = GcsBridge::new(47.0, 8.0, 400.0, 10.0, true, Some(&key));
    let mut out = Vec::new();
    let unsigned = frames(&[arm(1)]);
    let mut wrong = Vec::new();
    encode_signed_into(&mut wrong, GCS, &arm(1), &MavSigning::new(&MavSigningKey::from_bytes([8; 32]), 0));
    assert!(bridge.on_bytes(&unsigned, &fleet(), &mut out).is_empty());
    assert!(bridge.on_bytes(&wrong, &fleet(), &mut out).is_empty());
    assert!(out.is_empty(), "no answer to a frame not read");
    let s = bridge.stats().frames;
    assert_eq!((s.unsigned_refused, s.bad_signatures), (1, 1), "{s:?}");
    // Signed with the key: read, and the answer is signed too.
    let mut signed = Vec::new();
    encode_signed_into(&mut signed, GCS, &arm(1), &MavSigning::new(&key, 0));
    assert_eq!(bridge.on_bytes(&signed, &fleet(), &mut out), vec![GcsRequest::Arm(1)]);
    let mut verifier = Framer::new();
    verifier.set_signing(Some(MavSigning::new(&key, 0)));
    verifier.push(&out);
    assert!(matches!(verifier.next_message(), Some((_, MavMessage::COMMAND_ACK(_)))));
}

#[test]
fn a_vehicle_id_past_255_is_not_shown_and_is_counted() {
    let mut bridge = GcsBridge::new(47.0, 8.0, 400.0, 10.0, true, None);
    let mut vehicles = fleet();
    vehicles[1].id = 300;
    let mut out = Vec::new();
    bridge.poll(Time::ZERO, &vehicles, &mut out);
    let mut framer = Framer::new();
    framer.push(&out);
    let systems: std::collections::BTreeSet<u32> =
        std::iter::from_fn(|| framer.next_message()).map(|(h, _)| h.system_id).collect();
    assert_eq!(systems, [1].into());
    assert_eq!(bridge.stats().unshown_vehicles, 1);
}
