//! Codec tests: round trips, golden vectors, malformed input.

mod common;

use common::*;
use proptest::prelude::*;
use teleop_protocol::codec::{FORMAT_VERSION, HEADER_LEN, MAX_PAYLOAD_LEN};
use teleop_protocol::*;

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The generic tests below iterate `every_kind()`: it must hold every kind,
/// in `MessageKind::ALL` order, so a new kind cannot skip them.
#[test]
fn the_samples_cover_every_kind() {
    let kinds: Vec<MessageKind> = every_kind().iter().map(Message::kind).collect();
    assert_eq!(kinds, MessageKind::ALL.to_vec());
}

#[test]
fn every_kind_round_trips_unsigned() {
    for message in every_kind() {
        let bytes = encode(&envelope(message), None, Time::ZERO).unwrap();
        let decoded = decode(&bytes, None).unwrap();
        assert_eq!(decoded.envelope, envelope(message));
        assert_eq!(decoded.signature, None);
        assert_eq!(message.kind() as u8, bytes[1]);
    }
}

/// Golden wire vectors, one per kind. A failure here means the wire format
/// changed: that is a protocol migration, so bump `FORMAT_VERSION`, keep
/// the old vectors in a decoder test for the old version if it must still be
/// read, and regenerate these (print `hex(&bytes)`), never just edit them.
///
/// Regenerated for version 2, which added the applied-command feedback
/// fields (state: `acting_since_vehicle`, `arrival_cmd_seq`,
/// `arrival_vehicle`; vehicle counters: `cmd_late_dropped`,
/// `cmd_reordered`, `cmd_stale` for `cmd_out_of_order`; ground counters:
/// `states_reordered`, `states_duplicate` for `states_out_of_order_dropped`).
/// Version 1 is no longer read: see `version_1_packets_are_refused`.
/// Version 3 added arming and the lease; version 4 made each command repeat
/// 12 earlier ones (was 4) and ground records carry the playout cap and
/// the measured delay percentiles; version 5 made the ground records'
/// counters the station's own (four more: setpoints refused, requests
/// sent, states naming another ground, forward delays measured).
#[test]
fn golden_vectors_per_kind() {
    let expected = [
        // Info
        "050100030000009d0003000000c1caa145b6f3dd3f091b9e5e29cb703f091b9e5e29cb703f2f6ea301bc \
         05823fcdcccccccccccc3f3b834c5380ffc83e392e8535059a7e3e00000000000000000000000000c092 \
         4003000000000000000000694040420f0000000000010000000000000000000000000000000000000000 \
         0000000000408f400000000000408f400000000000408f400000000000408fc00000000000407f40",
        // State
        "05020003000000c400921000000000000040c0d1df02000000000000000000f03f00000000000004c000 \
         00000000000a40000000000000e03f0000000000000000000000000000c0bf000000000000e03f000000 \
         000000e03f000000000000e0bf000000000000e03f9a9999999999b93f9a9999999999c9bf3333333333 \
         33d33f0000000000c08240000000000010834000000000006083400000000000b0834001000000681000 \
         0000000000001b23dd020000006b10000000000000007585df020000008877665544332211",
        // Command
        "0503000300000084024d0000000000000000e40b5402000000887766554433221100c5015a020000005c \
         8fc2f5285c12407b14ae47e17a843f7b14ae47e17a94bffa7e6abc7493683f0000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         000000000000000000000000000000000000000000000000000000000000000000000000000000000000 \
         0000000000000000000000000000000000000000000000",
        // Ping
        "050400030000001000090000000000000015cd5b0700000000",
        // Pong
        "050500030000002000090000000000000015cd5b070000000078ecffffffffffff60f0ffffffffffff",
        // LinkStats
        "05060003000000640000000000e803000000000000de030000000000000a000000000000000100000000 \
         000000020000000000000000000000000000000300000000000000040000000000000000e1f505000000 \
         0080778e06000000004059730700000000003b580800000000",
        // Setpoint
        "050700030000002c0005000000000000000000000000000040000000000000004000000000000000401f \
         85eb51b81ee93f01000000",
        // Truth
        "05080003000000740180b23dcf7e681618000000000000f03f00000000000004c00000000000000a4000 \
         0000000000e03f0000000000000000000000000000c0bf000000000000e03f000000000000e03f000000 \
         000000e0bf000000000000e03f9a9999999999b93f9a9999999999c9bf333333333333d33f5c8fc2f528 \
         5c12407b14ae47e17a843f7b14ae47e17a94bffa7e6abc7493683f0000000000c0824000000000001083 \
         4000000000006083400000000000b0834002000000e803000000000000de030000000000000300000000 \
         000000080000000000000001000000000000000200000000000000090000000000000000000000000000 \
         0004000000000000000500000000000000030000000000000007000000000000000b000000000000000c \
         000000000000000100000000000000020000000000000001000000000000000100000000000000000000 \
         0000000000d007000000000000000000000000c03f000000000000e03f000000000000d03f0600000000 \
         000000",
        // GroundRecord
        "050900030000008502000057c07e68161800e40b540200000000c5015a0200000040104e5a0200000000 \
         0000000000f03f00000000000000400000000000000840000000000000e0bf000000000000d03f000000 \
         0000000000000000000000f03f0000000000000000000000000000000000000000000000000000000000 \
         000000000000000000c03f000000000000d0bf00000000000000000000000000000000000000000000f8 \
         3f1f85eb51b81ee93f5c8fc2f5285c12407b14ae47e17a843f7b14ae47e17a94bffa7e6abc7493683f92 \
         1000000000000040c0d1df02000000000000000000f03f00000000000004c00000000000000a40000000 \
         000000e03f0000000000000000000000000000c0bf000000000000e03f000000000000e03f0000000000 \
         00e0bf000000000000e03f9a9999999999b93f9a9999999999c9bf333333333333d33f0000000000c082 \
         40000000000010834000000000006083400000000000b08340010000006810000000000000001b23dd02 \
         0000006b10000000000000007585df0200000088776655443322110003164e020000004d000000000000 \
         0001d007000000000000010000000000000008000000000000000000000000000000e803000000000000 \
         140000000000000013000000000000000100000000000000030000000000000000000000000000000200 \
         000000000000070000000000000001000000000000000400000000000000030000000000000005000000 \
         00000000de03000000000000f4010000000000002039e80e00000000c0ec1a100000000060a04d110000 \
         000040729b1100000000a0da811200000000a00f000000000000a0a24f0e000000004056820f00000000 \
         e009b51000000000c0db0211000000002044e91100000000",
    ];
    assert_eq!(expected.len(), MessageKind::ALL.len(), "one golden vector per kind");
    for (message, want) in every_kind().into_iter().zip(expected) {
        let bytes = encode(&envelope(message), None, Time::ZERO).unwrap();
        let want: String = want.split_whitespace().collect();
        assert_eq!(hex(&bytes), want, "golden vector of {:?} changed: protocol migration", message.kind());
    }
}

