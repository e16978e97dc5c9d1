//! Authentication tests (SPEC section 8).

mod common;

use common::*;
use teleop_protocol::*;

/// Signed at `now_units` timestamp units (10 us) after the signing epoch.
fn signed_command(signer: &mut Signer, now_units: i64) -> Vec<u8> {
    encode(&envelope(Message::Command(command())), Some(signer), Time::from_micros(now_units * 10)).unwrap()
}

#[test]
fn a_signed_packet_verifies_with_the_right_key() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = Verifier::new(test_key(), true);
    let decoded = decode(&signed_command(&mut signer, 1_000), Some(&mut verifier)).unwrap();
    assert_eq!(decoded.signature, Some(SignatureInfo { link_id: 1, timestamp: 1_000 }));
}

#[test]
fn the_wrong_key_is_refused() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = Verifier::new(Key::from_bytes([0xAB; 32]), true);
    assert_eq!(
        decode(&signed_command(&mut signer, 1_000), Some(&mut verifier)).unwrap_err(),
        DecodeError::BadSignature
    );
}

#[test]
fn one_flipped_bit_anywhere_is_refused() {
    let mut signer = Signer::new(test_key(), 1);
    let bytes = signed_command(&mut signer, 1_000);
    for byte in 0..bytes.len() {
        for bit in 0..8 {
            let mut altered = bytes.clone();
            altered[byte] ^= 1 << bit;
            let mut verifier = Verifier::new(test_key(), true);
            assert!(
                decode(&altered, Some(&mut verifier)).is_err(),
                "flip of bit {bit} in byte {byte} accepted"
            );
        }
    }
}

#[test]
fn replayed_and_older_packets_are_refused() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = Verifier::new(test_key(), true);
    let older = signed_command(&mut signer, 1_000);
    let newer = signed_command(&mut signer, 2_000);
    decode(&newer, Some(&mut verifier)).unwrap();
    assert_eq!(
        decode(&newer, Some(&mut verifier)).unwrap_err(),
        DecodeError::Replay { link_id: 1, timestamp: 2_000, last: 2_000 }
    );
    assert_eq!(
        decode(&older, Some(&mut verifier)).unwrap_err(),
        DecodeError::Replay { link_id: 1, timestamp: 1_000, last: 2_000 }
    );
    // Another link's stream has its own counter.
    let mut other = Signer::new(test_key(), 2);
    decode(&signed_command(&mut other, 500), Some(&mut verifier)).unwrap();
}

#[test]
fn each_message_kind_is_its_own_replay_stream() {
    // A ping signed before a command may arrive after it (different keys
    // are not ordered): it is still fresh on the ping stream.
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = Verifier::new(test_key(), true);
    let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::ZERO });
    let ping_bytes = encode(&envelope(ping), Some(&mut signer), Time::from_micros(10)).unwrap();
    let cmd_bytes = signed_command(&mut signer, 2);
    decode(&cmd_bytes, Some(&mut verifier)).unwrap();
    decode(&ping_bytes, Some(&mut verifier)).unwrap();
    // But replaying either is refused.
    assert!(matches!(decode(&ping_bytes, Some(&mut verifier)), Err(DecodeError::Replay { .. })));
    assert!(matches!(decode(&cmd_bytes, Some(&mut verifier)), Err(DecodeError::Replay { .. })));
}

#[test]
fn a_forged_packet_does_not_advance_the_replay_counter() {
    let mut signer = Signer::new(test_key(), 1);
    let mut forger = Signer::new(Key::from_bytes([9; 32]), 1);
    let mut verifier = Verifier::new(test_key(), true);
    let forged = signed_command(&mut forger, 1_000_000);
    assert_eq!(decode(&forged, Some(&mut verifier)).unwrap_err(), DecodeError::BadSignature);
    assert_eq!(verifier.last_timestamp(3, 1, MessageKind::Command), None);
    decode(&signed_command(&mut signer, 10), Some(&mut verifier)).unwrap();
}

#[test]
fn timestamps_strictly_increase_even_within_one_microsecond() {
    let mut signer = Signer::new(test_key(), 1);
    let mut verifier = Verifier::new(test_key(), true);
    for _ in 0..5 {
        decode(&signed_command(&mut signer, 42), Some(&mut verifier)).unwrap();
    }
    assert_eq!(verifier.last_timestamp(3, 1, MessageKind::Command), Some(46));
}

#[test]
fn unsigned_packets_are_refused_when_signing_is_required() {
    let bytes = encode(&envelope(Message::Command(command())), None, Time::ZERO).unwrap();
    let mut strict = Verifier::new(test_key(), true);
    assert_eq!(decode(&bytes, Some(&mut strict)).unwrap_err(), DecodeError::Unsigned);
    let mut lenient = Verifier::new(test_key(), false);
    assert!(decode(&bytes, Some(&mut lenient)).unwrap().signature.is_none());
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
