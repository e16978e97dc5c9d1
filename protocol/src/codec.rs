//! The one encode/decode entry point (SPEC section 8).
//!
//! Layout, little-endian:
//!
//! ```text
//! offset size
//! 0      1    format version (FORMAT_VERSION)
//! 1      1    message kind (MessageKind)
//! 2      1    flags (bit 0: signed; other bits must be zero)
//! 3      4    vehicle id (u32)
//! 7      2    payload length n (u16, at most MAX_PAYLOAD_LEN)
//! 9      n    payload: the message body, bincode 2 (its own derive), fixed-width
//!             little-endian integers
//! 9+n    23   if signed: link id (u8), timestamp (u48, 10 us units since
//!             the signing epoch), tag (16 bytes of HMAC-SHA256 over bytes
//!             0..9+n+7)
//! ```
//!
//! Decoding is strict: the whole slice, known version, kind and flags, the
//! declared payload length exactly, a payload bincode reads to its last byte,
//! finite floats, and (with a [`Verifier`]) a valid tag and a timestamp its
//! stream's anti-replay window accepts.
//! Every failure is a typed [`DecodeError`]; nothing here panics on input.

use crate::auth::{ReplayReason, Signer, Verifier, SIGNATURE_LEN, TAG_LEN};
use crate::messages::{Message, MessageKind, VehicleId};
use crate::time::Time;
use bincode::{Decode, Encode};

/// The format this code writes and the only one it reads. Version 2: state
/// packets carry applied-command feedback (acting since, last arrival).
/// Version 3: arming and the control lease (commands carry the ground's
/// identity, Arm and Takeover modes; states the lease holder; setpoints a
/// pilot request), and keys bound to vehicles and roles. Version 4: each
/// command repeats 12 earlier ones (was 4); ground records carry the
/// playout cap and the measured delay percentiles.
pub const FORMAT_VERSION: u8 = 5;
/// Bytes before the payload.
pub const HEADER_LEN: usize = 9;
/// Largest payload accepted (a command, the largest message, is 644 bytes).
pub const MAX_PAYLOAD_LEN: usize = 1024;
/// Largest packet: header, payload, signature.
pub const MAX_PACKET_LEN: usize = HEADER_LEN + MAX_PAYLOAD_LEN + SIGNATURE_LEN;

const FLAG_SIGNED: u8 = 1;

type Config = bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Fixint,
    bincode::config::Limit<MAX_PAYLOAD_LEN>,
>;

fn config() -> Config {
    bincode::config::standard().with_little_endian().with_fixed_int_encoding().with_limit::<MAX_PAYLOAD_LEN>()
}

/// A message addressed to or from one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    pub vehicle_id: VehicleId,
    pub message: Message,
}

/// The signature fields of a decoded, verified packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SignatureInfo {
    pub link_id: u8,
    pub timestamp: u64,
}

/// A decoded packet.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decoded {
    pub envelope: Envelope,
    /// `Some` when the packet was signed and its tag checked.
    pub signature: Option<SignatureInfo>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EncodeError {
    #[error("field {field} is not finite; refusing to send it")]
    NonFinite { field: &'static str },
    #[error("payload of {len} bytes exceeds the {max}-byte limit")]
    PayloadTooLong { len: usize, max: usize },
    #[error("payload encoding failed: {0}")]
    Payload(String),
    #[error(
        "no key to sign for vehicle {vehicle_id} on link {link_id} (a vehicle's key signs for that \
         vehicle only; link ids say the role: link_id % 4 = 1 ground, 2 vehicle, 3 pilot)"
    )]
    NoKey { vehicle_id: VehicleId, link_id: u8 },
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("packet truncated: {needed} bytes needed, {got} present")]
    Truncated { needed: usize, got: usize },
    #[error("{extra} trailing bytes after the packet")]
    TrailingBytes { extra: usize },
    #[error("format version {0} is not supported (this build reads {FORMAT_VERSION})")]
    UnsupportedVersion(u8),
    #[error("unknown message kind {0}")]
    UnknownKind(u8),
    #[error("unknown flag bits {0:#04x}")]
    UnknownFlags(u8),
    #[error("declared payload length {len} exceeds the {max}-byte limit")]
    PayloadTooLong { len: usize, max: usize },
    #[error("payload does not decode as {kind:?}: {reason}")]
    Payload { kind: MessageKind, reason: String },
    #[error("payload of {kind:?} has {extra} bytes its message does not use")]
    PayloadTrailing { kind: MessageKind, extra: usize },
    #[error("field {field} is not finite")]
    NonFinite { field: &'static str },
    #[error("packet is not signed, and signing is required")]
    Unsigned,
    #[error("signature tag does not match (wrong key or altered packet)")]
    BadSignature,
    #[error("signed packet, but the verifier was given no receiver clock (Verifier::set_now)")]
    NoReceiverClock,
    #[error("{kind:?} signed on link {link_id}, whose role does not send it")]
    WrongRole { link_id: u8, kind: MessageKind },
    #[error("no key for vehicle {0} (this node holds another vehicle's key)")]
    NoKeyForVehicle(VehicleId),
    #[error("timestamp {timestamp} on link {link_id} refused: {reason}")]
    Replay { link_id: u8, timestamp: u64, reason: ReplayReason },
}