/// The signed layout too: header, payload, link id, 48-bit timestamp, tag.
#[test]
fn golden_vector_signed_command() {
    let mut signer = Signer::new(test_key(), 1);
    let bytes = encode(
        &envelope(Message::Command(command())),
        Some(&mut signer),
        Time::from_micros(0x0102_0304_0506 * 10),
    )
    .unwrap();
    let tail = &bytes[bytes.len() - 23..];
    assert_eq!(tail[0], 1, "link id (a ground's, as commands need)");
    assert_eq!(&tail[1..7], &[0x06, 0x05, 0x04, 0x03, 0x02, 0x01], "timestamp, little-endian u48");
    assert_eq!(bytes[2], 1, "signed flag");
    // Version 5 (its version byte is signed too), ground role key of vehicle 3.
    assert_eq!(hex(&tail[7..]), "5999f607c51a90f317462eb94cadd3a4", "tag changed: protocol migration");
}

/// Version 1's command vector (before the feedback fields): this build reads
/// version 2 only, and says so rather than misreading the payload.
#[test]
fn version_1_packets_are_refused() {
    let v1_command: String =
        "010300030000003c004d0000000000000000e40b540200000000c5015a020000005c8fc2f5285c12407b \
         14ae47e17a843f7b14ae47e17a94bffa7e6abc7493683f00000000"
            .split_whitespace()
            .collect();
    let bytes: Vec<u8> = (0..v1_command.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&v1_command[i..i + 2], 16).unwrap())
        .collect();
    assert_eq!(decode(&bytes, None).unwrap_err(), DecodeError::UnsupportedVersion(1));
}

