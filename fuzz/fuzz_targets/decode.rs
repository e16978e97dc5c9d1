//! The wire decoder, unverified and with verification (a fleet key, a
//! clock, replay windows): any bytes give a value or an error, never a
//! panic, and what decodes re-encodes to a packet that decodes the same.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teleop_protocol::{decode, encode, Key, Time, Verifier};

fuzz_target!(|data: &[u8]| {
    if let Ok(decoded) = decode(data, None) {
        if let Ok(bytes) = encode(&decoded.envelope, None, Time::ZERO) {
            let again = decode(&bytes, None).expect("a re-encoded packet decodes");
            assert_eq!(again.envelope, decoded.envelope);
        }
    }
    let mut verifier = Verifier::new(Key::from_bytes([7; 32]), true).with_now(Time::from_secs_f64(1.0e6));
    let _ = decode(data, Some(&mut verifier));
    // The same verifier twice: its replay state must hold up too.
    let _ = decode(data, Some(&mut verifier));
});
