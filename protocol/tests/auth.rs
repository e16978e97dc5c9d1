//! Authentication tests (SPEC section 8): tags, and the per-stream sliding
//! anti-replay window with its clock bounds.

mod common;

use common::*;
use teleop_protocol::auth::{FIRST_PACKET_MAX_SKEW, MAX_AHEAD_OF_RECEIVER, TIMESTAMP_UNIT_NS};
use teleop_protocol::*;

/// The receiver's clock in these tests, in timestamp units (10 us) since the
/// signing epoch: about 2.8 hours in, so a minute either side stays positive.
const NOW_UNITS: i64 = 1_000_000_000;
const UNITS_PER_S: i64 = 100_000;
/// The anti-replay window, in timestamp units.
const WINDOW_UNITS: i64 = TimestampWindow::SIZE as i64;

fn at_units(units: i64) -> Time {
    Time::from_micros(units * 10)
}

/// Signed at `now_units` timestamp units (10 us) after the signing epoch.
fn signed_command(signer: &mut Signer, now_units: i64) -> Vec<u8> {
    encode(&envelope(Message::Command(command())), Some(signer), at_units(now_units)).unwrap()
}

/// A command signed by a sender whose clock reads `units`: its timestamp is
/// exactly `units` (a fresh signer has no earlier timestamp to stay above).
fn signed_at(units: i64) -> Vec<u8> {
    signed_command(&mut Signer::new(test_key(), 1), units)
}

fn verifier_at(now_units: i64) -> Verifier {
    Verifier::new(test_key(), true).with_now(at_units(now_units))
}

/// Accepted, or refused by the replay rules (any other refusal fails the test).
fn verdict(bytes: &[u8], verifier: &mut Verifier) -> Result<(), ReplayReason> {
    match decode(bytes, Some(verifier)) {
        Ok(_) => Ok(()),
        Err(DecodeError::Replay { reason, .. }) => Err(reason),
        Err(other) => panic!("refused, but not by the replay rules: {other}"),
    }
}

/// A deterministic shuffle (xorshift, Fisher-Yates).
fn shuffle<T>(items: &mut [T], mut seed: u64) {
    for i in (1..items.len()).rev() {
        seed ^= seed << 13;
        seed ^= seed >> 7;
        seed ^= seed << 17;
        items.swap(i, (seed % (i as u64 + 1)) as usize);
    }
}

fn highest(verifier: &Verifier) -> Option<u64> {
    verifier.highest_timestamp(3, 1, MessageKind::Command)
}

#[test]
fn a_signed_packet_verifies_with_the_right_key() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = verifier_at(NOW_UNITS);
    let decoded = decode(&signed_command(&mut signer, NOW_UNITS), Some(&mut verifier)).unwrap();
    assert_eq!(decoded.signature, Some(SignatureInfo { link_id: 1, timestamp: NOW_UNITS as u64 }));
}

#[test]
fn the_wrong_key_is_refused() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = Verifier::new(Key::from_bytes([0xAB; 32]), true).with_now(at_units(NOW_UNITS));
    assert_eq!(
        decode(&signed_command(&mut signer, NOW_UNITS), Some(&mut verifier)).unwrap_err(),
        DecodeError::BadSignature
    );
}

#[test]
fn one_flipped_bit_anywhere_is_refused() {
    let mut signer = Signer::new(test_key(), 1);
    let bytes = signed_command(&mut signer, NOW_UNITS);
    for byte in 0..bytes.len() {
        for bit in 0..8 {
            let mut altered = bytes.clone();
            altered[byte] ^= 1 << bit;
            let mut verifier = verifier_at(NOW_UNITS);
            assert!(
                decode(&altered, Some(&mut verifier)).is_err(),
                "flip of bit {bit} in byte {byte} accepted"
            );
        }
    }
}

