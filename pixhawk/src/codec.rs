//! MAVLink 2 framing over a byte stream, with the `mavlink` crate's common
//! dialect for the payloads. The framer is ours so that the work per call
//! is bounded and malformed input is counted, never fatal: a bad CRC drops
//! one byte and resynchronises, unknown message ids are skipped, the buffer
//! is capped.

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion, Message};

pub use mavlink::dialects::common;

/// MAVLink 2 start-of-frame marker.
const STX_V2: u8 = 0xFD;
/// Header length after the marker is included: STX, len, incompat, compat,
/// seq, sysid, compid, msgid (3).
const HEADER_LEN: usize = 10;
const CHECKSUM_LEN: usize = 2;
const SIGNATURE_LEN: usize = 13;
/// The incompatibility flag of a signed frame.
const INCOMPAT_SIGNED: u8 = 0x01;
/// Bytes kept waiting for a frame; beyond it new bytes are dropped (and counted).
pub const MAX_BUFFERED_BYTES: usize = 1 << 16;

/// Serialises `message` as one MAVLink 2 frame (unsigned) appended to `out`.
pub fn encode_into(out: &mut Vec<u8>, header: MavHeader, message: &MavMessage) {
    // The crate's writer: its output is what pymavlink must read (tested).
    let _ = mavlink::write_v2_msg(out, header, message);
}

/// A MAVLink 2 signing key (mavlink.io "Message signing": SHA-256 over the
/// key and the frame, 48-bit tag, 10 us timestamps since 2015). The key
/// file is the format `teleop keygen` writes (64 hex digits; `#` lines and
/// whitespace ignored). `Debug` never shows the bytes.
#[derive(Clone, PartialEq, Eq)]
pub struct MavSigningKey([u8; 32]);

impl std::fmt::Debug for MavSigningKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MavSigningKey(<redacted>)")
    }
}

/// Why a signing key file was refused.
#[derive(Debug, thiserror::Error)]
pub enum SigningKeyError {
    // The cause is part of the message (not a `source`), so it shows once in every report.
    #[error("cannot read signing key file {path}: {reason}")]
    Read { path: String, reason: std::io::Error },
    #[error("signing key file {path}: {reason}")]
    Format { path: String, reason: teleop_protocol::KeyError },
}

impl MavSigningKey {
    pub fn from_bytes(bytes: [u8; 32]) -> MavSigningKey {
        MavSigningKey(bytes)
    }

    /// Parses a key file's contents (the format and errors of the ground
    /// link's keys: `teleop_protocol::Key`).
    pub fn from_key_file_contents(text: &str) -> Result<MavSigningKey, teleop_protocol::KeyError> {
        Ok(MavSigningKey(*teleop_protocol::Key::from_key_file_contents(text)?.secret_bytes()))
    }

    /// Reads and parses a key file.
    pub fn load(path: &std::path::Path) -> Result<MavSigningKey, SigningKeyError> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|reason| SigningKeyError::Read { path: name.clone(), reason })?;
        MavSigningKey::from_key_file_contents(&text)
            .map_err(|reason| SigningKeyError::Format { path: name, reason })
    }
}

/// Signing state of one end of a link: signs what it sends (with its link
/// id) and refuses received frames that are unsigned, wrongly signed or
/// replayed (older timestamp on the same link/system/component stream).
/// The `mavlink` crate's `SigningData` does the work; it stamps frames with
/// the wall clock, as the MAVLink signing spec requires.
pub struct MavSigning {
    data: mavlink::SigningData,
}

impl std::fmt::Debug for MavSigning {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MavSigning")
    }
}

impl MavSigning {
    pub fn new(key: &MavSigningKey, link_id: u8) -> MavSigning {
        MavSigning {
            data: mavlink::SigningData::from_config(mavlink::SigningConfig::new(key.0, link_id, true, false)),
        }
    }
}

/// Serialises `message` as one signed MAVLink 2 frame appended to `out`.
pub fn encode_signed_into(out: &mut Vec<u8>, header: MavHeader, message: &MavMessage, signing: &MavSigning) {
    let _ = mavlink::write_v2_msg_signed(out, header, message, Some(&signing.data));
}

/// Serialises `message` signed when `signing` is given, else unsigned.
pub fn encode_maybe_signed(
    out: &mut Vec<u8>,
    header: MavHeader,
    message: &MavMessage,
    signing: Option<&MavSigning>,
) {
    match signing {
        Some(s) => encode_signed_into(out, header, message, s),
        None => encode_into(out, header, message),
    }
}

/// Counters of what the framer saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FramerStats {
    /// Frames with a good CRC decoded into a known message.
    pub messages: u64,
    /// Frames whose CRC did not match (or whose payload did not parse).
    pub bad_frames: u64,
    /// Frames with a good shape but a message id outside the dialect.
    pub unknown_messages: u64,
    /// Bytes skipped while looking for a frame start.
    pub skipped_bytes: u64,
    /// Bytes refused because the buffer was full.
    pub dropped_bytes: u64,
    /// Good frames refused for carrying no signature (signing required).
    pub unsigned_refused: u64,
    /// Good frames refused for a wrong or replayed signature.
    pub bad_signatures: u64,
}

/// Incremental MAVLink 2 frame decoder.
#[derive(Debug, Default)]
pub struct Framer {
    buf: Vec<u8>,
    start: usize,
    stats: FramerStats,
    /// When set, only frames signed with its key are accepted.
    signing: Option<MavSigning>,
}

impl Framer {
    pub fn new() -> Framer {
        Framer::default()
    }

