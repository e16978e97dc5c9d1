//! Packet authentication in the manner of MAVLink 2 signing (SPEC section 8):
//! a 32-byte shared key, a tag over header + payload + link id + a 48-bit
//! timestamp that strictly increases per sender stream, and replay
//! protection that survives reordering.
//!
//! Keys are bound to vehicles and roles (issue 13): the fleet's master key
//! (`teleop keygen`) never signs a packet itself. Each vehicle has its own
//! key, HKDF-SHA256 (RFC 5869) of the master key with the vehicle id, and
//! each packet about vehicle `n` is signed with the key of `n` and of the
//! role that sends its kind ([`Role::signer_of`]): ground (commands, pings),
//! vehicle (state, info, pongs) or pilot (setpoints). The link id says the
//! role too ([`Role::of_link_id`]) and must agree. So a vehicle given only
//! its own key ([`KeyRing::Vehicle`]) can neither sign nor read anything
//! about another vehicle, and a packet signed in one role is refused in
//! another.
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
use hkdf::Hkdf;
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

/// Most role keys a [`Verifier`] keeps derived (more are derived per packet).
const MAX_CACHED_KEYS: usize = 4096;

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
    #[error("a vehicle key file's `vehicle N` line needs a decimal vehicle id; found {0:?}")]
    BadVehicleLine(String),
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
}

/// A [`Key`] made ready to sign: HMAC's inner and outer pad blocks already
/// hashed, so a tag hashes only the packet and the inner digest; each tag
/// starts from a copy of this state. What the signer and the verifier keep
/// per vehicle (two SHA-256 blocks fewer per packet: `benches/codec.rs`).
#[derive(Clone)]
pub(crate) struct MacKey(HmacSha256);

impl From<&Key> for MacKey {
    fn from(key: &Key) -> MacKey {
        MacKey(HmacSha256::new_from_slice(&key.0).expect("HMAC takes keys of any length"))
    }
}

impl std::fmt::Debug for MacKey {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("MacKey(..)")
    }
}

impl MacKey {
    /// The tag over `signed_bytes` (header + payload + link id + timestamp).
    /// Not inlined: inlined, SHA-256 slowed the unsigned encoding around it
    /// by half (the codec bench).
    #[inline(never)]
    pub(crate) fn tag(&self, signed_bytes: &[u8]) -> [u8; TAG_LEN] {
        let mut mac = self.0.clone();
        mac.update(signed_bytes);
        let full = mac.finalize().into_bytes();
        let mut tag = [0u8; TAG_LEN];
        tag.copy_from_slice(&full[..TAG_LEN]);
        tag
    }

    /// Constant-time check of `tag` over `signed_bytes`.
    pub(crate) fn verify_tag(&self, signed_bytes: &[u8], tag: &[u8]) -> bool {
        let mut mac = self.0.clone();
        mac.update(signed_bytes);
        mac.verify_truncated_left(tag).is_ok()
    }
}

/// Who sends a packet. Each role signs with its own key per vehicle, and
/// its link ids are its own: `link_id % 4` is 1 for a ground, 2 for a
/// vehicle, 3 for a pilot (so ids 1, 2, 3 are the first of each; a second
/// ground signs as 5, and so on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    Ground,
    Vehicle,
    Pilot,
}

impl Role {
    /// The role a link id belongs to (`None`: `link_id % 4 == 0`, no role).
    pub fn of_link_id(link_id: u8) -> Option<Role> {
        match link_id % 4 {
            1 => Some(Role::Ground),
            2 => Some(Role::Vehicle),
            3 => Some(Role::Pilot),
            _ => None,
        }
    }

    /// The `index`-th link id of this role (index 0 is 1, 2 or 3).
    pub fn link_id(self, index: u8) -> u8 {
        let base = match self {
            Role::Ground => 1,
            Role::Vehicle => 2,
            Role::Pilot => 3,
        };
        base + 4 * index.min(63)
    }

    /// The one role that may sign messages of `kind`; `None` for link
    /// statistics, which any role (and the relay, unsigned) may publish.
    pub fn signer_of(kind: MessageKind) -> Option<Role> {
        match kind {
            MessageKind::Command | MessageKind::Ping | MessageKind::GroundRecord => Some(Role::Ground),
            MessageKind::State | MessageKind::Info | MessageKind::Pong | MessageKind::Truth => {
                Some(Role::Vehicle)
            }
            MessageKind::Setpoint => Some(Role::Pilot),
            MessageKind::LinkStats => None,
        }
    }