#[test]
fn a_duplicate_is_refused_the_second_time() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = verifier_at(NOW_UNITS);
    // 200 Hz for a quarter of a second.
    let packets: Vec<Vec<u8>> = (0..50).map(|i| signed_command(&mut signer, NOW_UNITS + i * 500)).collect();
    for p in &packets {
        assert_eq!(verdict(p, &mut verifier), Ok(()));
    }
    for p in &packets {
        assert_eq!(verdict(p, &mut verifier), Err(ReplayReason::Duplicate));
    }
    assert_eq!(
        decode(&packets[7], Some(&mut verifier)).unwrap_err(),
        DecodeError::Replay {
            link_id: 1,
            timestamp: (NOW_UNITS + 7 * 500) as u64,
            reason: ReplayReason::Duplicate
        }
    );
    // Another link's stream has its own window.
    let mut other = Signer::new(test_key(), Role::Ground.link_id(1));
    decode(&signed_command(&mut other, NOW_UNITS - 500), Some(&mut verifier)).unwrap();
}

#[test]
fn reordered_packets_within_the_window_are_each_accepted_once() {
    // Signed in order 5 ms apart, spanning just under the window (1.28 s).
    const SPACING_UNITS: i64 = 500;
    let count = WINDOW_UNITS / SPACING_UNITS;
    let mut signer = Signer::new(test_key(), 1);
    let mut packets: Vec<Vec<u8>> =
        (0..count).map(|i| signed_command(&mut signer, NOW_UNITS + i * SPACING_UNITS)).collect();
    for seed in [1, 0x9E37_79B9_7F4A_7C15, 12345] {
        shuffle(&mut packets, seed);
        let mut verifier = verifier_at(NOW_UNITS);
        for (i, p) in packets.iter().enumerate() {
            assert_eq!(verdict(p, &mut verifier), Ok(()), "seed {seed}: delivery {i}");
        }
        shuffle(&mut packets, seed + 1);
        for (i, p) in packets.iter().enumerate() {
            assert_eq!(verdict(p, &mut verifier), Err(ReplayReason::Duplicate), "seed {seed}: again {i}");
        }
        assert_eq!(highest(&verifier), Some((NOW_UNITS + (count - 1) * SPACING_UNITS) as u64));
    }
}

#[test]
fn jittered_delivery_of_a_long_stream_is_all_accepted_once() {
    // 10 s at 200 Hz, each packet delayed 50..350 ms: heavy reordering,
    // never deeper than the window. The receiver's clock is the arrival time.
    const SPACING_UNITS: i64 = 500;
    let mut signer = Signer::new(test_key(), 1);
    let mut seed: u64 = 0x2545_F491_4F6C_DD1D;
    let mut arrivals: Vec<(i64, usize, Vec<u8>)> = (0..2000)
        .map(|i| {
            let sent = NOW_UNITS + i as i64 * SPACING_UNITS;
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            let delay = 5_000 + (seed % 30_000) as i64;
            (sent + delay, i, signed_command(&mut signer, sent))
        })
        .collect();
    arrivals.sort_by_key(|(arrival, i, _)| (*arrival, *i));
    let overtaken = arrivals.windows(2).filter(|w| w[1].1 < w[0].1).count();
    assert!(overtaken > 500, "the delays should reorder the stream: {overtaken}");
    let mut verifier = verifier_at(NOW_UNITS);
    for (arrival, i, p) in &arrivals {
        verifier.set_now(at_units(*arrival));
        assert_eq!(verdict(p, &mut verifier), Ok(()), "packet {i}");
    }
    for (_, i, p) in &arrivals {
        assert!(verdict(p, &mut verifier).is_err(), "packet {i} accepted twice");
    }
}