#[test]
fn truncation_at_every_byte_is_refused() {
    let mut signer = Signer::new(test_key(), 1);
    for message in every_kind() {
        for signed in [false, true] {
            let s = if signed { Some(&mut signer) } else { None };
            let bytes = encode(&envelope(message), s, Time::from_secs_f64(1.0)).unwrap();
            for cut in 0..bytes.len() {
                let err = decode(&bytes[..cut], None).unwrap_err();
                assert!(
                    matches!(err, DecodeError::Truncated { .. }),
                    "{:?} cut at {cut}: {err:?}",
                    message.kind()
                );
            }
        }
    }
}

#[test]
fn trailing_bytes_are_refused() {
    let mut bytes = encode(&envelope(Message::State(state())), None, Time::ZERO).unwrap();
    bytes.push(0);
    assert_eq!(decode(&bytes, None).unwrap_err(), DecodeError::TrailingBytes { extra: 1 });
}

#[test]
fn payload_longer_than_its_message_is_refused() {
    // Declare one more payload byte than the message uses: the payload then
    // decodes with a byte left over.
    let mut bytes =
        encode(&envelope(Message::Ping(Ping { seq: 1, sent_ground: Time::ZERO })), None, Time::ZERO).unwrap();
    bytes.push(0);
    let len = u16::from_le_bytes([bytes[7], bytes[8]]) + 1;
    bytes[7..9].copy_from_slice(&len.to_le_bytes());
    assert!(matches!(decode(&bytes, None).unwrap_err(), DecodeError::PayloadTrailing { extra: 1, .. }));
}

#[test]
fn bad_version_unknown_kind_and_flags_are_refused() {
    let good = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
    for version in [0, FORMAT_VERSION - 1, FORMAT_VERSION + 1, 0xFF] {
        let mut b = good.clone();
        b[0] = version;
        assert_eq!(decode(&b, None).unwrap_err(), DecodeError::UnsupportedVersion(version));
    }
    let mut b = good.clone();
    b[1] = 0;
    assert_eq!(decode(&b, None).unwrap_err(), DecodeError::UnknownKind(0));
    let mut b = good.clone();
    b[1] = 200;
    assert_eq!(decode(&b, None).unwrap_err(), DecodeError::UnknownKind(200));
    let mut b = good;
    b[2] = 0x80;
    assert_eq!(decode(&b, None).unwrap_err(), DecodeError::UnknownFlags(0x80));
}

#[test]
fn oversized_lengths_are_refused() {
    let mut b = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
    b[7..9].copy_from_slice(&u16::MAX.to_le_bytes());
    assert!(matches!(decode(&b, None).unwrap_err(), DecodeError::PayloadTooLong { len: 65535, .. }));
    let mut b = vec![0u8; HEADER_LEN + MAX_PAYLOAD_LEN + 1];
    b[0] = FORMAT_VERSION;
    b[1] = 2;
    b[7..9].copy_from_slice(&((MAX_PAYLOAD_LEN + 1) as u16).to_le_bytes());
    assert!(matches!(decode(&b, None).unwrap_err(), DecodeError::PayloadTooLong { .. }));
}

#[test]
fn an_unknown_enum_variant_in_the_payload_is_refused() {
    let mut b = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
    // The command's mode follows seq, issue and apply times, thrust and
    // torque (and the ground id after the issue time): a u32 variant index at
    // payload offset 64.
    b[HEADER_LEN + 64] = 9;
    assert!(matches!(decode(&b, None).unwrap_err(), DecodeError::Payload { kind: MessageKind::Command, .. }));
}

#[test]
fn nan_and_infinities_are_refused_both_ways() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut c = command();
        c.thrust_n = bad;
        let env = envelope(Message::Command(c));
        assert_eq!(encode(&env, None, Time::ZERO).unwrap_err(), EncodeError::NonFinite { field: "thrust_n" });
        // Forge the bytes: encode a finite value, then overwrite it.
        let mut bytes = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
        let at = HEADER_LEN + 8 + 8 + 8 + 8;
        bytes[at..at + 8].copy_from_slice(&bad.to_le_bytes());
        assert_eq!(decode(&bytes, None).unwrap_err(), DecodeError::NonFinite { field: "thrust_n" });

        let mut s = state();
        s.world_from_body_wxyz[2] = bad;
        let err = encode(&envelope(Message::State(s)), None, Time::ZERO).unwrap_err();
        assert_eq!(err, EncodeError::NonFinite { field: "world_from_body_wxyz" });

        let mut t = truth();
        t.counters.saturation_time_s = bad;
        let err = encode(&envelope(Message::Truth(t)), None, Time::ZERO).unwrap_err();
        assert_eq!(err, EncodeError::NonFinite { field: "counters.saturation" });
        let mut r = ground_record();
        r.measurement.position_m[1] = bad;
        let err = encode(&envelope(Message::GroundRecord(r)), None, Time::ZERO).unwrap_err();
        assert_eq!(err, EncodeError::NonFinite { field: "measurement.position_m" });
    }
}