    pub fn stats(&self) -> FramerStats {
        self.stats
    }

    /// Requires every accepted frame to be signed with `signing`'s key (`None`: accept all).
    pub fn set_signing(&mut self, signing: Option<MavSigning>) {
        self.signing = signing;
    }

    /// Bytes waiting to be framed.
    pub fn buffered(&self) -> usize {
        self.buf.len() - self.start
    }

    /// Drops the buffered bytes (a partial frame included); counters and signing stay.
    pub fn clear(&mut self) {
        self.buf.clear();
        self.start = 0;
    }

    /// Appends received bytes (as many as fit under [`MAX_BUFFERED_BYTES`]).
    pub fn push(&mut self, bytes: &[u8]) {
        if self.start > 0 && self.start >= self.buf.len() / 2 {
            self.buf.drain(..self.start);
            self.start = 0;
        }
        let room = MAX_BUFFERED_BYTES.saturating_sub(self.buffered());
        let n = bytes.len().min(room);
        self.buf.extend_from_slice(&bytes[..n]);
        self.stats.dropped_bytes += (bytes.len() - n) as u64;
    }

    /// The next decoded message, or `None` when no complete frame is
    /// buffered. Each call scans at most the buffered bytes once.
    pub fn next_message(&mut self) -> Option<(MavHeader, MavMessage)> {
        loop {
            let data = &self.buf[self.start..];
            let Some(pos) = data.iter().position(|&b| b == STX_V2) else {
                self.stats.skipped_bytes += data.len() as u64;
                self.start = self.buf.len();
                return None;
            };
            self.stats.skipped_bytes += pos as u64;
            self.start += pos;
            let data = &self.buf[self.start..];
            if data.len() < HEADER_LEN {
                return None;
            }
            let payload_len = data[1] as usize;
            let signed = data[2] & INCOMPAT_SIGNED != 0;
            let total = HEADER_LEN + payload_len + CHECKSUM_LEN + if signed { SIGNATURE_LEN } else { 0 };
            if data.len() < total {
                return None;
            }
            let msg_id = u32::from_le_bytes([data[7], data[8], data[9], 0]);
            let crc_at = HEADER_LEN + payload_len;
            let crc = u16::from_le_bytes([data[crc_at], data[crc_at + 1]]);
            let header = MavHeader { system_id: data[5] as u32, component_id: data[6], sequence: data[4] };
            if MavMessage::default_message_from_id(msg_id).is_none() {
                // Outside the dialect: its CRC cannot be checked (no CRC_EXTRA);
                // skip the marker only, so a false frame start does not eat a real frame.
                self.stats.unknown_messages += 1;
                self.start += 1;
                continue;
            }
            let expected = mavlink::calculate_crc(&data[1..crc_at], MavMessage::extra_crc(msg_id));
            if expected != crc {
                self.stats.bad_frames += 1;
                self.start += 1;
                continue;
            }
            if let Some(signing) = &self.signing {
                if !signed {
                    self.stats.unsigned_refused += 1;
                    self.start += total;
                    continue;
                }
                let mut raw = [0u8; mavlink::consts::MAX_FRAME_SIZE];
                raw[..total].copy_from_slice(&data[..total]);
                if !signing.data.verify_signature(&mavlink::MAVLinkV2MessageRaw::from_bytes_unparsed(raw)) {
                    self.stats.bad_signatures += 1;
                    self.start += total;
                    continue;
                }
            }
            let data = &self.buf[self.start..];
            let payload = &data[HEADER_LEN..crc_at];
            match MavMessage::parse(MavlinkVersion::V2, msg_id, payload) {
                Ok(message) => {
                    self.start += total;
                    self.stats.messages += 1;
                    return Some((header, message));
                }
                Err(_) => {
                    self.stats.bad_frames += 1;
                    self.start += total;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 6 << 16,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
        })
    }

    #[test]
    fn frames_round_trip_split_anywhere_and_garbage_is_skipped() {
        let header = MavHeader { system_id: 1, component_id: 1, sequence: 7 };
        let mut bytes = vec![0x00, 0xFD, 0x01, 0x55];
        encode_into(&mut bytes, header, &heartbeat());
        let att = MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
            time_boot_ms: 5,
            q1: 1.0,
            rollspeed: 0.25,
            ..Default::default()
        });
        encode_into(&mut bytes, header, &att);
        for split in 0..bytes.len() {
            let mut f = Framer::new();
            let mut got = Vec::new();
            f.push(&bytes[..split]);
            while let Some(m) = f.next_message() {
                got.push(m);
            }
            f.push(&bytes[split..]);
            while let Some(m) = f.next_message() {
                got.push(m);
            }
            assert_eq!(got.len(), 2, "split at {split}");
            assert_eq!(got[0].1, heartbeat());
            assert_eq!(got[0].0.sequence, 7);
            assert_eq!(got[1].1, att);
        }
    }

    #[test]
    fn a_corrupted_frame_is_counted_and_the_next_one_still_decodes() {
        let header = MavHeader { system_id: 1, component_id: 1, sequence: 0 };
        let mut bad = Vec::new();
        encode_into(&mut bad, header, &heartbeat());
        let last = bad.len() - 1;
        bad[last] ^= 0xFF;
        let mut f = Framer::new();
        f.push(&bad);
        encode_into(&mut bad, header, &heartbeat());
        f.push(&bad[last + 1..]);
        assert_eq!(f.next_message().map(|m| m.1), Some(heartbeat()));
        assert_eq!(f.next_message(), None);
        assert_eq!(f.stats().bad_frames, 1);
    }
}