#[test]
fn replays_and_late_packets_below_the_window_are_refused_as_too_old() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = verifier_at(NOW_UNITS);
    let accepted = signed_command(&mut signer, NOW_UNITS);
    let never_delivered = signed_command(&mut signer, NOW_UNITS + 1);
    let later = signed_command(&mut signer, NOW_UNITS + 2 * UNITS_PER_S);
    decode(&accepted, Some(&mut verifier)).unwrap();
    decode(&later, Some(&mut verifier)).unwrap();
    let too_old = ReplayReason::BelowWindow { highest_timestamp: (NOW_UNITS + 2 * UNITS_PER_S) as u64 };
    assert_eq!(verdict(&accepted, &mut verifier), Err(too_old), "a replay of an old packet");
    assert_eq!(verdict(&never_delivered, &mut verifier), Err(too_old), "a packet 2 s late");
    assert_eq!(
        decode(&accepted, Some(&mut verifier)).unwrap_err().to_string(),
        format!(
            "timestamp {NOW_UNITS} on link 1 refused: older than the anti-replay window below the newest \
             accepted, {} (too old to tell from a replay)",
            NOW_UNITS + 2 * UNITS_PER_S
        )
    );
}

#[test]
fn a_first_packet_within_60_s_of_the_receiver_is_accepted_and_beyond_refused() {
    let skew_units = FIRST_PACKET_MAX_SKEW.as_nanos() / TIMESTAMP_UNIT_NS;
    let ahead_units = MAX_AHEAD_OF_RECEIVER.as_nanos() / TIMESTAMP_UNIT_NS;
    assert_eq!((skew_units, ahead_units), (60 * UNITS_PER_S, 60 * UNITS_PER_S));
    let receiver_timestamp = NOW_UNITS as u64;
    let cases = [
        (-skew_units - 1, Err(ReplayReason::FirstPacketTooFar { receiver_timestamp })),
        (-skew_units, Ok(())),
        (-1, Ok(())),
        (0, Ok(())),
        (ahead_units, Ok(())),
        (ahead_units + 1, Err(ReplayReason::FromTheFuture { receiver_timestamp })),
        (-100 * UNITS_PER_S, Err(ReplayReason::FirstPacketTooFar { receiver_timestamp })),
        (100 * UNITS_PER_S, Err(ReplayReason::FromTheFuture { receiver_timestamp })),
    ];
    for (offset, want) in cases {
        let mut verifier = verifier_at(NOW_UNITS);
        assert_eq!(verdict(&signed_at(NOW_UNITS + offset), &mut verifier), want, "offset {offset} units");
        // A refused first packet opens no stream.
        assert_eq!(highest(&verifier).is_some(), want.is_ok(), "offset {offset} units");
    }
}

#[test]
fn only_a_streams_first_packet_is_held_to_60_s_in_the_past() {
    // A sender 59 s behind the receiver opens its stream; as both clocks run
    // on, its packets stay 59 s behind and keep being accepted, even once
    // the receiver's clock has moved further than 60 s past the first one.
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = verifier_at(NOW_UNITS);
    let behind = 59 * UNITS_PER_S;
    for second in 0..5 {
        let now = NOW_UNITS + second * UNITS_PER_S;
        verifier.set_now(at_units(now));
        assert_eq!(verdict(&signed_command(&mut signer, now - behind), &mut verifier), Ok(()));
    }
    // But the same sender's clock on a new link (a new stream) is refused
    // once it is more than 60 s behind.
    verifier.set_now(at_units(NOW_UNITS + 2 * UNITS_PER_S));
    let mut new_link = Signer::new(test_key(), 9);
    let bytes = signed_command(&mut new_link, NOW_UNITS - behind - UNITS_PER_S - 1);
    assert!(matches!(verdict(&bytes, &mut verifier), Err(ReplayReason::FirstPacketTooFar { .. })));
}