#[test]
fn random_bytes_never_panic() {
    // A cheap deterministic generator: decoding arbitrary input must return.
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut accepted = 0;
    for len in 0..400usize {
        let bytes: Vec<u8> = (0..len)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                x as u8
            })
            .collect();
        accepted += decode(&bytes, None).is_ok() as usize;
    }
    assert_eq!(accepted, 0, "random bytes should not form valid packets");
}

fn finite() -> impl Strategy<Value = f64> {
    -1e6f64..1e6
}

fn time() -> impl Strategy<Value = Time> {
    any::<i64>().prop_map(Time)
}

fn mode() -> impl Strategy<Value = VehicleMode> {
    prop_oneof![
        Just(VehicleMode::Idle),
        Just(VehicleMode::Remote),
        Just(VehicleMode::Failsafe),
        Just(VehicleMode::Disarmed)
    ]
}

fn any_state() -> impl Strategy<Value = State> {
    (
        any::<u64>(),
        time(),
        [finite(), finite(), finite()],
        [finite(), finite(), finite()],
        [finite(), finite(), finite(), finite()],
        [finite(), finite(), finite()],
        [finite(), finite(), finite(), finite()],
        mode(),
        any::<[u64; 3]>(),
        time(),
        time(),
    )
        .prop_map(|(seq, t, p, v, q, w, m, mode, cmd_seqs, acting_since, arrived)| State {
            lease_ground_id: cmd_seqs[2],
            seq,
            sample_time_vehicle: t,
            position_m: p,
            velocity_m_s: v,
            world_from_body_wxyz: q,
            omega_body_rad_s: w,
            motor_speeds_rad_s: m,
            mode,
            acting_cmd_seq: cmd_seqs[0],
            acting_since_vehicle: acting_since,
            arrival_cmd_seq: cmd_seqs[1],
            arrival_vehicle: arrived,
        })
}