/// Encodes `envelope`, signed when `signer` is given (`now` feeds the
/// signature timestamp; it is ignored otherwise).
pub fn encode(envelope: &Envelope, signer: Option<&mut Signer>, now: Time) -> Result<Vec<u8>, EncodeError> {
    let mut out = Vec::with_capacity(128);
    encode_into(&mut out, envelope, signer, now)?;
    Ok(out)
}

/// [`encode`] into a caller's buffer (cleared first), so a loop can reuse it.
pub fn encode_into(
    out: &mut Vec<u8>,
    envelope: &Envelope,
    signer: Option<&mut Signer>,
    now: Time,
) -> Result<(), EncodeError> {
    if let Some(field) = envelope.message.first_non_finite_field() {
        return Err(EncodeError::NonFinite { field });
    }
    out.clear();
    let flags = if signer.is_some() { FLAG_SIGNED } else { 0 };
    out.push(FORMAT_VERSION);
    out.push(envelope.message.kind() as u8);
    out.push(flags);
    out.extend_from_slice(&envelope.vehicle_id.to_le_bytes());
    out.extend_from_slice(&[0, 0]);
    match &envelope.message {
        Message::Info(m) => write_payload(out, m)?,
        Message::State(m) => write_payload(out, m)?,
        Message::Command(m) => write_payload(out, m)?,
        Message::Ping(m) => write_payload(out, m)?,
        Message::Pong(m) => write_payload(out, m)?,
        Message::LinkStats(m) => write_payload(out, m)?,
        Message::Setpoint(m) => write_payload(out, m)?,
        Message::Truth(m) => write_payload(out, m)?,
        Message::GroundRecord(m) => write_payload(out, m)?,
    }
    let payload_len = out.len() - HEADER_LEN;
    if payload_len > MAX_PAYLOAD_LEN {
        return Err(EncodeError::PayloadTooLong { len: payload_len, max: MAX_PAYLOAD_LEN });
    }
    out[7..9].copy_from_slice(&(payload_len as u16).to_le_bytes());
    if let Some(signer) = signer {
        let link_id = signer.link_id();
        if signer.key_for(envelope.vehicle_id).is_none() {
            out.clear();
            return Err(EncodeError::NoKey { vehicle_id: envelope.vehicle_id, link_id });
        }
        let timestamp = signer.next_timestamp(now);
        out.push(link_id);
        out.extend_from_slice(&timestamp.to_le_bytes()[..6]);
        let tag = signer.key_for(envelope.vehicle_id).map(|k| k.tag(out)).unwrap_or_default();
        out.extend_from_slice(&tag);
    }
    Ok(())
}

fn write_payload<T: Encode>(out: &mut Vec<u8>, message: &T) -> Result<(), EncodeError> {
    bincode::encode_into_std_write(message, out, config())
        .map(|_| ())
        .map_err(|e| EncodeError::Payload(e.to_string()))
}