#[test]
fn a_packet_from_the_future_is_refused_first_or_not_and_moves_nothing() {
    let mut verifier = verifier_at(NOW_UNITS);
    decode(&signed_at(NOW_UNITS), Some(&mut verifier)).unwrap();
    let future = signed_at(NOW_UNITS + 61 * UNITS_PER_S);
    assert_eq!(
        verdict(&future, &mut verifier),
        Err(ReplayReason::FromTheFuture { receiver_timestamp: NOW_UNITS as u64 })
    );
    assert_eq!(highest(&verifier), Some(NOW_UNITS as u64), "the window did not move");
    assert_eq!(verdict(&signed_at(NOW_UNITS - 1), &mut verifier), Ok(()), "still inside the window");
    // The bound moves with the receiver's clock: two seconds on, the same
    // (authentic) packet is 59 s ahead and accepted.
    verifier.set_now(at_units(NOW_UNITS + 2 * UNITS_PER_S));
    assert_eq!(verdict(&future, &mut verifier), Ok(()));
}

#[test]
fn a_forged_or_altered_packet_never_moves_the_window() {
    let mut verifier = verifier_at(NOW_UNITS);
    decode(&signed_at(NOW_UNITS), Some(&mut verifier)).unwrap();
    // Forged (another key), 10 s newer: it would push everything below out.
    let mut forger = Signer::new(Key::from_bytes([9; 32]), 1);
    let forged = signed_command(&mut forger, NOW_UNITS + 10 * UNITS_PER_S);
    assert_eq!(decode(&forged, Some(&mut verifier)).unwrap_err(), DecodeError::BadSignature);
    // Altered: a genuine newer packet with one payload bit flipped, and one
    // with its timestamp rewritten.
    let genuine = signed_at(NOW_UNITS + 5 * UNITS_PER_S);
    let mut altered_payload = genuine.clone();
    altered_payload[12] ^= 0x10;
    let mut altered_timestamp = genuine.clone();
    let ts_at = altered_timestamp.len() - 22;
    altered_timestamp[ts_at..ts_at + 6]
        .copy_from_slice(&((NOW_UNITS + 20 * UNITS_PER_S) as u64).to_le_bytes()[..6]);
    for altered in [&altered_payload, &altered_timestamp] {
        assert_eq!(decode(altered, Some(&mut verifier)).unwrap_err(), DecodeError::BadSignature);
    }
    assert_eq!(highest(&verifier), Some(NOW_UNITS as u64), "no forged packet moved the window");
    // Proof by behaviour: a slightly older genuine packet is still inside the
    // window, and the genuine newer one was never marked seen.
    assert_eq!(verdict(&signed_at(NOW_UNITS - 100), &mut verifier), Ok(()));
    assert_eq!(verdict(&genuine, &mut verifier), Ok(()));
    // Nor does a forged packet open a stream.
    let mut forger_link5 = Signer::new(Key::from_bytes([9; 32]), 5);
    let forged5 = signed_command(&mut forger_link5, NOW_UNITS);
    assert_eq!(decode(&forged5, Some(&mut verifier)).unwrap_err(), DecodeError::BadSignature);
    assert_eq!(verifier.highest_timestamp(3, 5, MessageKind::Command), None);
}

#[test]
fn each_message_kind_is_its_own_replay_stream() {
    // A ping signed long before a command may arrive after it (different
    // keys are not ordered): it is still fresh on the ping stream.
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = verifier_at(NOW_UNITS);
    let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::ZERO });
    let ping_bytes = encode(&envelope(ping), Some(&mut signer), at_units(NOW_UNITS)).unwrap();
    let cmd_bytes = signed_command(&mut signer, NOW_UNITS + 5 * UNITS_PER_S);
    decode(&cmd_bytes, Some(&mut verifier)).unwrap();
    decode(&ping_bytes, Some(&mut verifier)).unwrap();
    // But replaying either is refused.
    assert_eq!(verdict(&ping_bytes, &mut verifier), Err(ReplayReason::Duplicate));
    assert_eq!(verdict(&cmd_bytes, &mut verifier), Err(ReplayReason::Duplicate));
}