    fn label(self) -> &'static [u8] {
        match self {
            Role::Ground => b"ground",
            Role::Vehicle => b"vehicle",
            Role::Pilot => b"pilot",
        }
    }
}

/// HKDF-SHA256: `salt` names the level, `info` the child.
fn derive(parent: &Key, salt: &[u8], info: &[&[u8]]) -> Key {
    let hk = Hkdf::<Sha256>::new(Some(salt), &parent.0);
    let mut out = [0u8; 32];
    // 32 bytes is far below HKDF-SHA256's 8160-byte limit: cannot fail.
    let _ = hk.expand_multi_info(info, &mut out);
    Key(out)
}

/// The keys a node holds: the fleet's master key (a ground station, an
/// operator), or one vehicle's key (that vehicle, or a pilot of it only).
#[derive(Clone, PartialEq, Eq)]
pub enum KeyRing {
    Fleet(Key),
    Vehicle { id: VehicleId, key: Key },
}

impl std::fmt::Debug for KeyRing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            KeyRing::Fleet(_) => f.write_str("KeyRing::Fleet(<redacted>)"),
            KeyRing::Vehicle { id, .. } => write!(f, "KeyRing::Vehicle {{ id: {id}, key: <redacted> }}"),
        }
    }
}

impl From<Key> for KeyRing {
    fn from(master: Key) -> KeyRing {
        KeyRing::Fleet(master)
    }
}

impl KeyRing {
    /// Vehicle `id`'s key: derived from the master key, or the one held if
    /// it is that vehicle's; `None` for another vehicle's.
    pub fn vehicle_key(&self, id: VehicleId) -> Option<Key> {
        match self {
            KeyRing::Fleet(master) => {
                Some(derive(master, b"teleop fleet key v1", &[b"vehicle", &id.to_le_bytes()]))
            }
            KeyRing::Vehicle { id: own, key } => (*own == id).then(|| key.clone()),
        }
    }

    /// The key `role` signs packets about vehicle `id` with.
    pub fn role_key(&self, id: VehicleId, role: Role) -> Option<Key> {
        self.vehicle_key(id).map(|k| derive(&k, b"teleop vehicle key v1", &[role.label()]))
    }

    /// The vehicle this ring is limited to, `None` for the fleet key.
    pub fn only_vehicle(&self) -> Option<VehicleId> {
        match self {
            KeyRing::Fleet(_) => None,
            KeyRing::Vehicle { id, .. } => Some(*id),
        }
    }

    /// Parses a key file: 64 hex digits (the fleet key), or a `vehicle N`
    /// line and 64 hex digits (vehicle `N`'s key, as `teleop keygen
    /// --vehicle N` writes it). Lines starting with `#` are comments.
    pub fn from_key_file_contents(text: &str) -> Result<KeyRing, KeyError> {
        let mut vehicle = None;
        let mut rest = String::new();
        for line in text.lines() {
            let trimmed = line.trim();
            if trimmed.starts_with('#') {
                continue;
            }
            if let Some(id) = trimmed.strip_prefix("vehicle") {
                let id = id.trim();
                vehicle =
                    Some(id.parse::<VehicleId>().map_err(|_| KeyError::BadVehicleLine(id.to_string()))?);
                continue;
            }
            rest.push_str(line);
            rest.push('\n');
        }
        let key = Key::from_key_file_contents(&rest)?;
        Ok(match vehicle {
            Some(id) => KeyRing::Vehicle { id, key },
            None => KeyRing::Fleet(key),
        })
    }

    /// A key file's contents for this ring.
    pub fn to_key_file_contents(&self) -> String {
        match self {
            KeyRing::Fleet(key) => key.to_key_file_contents(),
            KeyRing::Vehicle { id, key } => {
                let hex: String = key.0.iter().map(|b| format!("{b:02x}")).collect();
                format!(
                    "# teleop key of vehicle {id} only (derived from the fleet key): keep this file private\n\
                     vehicle {id}\n{hex}\n"
                )
            }
        }
    }
}

/// Signs one outgoing stream: a link id (which says the role) and a
/// strictly increasing timestamp, with the role's key for each packet's
/// vehicle.
#[derive(Debug, Clone)]
pub struct Signer {
    ring: KeyRing,
    link_id: u8,
    last_timestamp: Option<u64>,
    /// Role keys of the vehicles signed for (one derivation per vehicle,
    /// not per packet: a ground signing for a fleet in turn derived two
    /// HKDF keys for every packet with a cache of one; bounded).
    cached: HashMap<VehicleId, MacKey>,
}

