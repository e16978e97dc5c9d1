//! Packet authentication in the manner of MAVLink 2 signing (SPEC section 8):
//! a 32-byte shared key, a tag over header + payload + link id + a strictly
//! increasing 48-bit timestamp, replays and stale timestamps refused.
//!
//! As in MAVLink, the timestamp counts 10-microsecond units of the sender's
//! wall clock since 2015-01-01 00:00 UTC ([`SIGNING_EPOCH_UNIX_S`]), so a
//! restarted sender continues above its old timestamps (48 bits last 89
//! years). Difference from MAVLink, on purpose: the tag is HMAC-SHA256 (not a
//! bare SHA-256 over key-prefixed data) truncated to 16 bytes (MAVLink keeps 6).

use crate::messages::{MessageKind, VehicleId};
use crate::time::Time;
use hmac::{Hmac, Mac};
use sha2::Sha256;
use std::collections::HashMap;

/// Bytes of the truncated HMAC-SHA256 tag.
pub const TAG_LEN: usize = 16;
/// Bytes the signature adds to a packet: link id, 48-bit timestamp, tag.
pub const SIGNATURE_LEN: usize = 1 + 6 + TAG_LEN;
/// The signing epoch, 2015-01-01 00:00:00 UTC, in Unix seconds (MAVLink's).
pub const SIGNING_EPOCH_UNIX_S: u64 = 1_420_070_400;
/// Nanoseconds per timestamp unit (10 us, as in MAVLink).
pub const TIMESTAMP_UNIT_NS: i64 = 10_000;
/// Largest 48-bit timestamp.
pub const TIMESTAMP_MAX: u64 = (1 << 48) - 1;

type HmacSha256 = Hmac<Sha256>;

/// A 32-byte shared secret. Its `Debug` never shows the bytes, so it cannot
/// end up in a log.
#[derive(Clone, PartialEq, Eq)]
pub struct Key([u8; 32]);

impl std::fmt::Debug for Key {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Key(<redacted>)")
    }
}

/// Why a key file's contents were refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum KeyError {
    #[error("a key file holds 64 hexadecimal digits (32 bytes); found {0} non-space characters")]
    WrongLength(usize),
    #[error("a key file holds hexadecimal digits only; found {0:?}")]
    NotHex(char),
}

impl Key {
    pub fn from_bytes(bytes: [u8; 32]) -> Key {
        Key(bytes)
    }

    /// The secret itself, for another signing scheme keyed from the same
    /// file (MAVLink 2 signing on the autopilot link). Never log it.
    pub fn secret_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// Parses a key file's contents: 64 hex digits; whitespace and lines
    /// starting with `#` are ignored.
    pub fn from_key_file_contents(text: &str) -> Result<Key, KeyError> {
        let digits: Vec<char> = text
            .lines()
            .filter(|line| !line.trim_start().starts_with('#'))
            .flat_map(|line| line.chars())
            .filter(|c| !c.is_whitespace())
            .collect();
        if let Some(bad) = digits.iter().find(|c| !c.is_ascii_hexdigit()) {
            return Err(KeyError::NotHex(*bad));
        }
        if digits.len() != 64 {
            return Err(KeyError::WrongLength(digits.len()));
        }
        let mut bytes = [0u8; 32];
        for (i, pair) in digits.chunks(2).enumerate() {
            let hi = pair[0].to_digit(16).unwrap_or(0) as u8;
            let lo = pair[1].to_digit(16).unwrap_or(0) as u8;
            bytes[i] = (hi << 4) | lo;
        }
        Ok(Key(bytes))
    }

    /// The contents of a key file for this key (what `teleop keygen` writes).
    pub fn to_key_file_contents(&self) -> String {
        let hex: String = self.0.iter().map(|b| format!("{b:02x}")).collect();
        format!("# teleop shared key: keep this file private (chmod 600)\n{hex}\n")
    }

    /// The tag over `signed_bytes` (header + payload + link id + timestamp).
    pub(crate) fn tag(&self, signed_bytes: &[u8]) -> [u8; TAG_LEN] {
        let mut mac = HmacSha256::new_from_slice(&self.0).expect("HMAC takes keys of any length");
        mac.update(signed_bytes);
        let full = mac.finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        tag.copy_from_slice(&full[..TAG_LEN]);
        tag
    }

    /// Constant-time check of `tag` over `signed_bytes`.
    pub(crate) fn verify_tag(&self, signed_bytes: &[u8], tag: &[u8]) -> bool {
        let mut mac = HmacSha256::new_from_slice(&self.0).expect("HMAC takes keys of any length");
        mac.update(signed_bytes);
        mac.verify_truncated_left(tag).is_ok()
    }
}

/// Signs one outgoing stream: a link id and a strictly increasing timestamp.
#[derive(Debug, Clone)]
pub struct Signer {
    key: Key,
    link_id: u8,
    last_timestamp: Option<u64>,
}

impl Signer {
    pub fn new(key: Key, link_id: u8) -> Signer {
        Signer { key, link_id, last_timestamp: None }
    }

    pub fn link_id(&self) -> u8 {
        self.link_id
    }

    pub(crate) fn key(&self) -> &Key {
        &self.key
    }

    /// The timestamp for a packet sent at `now` (the sender's wall clock
    /// since the signing epoch), bumped past the previous one so it strictly
    /// increases even when two packets share a unit or the clock steps back.
    pub(crate) fn next_timestamp(&mut self, now: Time) -> u64 {
        let from_clock = (now.as_nanos().max(0) / TIMESTAMP_UNIT_NS) as u64 & TIMESTAMP_MAX;
        let next = match self.last_timestamp {
            Some(last) if from_clock <= last => (last + 1).min(TIMESTAMP_MAX),
            _ => from_clock,
        };
        self.last_timestamp = Some(next);
        next
    }
}

/// Checks incoming packets: the tag, and that each (vehicle, link, kind)
/// stream's timestamps strictly increase. Kinds are streams of their own
/// because packets of different kinds travel on different keys, which the
/// transport does not order among themselves (a ping may be overtaken by a
/// command signed after it); within a kind an older timestamp is a replay.
/// The kind is in the signed header, so a packet cannot change stream.
#[derive(Debug, Clone)]
pub struct Verifier {
    key: Key,
    require_signed: bool,
    last_timestamp: HashMap<(VehicleId, u8, MessageKind), u64>,
}

impl Verifier {
    /// `require_signed = false` still checks the packets that are signed.
    pub fn new(key: Key, require_signed: bool) -> Verifier {
        Verifier { key, require_signed, last_timestamp: HashMap::new() }
    }

    pub fn require_signed(&self) -> bool {
        self.require_signed
    }

    pub(crate) fn key(&self) -> &Key {
        &self.key
    }

    /// The newest timestamp accepted on a stream, if any.
    pub fn last_timestamp(&self, vehicle_id: VehicleId, link_id: u8, kind: MessageKind) -> Option<u64> {
        self.last_timestamp.get(&(vehicle_id, link_id, kind)).copied()
    }

    /// Accepts `timestamp` on the stream if it is newer than the last one;
    /// otherwise returns the last one (a replay or a stale packet).
    pub(crate) fn accept_timestamp(
        &mut self,
        vehicle_id: VehicleId,
        link_id: u8,
        kind: MessageKind,
        timestamp: u64,
    ) -> Result<(), u64> {
        match self.last_timestamp.get(&(vehicle_id, link_id, kind)) {
            Some(&last) if timestamp <= last => Err(last),
            _ => {
                self.last_timestamp.insert((vehicle_id, link_id, kind), timestamp);
                Ok(())
            }
        }
    }
}