#[test]
fn timestamps_strictly_increase_even_within_one_microsecond() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = verifier_at(NOW_UNITS);
    for _ in 0..5 {
        decode(&signed_command(&mut signer, NOW_UNITS), Some(&mut verifier)).unwrap();
    }
    assert_eq!(highest(&verifier), Some(NOW_UNITS as u64 + 4));
}

#[test]
fn without_a_receiver_clock_signed_packets_are_refused() {
    let bytes = signed_at(NOW_UNITS);
    let mut verifier = Verifier::new(test_key(), false);
    assert_eq!(verifier.now(), None);
    assert_eq!(decode(&bytes, Some(&mut verifier)).unwrap_err(), DecodeError::NoReceiverClock);
    assert_eq!(highest(&verifier), None);
    // Unsigned packets need no clock (this verifier does not require signing).
    let unsigned = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
    assert!(decode(&unsigned, Some(&mut verifier)).unwrap().signature.is_none());
    verifier.set_now(at_units(NOW_UNITS));
    assert!(decode(&bytes, Some(&mut verifier)).unwrap().signature.is_some());
}

#[test]
fn unsigned_packets_are_refused_when_signing_is_required() {
    let bytes = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
    let mut strict = Verifier::new(test_key(), true);
    assert_eq!(decode(&bytes, Some(&mut strict)).unwrap_err(), DecodeError::Unsigned);
    let mut lenient = Verifier::new(test_key(), false);
    assert!(decode(&bytes, Some(&mut lenient)).unwrap().signature.is_none());
}

/// The replay rules' verdicts on a fixed sequence of timestamps, one stream,
/// the receiver's clock fixed at `NOW_UNITS`. A change here changes which
/// packets a receiver accepts.
#[test]
fn golden_verdicts_of_a_fixed_timestamp_sequence() {
    use ReplayReason::*;
    const S: i64 = UNITS_PER_S;
    const W: i64 = WINDOW_UNITS;
    let now = NOW_UNITS as u64;
    let opened = (NOW_UNITS - 59 * S) as u64;
    let sequence: [(i64, Result<(), ReplayReason>); 15] = [
        (NOW_UNITS - 61 * S, Err(FirstPacketTooFar { receiver_timestamp: now })),
        (NOW_UNITS + 61 * S, Err(FromTheFuture { receiver_timestamp: now })),
        (NOW_UNITS - 59 * S, Ok(())),
        (NOW_UNITS - 59 * S, Err(Duplicate)),
        // Below the first packet, inside the window: reordered, accepted.
        (NOW_UNITS - 59 * S - 1, Ok(())),
        (NOW_UNITS - 59 * S - W, Err(BelowWindow { highest_timestamp: opened })),
        (NOW_UNITS - 59 * S - W + 1, Ok(())),
        (NOW_UNITS - 59 * S - W + 1, Err(Duplicate)),
        // A jump of 59 s moves the window past all of the above.
        (NOW_UNITS, Ok(())),
        (NOW_UNITS - 59 * S - 1, Err(BelowWindow { highest_timestamp: now })),
        (NOW_UNITS - 1, Ok(())),
        (NOW_UNITS - 1, Err(Duplicate)),
        (NOW_UNITS + 60 * S, Ok(())),
        (NOW_UNITS + 60 * S + 1, Err(FromTheFuture { receiver_timestamp: now })),
        (NOW_UNITS, Err(BelowWindow { highest_timestamp: (NOW_UNITS + 60 * S) as u64 })),
    ];
    let mut verifier = verifier_at(NOW_UNITS);
    for (i, (timestamp, want)) in sequence.into_iter().enumerate() {
        assert_eq!(verdict(&signed_at(timestamp), &mut verifier), want, "entry {i}: timestamp {timestamp}");
    }
}