fn any_message() -> impl Strategy<Value = Message> {
    let state = any_state().prop_map(Message::State);
    let command = (any::<[u64; 2]>(), time(), time(), finite(), [finite(), finite(), finite()], 0..4u8)
        .prop_map(|([seq, ground_id], issue, apply, f, tau, mode)| {
            Message::Command(Command {
                seq,
                issue_time_ground: issue,
                ground_id,
                apply_at_vehicle: apply,
                thrust_n: f,
                torque_body_nm: tau,
                mode: [CommandMode::Fly, CommandMode::Disarm, CommandMode::Arm, CommandMode::Takeover]
                    [mode as usize],
                earlier: [EarlierCommand {
                    seq: seq / 2,
                    apply_at_vehicle: apply,
                    thrust_n: f,
                    torque_body_nm: tau,
                }; EARLIER_COMMANDS],
            })
        });
    let info = (any::<u32>(), finite(), [finite(), finite(), finite()], finite(), any::<u32>(), finite())
        .prop_map(|(id, m, i, l, caps, rate)| {
            Message::Info(VehicleInfo {
                id,
                nominal: NominalParams {
                    mass_kg: m,
                    inertia_diag_kg_m2: i,
                    arm_m: l,
                    thrust_coeff_n_s2: 1e-6,
                    drag_coeff_nm_s2: 1e-7,
                    motor_speed_min_rad_s: 0.0,
                    motor_speed_max_rad_s: l,
                },
                capabilities: Capabilities(caps),
                state_rate_hz: rate,
                plant_step: Time::from_millis(1),
                geofence: Geofence { radius_m: m, ..Geofence::default() },
            })
        });
    let ping = (any::<u64>(), time()).prop_map(|(seq, t)| Message::Ping(Ping { seq, sent_ground: t }));
    let pong = (any::<u64>(), time(), time(), time()).prop_map(|(seq, a, b, c)| {
        Message::Pong(Pong { seq, sent_ground: a, received_vehicle: b, sent_vehicle: c })
    });
    let stats = (any::<[u64; 8]>(), time(), time()).prop_map(|(n, a, b)| {
        Message::LinkStats(LinkStats {
            source: StatsSource::Vehicle,
            packets_in: n[0],
            packets_out: n[1],
            lost: n[2],
            duplicated: n[3],
            reordered: n[4],
            queue_drops: n[5],
            late: n[6],
            rejected: n[7],
            delay_p50: a,
            delay_p90: a,
            delay_p99: b,
            delay_max: b,
        })
    });
    let setpoint =
        (any::<u64>(), [finite(), finite(), finite()], finite(), 0..3u8).prop_map(|(seq, p, yaw, r)| {
            let request = [PilotRequest::None, PilotRequest::Arm, PilotRequest::Disarm][r as usize];
            Message::Setpoint(Setpoint { seq, position_m: p, yaw_rad: yaw, request })
        });
    let truth = (
        time(),
        [finite(), finite(), finite()],
        [finite(), finite(), finite(), finite()],
        [finite(), finite(), finite(), finite()],
        mode(),
        any::<[u64; 20]>(),
        [finite(), finite(), finite()],
    )
        .prop_map(|(t, p, q, m, mode, n, sat)| {
            Message::Truth(Truth {
                sample_time_unix: t,
                position_m: p,
                velocity_m_s: [q[1], q[2], q[3]],
                world_from_body_wxyz: q,
                omega_body_rad_s: [m[0], m[1], m[2]],
                thrust_n: m[3],
                torque_body_nm: p,
                motor_speeds_rad_s: m,
                mode,
                counters: VehicleCounters {
                    cmd_received: n[0],
                    cmd_applied: n[1],
                    cmd_late: n[2],
                    cmd_late_dropped: n[3],
                    cmd_duplicate: n[4],
                    cmd_reordered: n[5],
                    cmd_stale: n[6],
                    cmd_invalid: n[7],
                    cmd_missing: n[8],
                    cmd_superseded: n[9],
                    cmd_recovered: n[10],
                    cmd_disarmed: n[14],
                    cmd_not_in_control: n[15],
                    cmd_clamped: n[16],
                    arms: n[17],
                    lease_takeovers: n[18],
                    envelope_exits: n[19],
                    failsafe_events: n[10],
                    touchdowns: n[11],
                    state_samples: n[12],
                    saturation_time_s: sat[0],
                    saturation_max_thrust_shortfall_n: sat[1],
                    saturation_max_torque_shortfall_nm: sat[2],
                    rejected: n[13],
                },
            })
        });
    let record = (
        [time(), time(), time(), time(), time()],
        [finite(), finite(), finite()],
        [finite(), finite(), finite(), finite()],
        [finite(), finite(), finite(), finite()],
        any::<[u64; 16]>(),
        any_state(),
        any::<bool>(),
    )
        .prop_map(|(t, p, q, w, n, measurement, capped)| {
            Message::GroundRecord(GroundRecord {
                ground_start_unix: t[0],
                now_ground: t[1],
                apply_at_ground: t[2],
                apply_at_vehicle: t[3],
                predicted_position_m: p,
                predicted_velocity_m_s: [q[0], q[1], q[2]],
                predicted_world_from_body_wxyz: q,
                predicted_omega_body_rad_s: [w[0], w[1], w[2]],
                reference_position_m: [p[2], p[0], p[1]],
                reference_yaw_rad: w[3],
                thrust_n: q[3],
                torque_body_nm: [w[1], w[2], w[3]],
                measurement,
                measurement_sample_time_ground: t[4],
                command_seq: n[12],
                playout_capped: capped,
                forward_delay: DelaySummary {
                    samples: n[14],
                    p50: t[0],
                    p90: t[1],
                    p99: t[2],
                    p99_5: t[3],
                    max: t[4],
                },
                backward_delay: DelaySummary {
                    samples: n[15],
                    p50: t[4],
                    p90: t[3],
                    p99: t[2],
                    p99_5: t[1],
                    max: t[0],
                },
                counters: GroundCounters {
                    states_received: n[0],
                    states_reordered: n[1],
                    states_duplicate: n[2],
                    states_rejected: n[3],
                    commands_sent: n[4],
                    pings_sent: n[5],
                    pongs_received: n[6],
                    pongs_rejected: n[7],
                    ticks_without_command: n[8],
                    controller_fallbacks: n[9],
                    setpoints_applied: n[10],
                    rejected: n[11],
                    playout_cap_events: n[13],
                    setpoints_refused: n[14],
                    requests_sent: n[15],
                    states_not_in_control: n[12],
                    forward_delay_samples: n[0] ^ n[15],
                },
            })
        });
    prop_oneof![state, command, info, ping, pong, stats, setpoint, truth, record]
}