impl Signer {
    /// Signs as `link_id`, whose role ([`Role::of_link_id`]) picks the key.
    pub fn new(ring: impl Into<KeyRing>, link_id: u8) -> Signer {
        Signer { ring: ring.into(), link_id, last_timestamp: None, cached: HashMap::new() }
    }

    pub fn link_id(&self) -> u8 {
        self.link_id
    }

    /// The key for a packet about vehicle `id`: `None` when the link id has
    /// no role or the ring holds no key for that vehicle.
    pub(crate) fn key_for(&mut self, id: VehicleId) -> Option<&MacKey> {
        if !self.cached.contains_key(&id) {
            let role = Role::of_link_id(self.link_id)?;
            let key = self.ring.role_key(id, role)?;
            if self.cached.len() >= MAX_CACHED_KEYS {
                self.cached.clear();
            }
            self.cached.insert(id, MacKey::from(&key));
        }
        self.cached.get(&id)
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
    #[error("first packet of a new stream, signed before this receiver started ({not_before})")]
    SignedBeforeReceiverStart { not_before: u64 },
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
    ring: KeyRing,
    /// Role keys of vehicles whose packets passed the tag check (bounded:
    /// a flood of forged vehicle ids derives keys but never grows this).
    keys: HashMap<(VehicleId, Role), MacKey>,
    require_signed: bool,
    now: Option<Time>,
    /// No stream opens with a packet signed before this (the receiver's
    /// start): a stream recorded before a restart cannot be replayed into
    /// the restarted receiver, whose windows are empty.
    not_before: Option<Time>,
    /// Boxed: the windows are large, and a growing map moves its values.
    streams: HashMap<(VehicleId, u8, MessageKind), Box<TimestampWindow>>,
}

impl Verifier {
    /// `require_signed = false` still checks the packets that are signed.
    /// The receiver's clock starts unset: see [`Verifier::set_now`].
    pub fn new(ring: impl Into<KeyRing>, require_signed: bool) -> Verifier {
        Verifier {
            ring: ring.into(),
            keys: HashMap::new(),
            require_signed,
            now: None,
            not_before: None,
            streams: HashMap::new(),
        }
    }

    /// The receiver's clock (wall time since the signing epoch) for the
    /// packets decoded from now on, until the next call.
    pub fn set_now(&mut self, now: Time) {
        self.now = Some(now);
    }

    /// Refuses to open a stream with a packet signed before `start` (the
    /// receiver's start, on the signing clock). Without it a captured
    /// stream replayed within [`FIRST_PACKET_MAX_SKEW`] of its signing
    /// would open a fresh window in a restarted receiver. A sender whose
    /// clock runs `d` behind is heard `d` after the receiver starts.
    pub fn set_not_before(&mut self, start: Time) {
        self.not_before = Some(start);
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

    /// Checks the tag of a packet about vehicle `id` of `kind`, signed on
    /// `link_id`: the link id's role must be the one that sends `kind`, and
    /// the tag must be that role's key for that vehicle.
    pub(crate) fn check_tag(
        &mut self,
        id: VehicleId,
        kind: MessageKind,
        link_id: u8,
        signed_bytes: &[u8],
        tag: &[u8],
    ) -> Result<(), DecodeError> {
        let role = Role::of_link_id(link_id).ok_or(DecodeError::WrongRole { link_id, kind })?;
        if Role::signer_of(kind).is_some_and(|expected| expected != role) {
            return Err(DecodeError::WrongRole { link_id, kind });
        }
        if let Some(key) = self.keys.get(&(id, role)) {
            return if key.verify_tag(signed_bytes, tag) { Ok(()) } else { Err(DecodeError::BadSignature) };
        }
        let key = MacKey::from(&self.ring.role_key(id, role).ok_or(DecodeError::NoKeyForVehicle(id))?);
        if !key.verify_tag(signed_bytes, tag) {
            return Err(DecodeError::BadSignature);
        }
        if self.keys.len() < MAX_CACHED_KEYS {
            self.keys.insert((id, role), key);
        }
        Ok(())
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
            if let Some(not_before) = self.not_before.map(timestamp_units).filter(|nb| timestamp < *nb) {
                return Err(refuse(ReplayReason::SignedBeforeReceiverStart { not_before }));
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