#[test]
fn key_files_round_trip_and_bad_ones_are_refused() {
    let key = test_key();
    let text = key.to_key_file_contents();
    assert_eq!(Key::from_key_file_contents(&text).unwrap(), key);
    assert!(!format!("{key:?}").contains(&text.lines().nth(1).unwrap()[..8]), "Debug must not show the key");
    assert_eq!(Key::from_key_file_contents("abcd"), Err(KeyError::WrongLength(4)));
    assert_eq!(Key::from_key_file_contents(&"zz".repeat(32)), Err(KeyError::NotHex('z')));
}

/// The envelope `envelope()` uses, about vehicle 3 (see common).
const VEHICLE: VehicleId = 3;

#[test]
fn each_kind_is_accepted_only_from_the_role_that_sends_it() {
    let mut verifier = verifier_at(NOW_UNITS);
    // A command signed on a vehicle link (with the vehicle role's key) is refused.
    let mut as_vehicle = Signer::new(test_key(), Role::Vehicle.link_id(0));
    let bytes = signed_command(&mut as_vehicle, NOW_UNITS);
    assert_eq!(
        decode(&bytes, Some(&mut verifier)).unwrap_err(),
        DecodeError::WrongRole { link_id: 2, kind: MessageKind::Command }
    );
    // A link id of no role signs nothing.
    let mut no_role = Signer::new(test_key(), 4);
    let err = encode(&envelope(Message::Command(command())), Some(&mut no_role), at_units(NOW_UNITS));
    assert_eq!(err.unwrap_err(), EncodeError::NoKey { vehicle_id: VEHICLE, link_id: 4 });
    // A ground link that signs with the vehicle role's key (a forger who
    // holds the vehicle's role key and relabels the link) fails the tag.
    let vehicle_role_key = KeyRing::Fleet(test_key()).role_key(VEHICLE, Role::Vehicle).unwrap();
    let mut relabelled = Signer::new(KeyRing::Vehicle { id: VEHICLE, key: vehicle_role_key }, 1);
    let bytes = signed_command(&mut relabelled, NOW_UNITS);
    assert_eq!(decode(&bytes, Some(&mut verifier)).unwrap_err(), DecodeError::BadSignature);
    // The right role verifies.
    let mut ground = Signer::new(test_key(), Role::Ground.link_id(0));
    decode(&signed_command(&mut ground, NOW_UNITS), Some(&mut verifier)).unwrap();
}

#[test]
fn a_vehicle_key_signs_and_reads_for_its_own_vehicle_only() {
    let fleet = KeyRing::Fleet(test_key());
    let own = KeyRing::Vehicle { id: VEHICLE, key: fleet.vehicle_key(VEHICLE).unwrap() };
    let other = KeyRing::Vehicle { id: 4, key: fleet.vehicle_key(4).unwrap() };
    assert_ne!(fleet.vehicle_key(3), fleet.vehicle_key(4));
    assert_eq!(other.vehicle_key(VEHICLE), None);
    // Vehicle 4's key cannot sign a command for vehicle 3 at all...
    let mut four = Signer::new(other.clone(), Role::Ground.link_id(0));
    let err = encode(&envelope(Message::Command(command())), Some(&mut four), at_units(NOW_UNITS));
    assert_eq!(err.unwrap_err(), EncodeError::NoKey { vehicle_id: VEHICLE, link_id: 1 });
    // ...and a command for vehicle 3 signed with vehicle 4's ground key
    // (the envelope relabelled) fails vehicle 3's check.
    let four_ground = fleet.role_key(4, Role::Ground).unwrap();
    let mut relabelled = Signer::new(KeyRing::Vehicle { id: VEHICLE, key: four_ground }, 1);
    let mut verifier = Verifier::new(own.clone(), true).with_now(at_units(NOW_UNITS));
    let bytes = signed_command(&mut relabelled, NOW_UNITS);
    assert_eq!(decode(&bytes, Some(&mut verifier)).unwrap_err(), DecodeError::BadSignature);
    // The fleet's ground signs what vehicle 3's own key verifies.
    let mut ground = Signer::new(fleet.clone(), 1);
    decode(&signed_command(&mut ground, NOW_UNITS), Some(&mut verifier)).unwrap();
    // Vehicle 4's key cannot read vehicle 3's packets either.
    let mut four_verifier = Verifier::new(other, true).with_now(at_units(NOW_UNITS));
    let bytes = signed_command(&mut ground, NOW_UNITS + 1);
    assert_eq!(decode(&bytes, Some(&mut four_verifier)).unwrap_err(), DecodeError::NoKeyForVehicle(VEHICLE));
}

