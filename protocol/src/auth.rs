//! Packet authentication in the manner of MAVLink 2 signing (SPEC section 8):
//! a 32-byte shared key, a tag over header + payload + link id + a 48-bit
//! timestamp that strictly increases per sender stream, and replay
//! protection that survives reordering.
//!
//! As in MAVLink, the timestamp counts 10-microsecond units of the sender's
//! wall clock since 2015-01-01 00:00 UTC ([`SIGNING_EPOCH_UNIX_S`]), so a
//! restarted sender continues above its old timestamps (48 bits last 89
//! years). Differences from MAVLink, on purpose: the tag is HMAC-SHA256 (not
//! a bare SHA-256 over key-prefixed data) truncated to 16 bytes (MAVLink
//! keeps 6); and the receiver does not demand increasing timestamps but keeps
//! a sliding anti-replay window per stream (IPsec ESP, RFC 4303 section
//! 3.4.3; DTLS, RFC 6347 section 4.1.2.6), because packets of one stream may
//! be reordered by the network and a reordered packet is not a replay.

use crate::codec::DecodeError;
use crate::messages::{MessageKind, VehicleId};
use crate::time::Time;
use crate::window::{TimestampWindow, WindowVerdict};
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
/// A new stream's first timestamp must be within this of the receiver's
/// clock, either side (MAVLink's rule): without it, a packet recorded long
/// ago could open a stream the receiver has forgotten, or never saw.
pub const FIRST_PACKET_MAX_SKEW: Time = Time::from_millis(60_000);
/// No timestamp may be further than this ahead of the receiver's clock,
/// first packet or not: one far-future packet (a sender with a wrong clock)
/// would move the window past every honest packet that follows.
pub const MAX_AHEAD_OF_RECEIVER: Time = Time::from_millis(60_000);

/// `t` (a clock since the signing epoch) in timestamp units; before the
/// epoch reads as zero, past 48 bits saturates.
fn timestamp_units(t: Time) -> u64 {
    ((t.as_nanos().max(0) / TIMESTAMP_UNIT_NS) as u64).min(TIMESTAMP_MAX)
}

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
        let from_clock = timestamp_units(now);
        let next = match self.last_timestamp {
            Some(last) if from_clock <= last => (last + 1).min(TIMESTAMP_MAX),
            _ => from_clock,
        };
        self.last_timestamp = Some(next);
        next
    }
}

/// Why the replay rules refused a signed packet whose tag was valid.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ReplayReason {
    #[error("already accepted once on this stream (a duplicate or a replay)")]
    Duplicate,
    #[error(
        "older than the anti-replay window below the newest accepted, {highest_timestamp} \
         (too old to tell from a replay)"
    )]
    BelowWindow { highest_timestamp: u64 },
    #[error(
        "more than {} s ahead of the receiver's clock ({receiver_timestamp})",
        MAX_AHEAD_OF_RECEIVER.as_secs_f64()
    )]
    FromTheFuture { receiver_timestamp: u64 },
    #[error(
        "first packet of a new stream, more than {} s from the receiver's clock ({receiver_timestamp})",
        FIRST_PACKET_MAX_SKEW.as_secs_f64()
    )]
    FirstPacketTooFar { receiver_timestamp: u64 },
}

/// Checks incoming packets: the tag, then the replay rules of each
/// (vehicle, link, kind) stream's anti-replay window ([`TimestampWindow`]:
/// about 1.31 s of reordering, 16 KiB per stream, kept for the verifier's
/// life). Kinds are streams of their own because packets of different kinds
/// travel on different keys, which the transport does not order among
/// themselves; within a kind the window absorbs reordering. The kind is in
/// the signed header, so a packet cannot change stream.
///
/// The time checks need the receiver's clock: wall time since the signing
/// epoch, the clock a [`Signer`] is given. The protocol crate reads no
/// clock, so the caller passes it with [`Verifier::set_now`] before
/// decoding (at each receipt: a stale value shifts both bounds). Until then
/// every signed packet is refused ([`DecodeError::NoReceiverClock`]), so a
/// forgotten clock fails closed.
#[derive(Debug, Clone)]
pub struct Verifier {
    key: Key,
    require_signed: bool,
    now: Option<Time>,
    /// Boxed: the windows are large, and a growing map moves its values.
    streams: HashMap<(VehicleId, u8, MessageKind), Box<TimestampWindow>>,
}

impl Verifier {
    /// `require_signed = false` still checks the packets that are signed.
    /// The receiver's clock starts unset: see [`Verifier::set_now`].
    pub fn new(key: Key, require_signed: bool) -> Verifier {
        Verifier { key, require_signed, now: None, streams: HashMap::new() }
    }

    /// The receiver's clock (wall time since the signing epoch) for the
    /// packets decoded from now on, until the next call.
    pub fn set_now(&mut self, now: Time) {
        self.now = Some(now);
    }

    /// [`Verifier::set_now`] in a builder, for a verifier made just to decode.
    pub fn with_now(mut self, now: Time) -> Verifier {
        self.set_now(now);
        self
    }

    /// The receiver's clock last set, if any.
    pub fn now(&self) -> Option<Time> {
        self.now
    }

    pub fn require_signed(&self) -> bool {
        self.require_signed
    }

    pub(crate) fn key(&self) -> &Key {
        &self.key
    }

    /// The newest timestamp accepted on a stream, if the stream exists.
    pub fn highest_timestamp(&self, vehicle_id: VehicleId, link_id: u8, kind: MessageKind) -> Option<u64> {
        self.streams.get(&(vehicle_id, link_id, kind)).and_then(|w| w.highest())
    }

    /// Applies the replay rules to a packet whose tag is valid (never call
    /// it before the tag check: only an authentic packet may move a window
    /// or open a stream). Accepted timestamps are recorded; refused ones
    /// change nothing.
    pub(crate) fn accept_timestamp(
        &mut self,
        vehicle_id: VehicleId,
        link_id: u8,
        kind: MessageKind,
        timestamp: u64,
    ) -> Result<WindowVerdict, DecodeError> {
        let now = self.now.ok_or(DecodeError::NoReceiverClock)?;
        let receiver_timestamp = timestamp_units(now);
        let refuse = |reason| DecodeError::Replay { link_id, timestamp, reason };
        if timestamp > receiver_timestamp.saturating_add(timestamp_units(MAX_AHEAD_OF_RECEIVER)) {
            return Err(refuse(ReplayReason::FromTheFuture { receiver_timestamp }));
        }
        let stream = (vehicle_id, link_id, kind);
        let Some(window) = self.streams.get_mut(&stream) else {
            if timestamp.abs_diff(receiver_timestamp) > timestamp_units(FIRST_PACKET_MAX_SKEW) {
                return Err(refuse(ReplayReason::FirstPacketTooFar { receiver_timestamp }));
            }
            let mut window = Box::new(TimestampWindow::new());
            let verdict = window.check(timestamp);
            self.streams.insert(stream, window);
            return Ok(verdict);
        };
        match window.check(timestamp) {
            WindowVerdict::Duplicate => Err(refuse(ReplayReason::Duplicate)),
            WindowVerdict::TooOld => Err(refuse(ReplayReason::BelowWindow {
                highest_timestamp: window.highest().unwrap_or(timestamp),
            })),
            accepted => Ok(accepted),
        }
    }
}
