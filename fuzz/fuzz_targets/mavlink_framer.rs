//! The MAVLink 2 framer the Pixhawk backend and the PX4 emulator read
//! through, with and without signing required: bytes in any split, any
//! content, never a panic, and never more buffered than its bound.
#![no_main]

use libfuzzer_sys::fuzz_target;
use teleop_pixhawk::codec::{Framer, MavSigning, MavSigningKey};

fuzz_target!(|data: &[u8]| {
    // The first byte picks the split size and whether signing is required.
    let Some((&control, bytes)) = data.split_first() else { return };
    let chunk = usize::from(control & 0x3f) + 1;
    let mut framer = Framer::new();
    if control & 0x80 != 0 {
        framer.set_signing(Some(MavSigning::new(&MavSigningKey::from_bytes([3; 32]), 1)));
    }
    for piece in bytes.chunks(chunk) {
        framer.push(piece);
        while framer.next_message().is_some() {}
        assert!(framer.buffered() <= teleop_pixhawk::codec::MAX_BUFFERED_BYTES);
    }
});