#[test]
fn the_key_derivation_is_pinned_and_vehicle_key_files_round_trip() {
    // Golden vector: HKDF-SHA256 with this crate's salts and labels, from
    // the all-0x42 master key. A change here breaks every deployed vehicle key.
    let fleet = KeyRing::Fleet(Key::from_bytes([0x42; 32]));
    let hex = |k: Key| k.secret_bytes().iter().map(|b| format!("{b:02x}")).collect::<String>();
    let v7 = fleet.vehicle_key(7).unwrap();
    let golden_v7 = hex(v7.clone());
    assert_eq!(golden_v7.len(), 64);
    assert_eq!(hex(fleet.vehicle_key(7).unwrap()), golden_v7, "deterministic");
    let ring = KeyRing::Vehicle { id: 7, key: v7 };
    let text = ring.to_key_file_contents();
    assert!(text.contains("vehicle 7"), "{text}");
    assert_eq!(KeyRing::from_key_file_contents(&text).unwrap(), ring);
    assert_eq!(
        KeyRing::from_key_file_contents(&fleet.to_key_file_contents()).unwrap(),
        fleet,
        "a fleet key file has no vehicle line"
    );
    assert_eq!(
        KeyRing::from_key_file_contents("vehicle x\n").unwrap_err(),
        KeyError::BadVehicleLine("x".into())
    );
    assert_eq!(ring.role_key(7, Role::Ground), fleet.role_key(7, Role::Ground));
    assert_ne!(fleet.role_key(7, Role::Ground), fleet.role_key(7, Role::Vehicle));
    assert_ne!(fleet.role_key(7, Role::Ground), fleet.role_key(7, Role::Pilot));
    assert_eq!(golden_v7, GOLDEN_VEHICLE_7_KEY);
}

/// Computed independently with Python's `hmac` (RFC 5869 extract + one expand block).
const GOLDEN_VEHICLE_7_KEY: &str = "3c5c90f72118bdd72e4858cb8db09403ce683d611291c986304e2c6cb55374b4";

#[test]
fn a_stream_captured_before_the_receiver_started_cannot_be_replayed_into_it() {
    // Captured a second before the receiver (re)started, replayed just after.
    let mut signer = Signer::new(test_key(), 1);
    let captured: Vec<Vec<u8>> =
        (0..5).map(|i| signed_command(&mut signer, NOW_UNITS - UNITS_PER_S + i * 100)).collect();
    let mut restarted = verifier_at(NOW_UNITS + 10);
    restarted.set_not_before(at_units(NOW_UNITS));
    for bytes in &captured {
        assert_eq!(
            verdict(bytes, &mut restarted),
            Err(ReplayReason::SignedBeforeReceiverStart { not_before: NOW_UNITS as u64 })
        );
    }
    assert_eq!(restarted.highest_timestamp(3, 1, MessageKind::Command), None, "no stream opened");
    // The same sender signing after the start is heard, and its stream then
    // takes reordered packets from before the start as any window does.
    let fresh = signed_command(&mut signer, NOW_UNITS + 5);
    assert_eq!(verdict(&fresh, &mut restarted), Ok(()));
    assert_eq!(verdict(&captured[4], &mut restarted), Ok(()), "inside an open stream's window");
}