proptest! {
    #[test]
    fn any_message_round_trips(message in any_message(), id in any::<u32>(), signed in any::<bool>(), index in 0..64u8) {
        let env = Envelope { vehicle_id: id, message };
        // Signed on a link of the role that sends this kind (any role for link stats).
        let role = Role::signer_of(message.kind()).unwrap_or(Role::Pilot);
        let mut signer = Signer::new(test_key(), role.link_id(index));
        let bytes = encode(&env, if signed { Some(&mut signer) } else { None }, Time::from_secs_f64(5.0)).unwrap();
        let mut verifier = Verifier::new(test_key(), signed).with_now(Time::from_secs_f64(5.0));
        let decoded = decode(&bytes, Some(&mut verifier)).unwrap();
        prop_assert_eq!(decoded.envelope, env);
        prop_assert_eq!(decoded.signature.is_some(), signed);
    }

    #[test]
    fn mutated_packets_never_panic(message in any_message(), at in any::<prop::sample::Index>(), byte in any::<u8>()) {
        let mut bytes = encode(&envelope(message), None, Time::ZERO).unwrap();
        let i = at.index(bytes.len());
        bytes[i] = byte;
        let _ = decode(&bytes, None);
    }
}

/// `docs/protocol.md` states each kind's byte and payload length; they must
/// be the encoder's (a wire change that forgets the document fails here).
#[test]
fn the_protocol_document_matches_the_codec() {
    let doc = include_str!("../../docs/protocol.md");
    assert!(doc.starts_with(&format!("# The teleop wire protocol (format {FORMAT_VERSION})")));
    for message in every_kind() {
        let bytes = encode(&envelope(message), None, Time::ZERO).unwrap();
        let payload_len = u16::from_le_bytes([bytes[7], bytes[8]]);
        let row = format!("| {:?} | {} | {} |", message.kind(), message.kind() as u8, payload_len);
        assert!(doc.contains(&row), "docs/protocol.md lacks the row `{row}`");
        let section = format!("### {} ({payload_len} bytes)", section_name(message.kind()));
        assert!(doc.contains(&section), "docs/protocol.md lacks `{section}`");
    }
}

/// The document's worked example decodes to what it says: its first line
/// of hex (up to the annotations) is a whole Ping packet.
#[test]
fn the_protocol_documents_golden_ping_decodes_to_what_it_says() {
    let doc = include_str!("../../docs/protocol.md");
    let section = doc.split("## Golden vectors").nth(1).expect("a golden vectors section");
    let block = section.split("```").nth(1).expect("a code block");
    let hex_line = block.lines().find(|l| !l.trim().is_empty()).expect("a line of hex");
    let hex: String = hex_line.split_whitespace().collect();
    let bytes: Vec<u8> = (0..hex.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&hex[i..i + 2], 16).expect("hex digits"))
        .collect();
    let decoded = decode(&bytes, None).expect("the documented packet decodes");
    assert_eq!(bytes[0], FORMAT_VERSION, "the documented version is this build's");
    assert_eq!(decoded.envelope.vehicle_id, 3);
    assert!(decoded.signature.is_none(), "documented as unsigned");
    assert_eq!(
        decoded.envelope.message,
        Message::Ping(Ping { seq: 9, sent_ground: Time::from_nanos(123_456_789) }),
        "the documented fields"
    );
}

/// The layout section of a kind: its payload struct's name.
fn section_name(kind: MessageKind) -> &'static str {
    match kind {
        MessageKind::Info => "VehicleInfo",
        MessageKind::State => "State",
        MessageKind::Command => "Command",
        MessageKind::Ping => "Ping",
        MessageKind::Pong => "Pong",
        MessageKind::LinkStats => "LinkStats",
        MessageKind::Setpoint => "Setpoint",
        MessageKind::Truth => "Truth",
        MessageKind::GroundRecord => "GroundRecord",
    }
}