/// Decodes one packet, the whole slice. With a `verifier`, a signed packet's
/// tag is checked, then its timestamp against the receiver's clock (set with
/// [`Verifier::set_now`]) and its stream's anti-replay window (recorded only
/// once the tag is valid, so a forged packet never moves the window), and an
/// unsigned one is refused if the verifier requires signing. Without one,
/// signatures are parsed but not checked.
pub fn decode(bytes: &[u8], verifier: Option<&mut Verifier>) -> Result<Decoded, DecodeError> {
    if bytes.len() < HEADER_LEN {
        return Err(DecodeError::Truncated { needed: HEADER_LEN, got: bytes.len() });
    }
    let version = bytes[0];
    if version != FORMAT_VERSION {
        return Err(DecodeError::UnsupportedVersion(version));
    }
    let kind = MessageKind::from_byte(bytes[1]).ok_or(DecodeError::UnknownKind(bytes[1]))?;
    let flags = bytes[2];
    if flags & !FLAG_SIGNED != 0 {
        return Err(DecodeError::UnknownFlags(flags & !FLAG_SIGNED));
    }
    let signed = flags & FLAG_SIGNED != 0;
    let vehicle_id = VehicleId::from_le_bytes([bytes[3], bytes[4], bytes[5], bytes[6]]);
    let payload_len = u16::from_le_bytes([bytes[7], bytes[8]]) as usize;
    if payload_len > MAX_PAYLOAD_LEN {
        return Err(DecodeError::PayloadTooLong { len: payload_len, max: MAX_PAYLOAD_LEN });
    }
    let total = HEADER_LEN + payload_len + if signed { SIGNATURE_LEN } else { 0 };
    if bytes.len() < total {
        return Err(DecodeError::Truncated { needed: total, got: bytes.len() });
    }
    if bytes.len() > total {
        return Err(DecodeError::TrailingBytes { extra: bytes.len() - total });
    }
    let payload = &bytes[HEADER_LEN..HEADER_LEN + payload_len];
    let message = match kind {
        MessageKind::Info => Message::Info(read_payload(kind, payload)?),
        MessageKind::State => Message::State(read_payload(kind, payload)?),
        MessageKind::Command => Message::Command(read_payload(kind, payload)?),
        MessageKind::Ping => Message::Ping(read_payload(kind, payload)?),
        MessageKind::Pong => Message::Pong(read_payload(kind, payload)?),
        MessageKind::LinkStats => Message::LinkStats(read_payload(kind, payload)?),
        MessageKind::Setpoint => Message::Setpoint(read_payload(kind, payload)?),
        MessageKind::Truth => Message::Truth(read_payload(kind, payload)?),
        MessageKind::GroundRecord => Message::GroundRecord(read_payload(kind, payload)?),
    };
    if let Some(field) = message.first_non_finite_field() {
        return Err(DecodeError::NonFinite { field });
    }
    let signature = if signed {
        let sig = &bytes[HEADER_LEN + payload_len..];
        let link_id = sig[0];
        let mut ts = [0u8; 8];
        ts[..6].copy_from_slice(&sig[1..7]);
        let timestamp = u64::from_le_bytes(ts);
        if let Some(verifier) = verifier {
            let signed_len = bytes.len() - TAG_LEN;
            verifier.check_tag(vehicle_id, kind, link_id, &bytes[..signed_len], &bytes[signed_len..])?;
            verifier.accept_timestamp(vehicle_id, link_id, kind, timestamp)?;
        }
        Some(SignatureInfo { link_id, timestamp })
    } else {
        if verifier.is_some_and(|v| v.require_signed()) {
            return Err(DecodeError::Unsigned);
        }
        None
    };
    Ok(Decoded { envelope: Envelope { vehicle_id, message }, signature })
}

fn read_payload<T: Decode<()>>(kind: MessageKind, payload: &[u8]) -> Result<T, DecodeError> {
    let (message, used): (T, usize) = bincode::decode_from_slice(payload, config())
        .map_err(|e| DecodeError::Payload { kind, reason: e.to_string() })?;
    if used != payload.len() {
        return Err(DecodeError::PayloadTrailing { kind, extra: payload.len() - used });
    }
    Ok(message)
}
