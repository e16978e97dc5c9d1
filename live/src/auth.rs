//! Authentication for the live nodes (SPEC section 8, issue 7): on by
//! default; `--insecure` turns it off with a warning. The protocol crate
//! signs and verifies; this module loads keys and counts rejections.

use crate::error::{Context, Result};
use std::path::{Path, PathBuf};
use teleop_protocol::auth::SIGNING_EPOCH_UNIX_S;
use teleop_protocol::{
    decode, encode_into, DecodeError, Decoded, EncodeError, Envelope, Key, KeyRing, Message, ReplayReason,
    Signer, Time, VehicleId, Verifier, WrongDirection,
};

/// Link id the ground signs with (MAVLink's "link id": one per sender).
pub const GROUND_LINK_ID: u8 = 1;
/// Link id vehicles sign with.
pub const VEHICLE_LINK_ID: u8 = 2;

/// Key flags shared by the node commands.
#[derive(Debug, Clone, clap::Args)]
pub struct AuthArgs {
    /// Shared key file (64 hex digits, as written by `teleop keygen`).
    #[arg(long, value_name = "PATH", default_value = "teleop.key")]
    pub key: PathBuf,
    /// Send unsigned packets and accept unsigned ones (no authentication).
    #[arg(long)]
    pub insecure: bool,
}

impl AuthArgs {
    /// The keys to use, `None` when `--insecure`.
    pub fn key(&self) -> Result<Option<KeyRing>> {
        if self.insecure {
            tracing::warn!(
                "authentication is off (--insecure): anyone on the network can command the vehicles"
            );
            return Ok(None);
        }
        load_key(&self.key).map(Some)
    }
}

/// Reads a key file: the fleet key, or one vehicle's (`teleop keygen
/// --vehicle N`). The key itself never reaches a log or a message.
pub fn load_key(path: &Path) -> Result<KeyRing> {
    // Warns when group or others may read or write it.
    let text = crate::key_file::read_key_file(path).with_context(|| {
        format!(
            "cannot read key file {} (create one with `teleop keygen {}`, or pass --insecure)",
            path.display(),
            path.display()
        )
    })?;
    KeyRing::from_key_file_contents(&text).with_context(|| format!("key file {}", path.display()))
}

/// Packets refused on receipt, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RejectionCounts {
    pub unsigned: u64,
    pub bad_signature: u64,
    /// Refused by the replay rules, all reasons together (`replay_reasons`
    /// splits it; [`RejectionCounts::total`] counts it once).
    pub replayed: u64,
    pub replay_reasons: ReplayCounts,
    pub malformed: u64,
    /// Authentic, but of a kind that does not travel to this receiver (a
    /// state on a command key, say): [`LinkAuth::decode_as`].
    pub wrong_direction: u64,
}

/// The replay refusals by rule (their sum is [`RejectionCounts::replayed`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplayCounts {
    /// Already accepted once: a network duplicate or a replay.
    pub duplicate: u64,
    /// Below the anti-replay window (older than about 1.31 s behind the
    /// newest): a replay, or a packet reordered too deep to tell apart.
    pub below_window: u64,
    /// More than a minute ahead of this node's clock.
    pub from_the_future: u64,
    /// A new stream's first packet more than a minute from this node's clock.
    pub first_packet_too_far: u64,
    /// A new stream's first packet signed before this node started (a
    /// stream recorded before a restart, replayed).
    pub signed_before_start: u64,
}

impl ReplayCounts {
    fn count(&mut self, reason: ReplayReason) {
        match reason {
            ReplayReason::Duplicate => self.duplicate += 1,
            ReplayReason::BelowWindow { .. } => self.below_window += 1,
            ReplayReason::FromTheFuture { .. } => self.from_the_future += 1,
            ReplayReason::FirstPacketTooFar { .. } => self.first_packet_too_far += 1,
            ReplayReason::SignedBeforeReceiverStart { .. } => self.signed_before_start += 1,
        }
    }
}

impl RejectionCounts {
    pub fn total(&self) -> u64 {
        self.unsigned + self.bad_signature + self.replayed + self.malformed + self.wrong_direction
    }
}

/// One node's signing of what it sends and checking of what it receives.
#[derive(Debug)]
pub struct LinkAuth {
    signer: Option<Signer>,
    verifier: Option<Verifier>,
    pub rejected: RejectionCounts,
    buffer: Vec<u8>,
}

impl LinkAuth {
    /// With a key: sign as `link_id` and accept only signed packets, none
    /// of a stream that opens with a packet signed before now (this node's
    /// start: a stream captured before a restart is not replayable).
    /// Without: neither sign nor check.
    pub fn new(key: Option<impl Into<KeyRing>>, link_id: u8) -> LinkAuth {
        let key: Option<KeyRing> = key.map(Into::into);
        let started = signing_time();
        LinkAuth {
            signer: key.clone().map(|k| Signer::new(k, link_id)),
            verifier: key.map(|k| {
                let mut verifier = Verifier::new(k, true);
                verifier.set_not_before(started);
                verifier
            }),
            rejected: RejectionCounts::default(),
            buffer: Vec::with_capacity(256),
        }
    }

    /// The encoded (and signed) packet. The signature timestamp comes from
    /// the wall clock (MAVLink's rule), so it keeps increasing across
    /// restarts of this node; the run clock is not used for it.
    pub fn encode(&mut self, vehicle_id: u32, message: Message) -> Result<&[u8], EncodeError> {
        encode_into(
            &mut self.buffer,
            &Envelope { vehicle_id, message },
            self.signer.as_mut(),
            signing_time(),
        )?;
        Ok(&self.buffer)
    }

    /// The decoded packet, or `None` (counted) when refused. The replay
    /// rules compare the signature timestamp with this node's signing clock
    /// (the wall clock, read here at receipt), the clock senders sign with.
    pub fn decode(&mut self, bytes: &[u8]) -> Option<Decoded> {
        if let Some(verifier) = self.verifier.as_mut() {
            verifier.set_now(signing_time());
        }
        match decode(bytes, self.verifier.as_mut()) {
            Ok(decoded) => Some(decoded),
            Err(error) => {
                match error {
                    DecodeError::Unsigned => self.rejected.unsigned += 1,
                    // A tag under the wrong role's key, or for a vehicle
                    // this node holds no key of: as good as forged.
                    DecodeError::BadSignature
                    | DecodeError::WrongRole { .. }
                    | DecodeError::NoKeyForVehicle(_) => self.rejected.bad_signature += 1,
                    DecodeError::Replay { reason, .. } => {
                        self.rejected.replayed += 1;
                        self.rejected.replay_reasons.count(reason);
                    }
                    // Also `NoReceiverClock`, which cannot happen here (the
                    // clock is set just above).
                    _ => self.rejected.malformed += 1,
                }
                tracing::debug!(%error, "packet refused");
                None
            }
        }
    }
}

impl LinkAuth {
    /// [`LinkAuth::decode`] for a receiver of one direction (`T`:
    /// `GroundToVehicle`, `VehicleToGround`, ...): the envelope's vehicle id
    /// and the message as that direction's enum, for an exhaustive match. A
    /// message of another direction is refused and counted
    /// (`wrong_direction`), never dropped unseen.
    pub fn decode_as<T: TryFrom<Message, Error = WrongDirection>>(
        &mut self,
        bytes: &[u8],
    ) -> Option<(VehicleId, T)> {
        let decoded = self.decode(bytes)?;
        match T::try_from(decoded.envelope.message) {
            Ok(message) => Some((decoded.envelope.vehicle_id, message)),
            Err(error) => {
                self.rejected.wrong_direction += 1;
                tracing::debug!(%error, "packet refused");
                None
            }
        }
    }
}

/// The wall clock since the signing epoch (the one clock read of signing).
pub fn signing_time() -> Time {
    let since_unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    let since_epoch = since_unix.saturating_sub(std::time::Duration::from_secs(SIGNING_EPOCH_UNIX_S));
    Time::from_nanos(i64::try_from(since_epoch.as_nanos()).unwrap_or(i64::MAX))
}

/// A fresh random key (for runs whose nodes all live in one process).
pub fn random_key() -> Result<Key> {
    use rand::TryRngCore;
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng.try_fill_bytes(&mut bytes).context("the operating system's random source failed")?;
    Ok(Key::from_bytes(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_protocol::{encode, Ping};

    #[test]
    fn signed_links_accept_each_other_and_count_what_they_refuse() {
        let key = random_key().unwrap();
        let mut ground = LinkAuth::new(Some(key.clone()), GROUND_LINK_ID);
        let mut vehicle = LinkAuth::new(Some(key), VEHICLE_LINK_ID);
        let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::from_millis(5) });
        let bytes = ground.encode(7, ping).unwrap().to_vec();
        assert_eq!(vehicle.decode(&bytes).unwrap().envelope.message, ping);
        assert!(vehicle.decode(&bytes).is_none(), "a replay is refused");
        assert_eq!(vehicle.rejected.replayed, 1);
        assert_eq!(vehicle.rejected.replay_reasons.duplicate, 1);

        let mut intruder = LinkAuth::new(Some(random_key().unwrap()), GROUND_LINK_ID);
        let forged = intruder.encode(7, ping).unwrap().to_vec();
        assert!(vehicle.decode(&forged).is_none());
        let mut insecure = LinkAuth::new(None::<KeyRing>, GROUND_LINK_ID);
        let unsigned = insecure.encode(7, ping).unwrap().to_vec();
        assert!(vehicle.decode(&unsigned).is_none());
        assert_eq!(
            vehicle.rejected,
            RejectionCounts {
                unsigned: 1,
                bad_signature: 1,
                replayed: 1,
                replay_reasons: ReplayCounts { duplicate: 1, ..ReplayCounts::default() },
                malformed: 0,
                wrong_direction: 0,
            }
        );
    }

    /// A genuine packet of the wrong direction (a pong sent to a vehicle)
    /// is refused by `decode_as` and counted, not handed on.
    #[test]
    fn a_message_of_the_wrong_direction_is_refused_and_counted() {
        use teleop_protocol::{GroundToVehicle, Pong, VehicleToGround};
        let key = random_key().unwrap();
        let mut ground = LinkAuth::new(Some(key.clone()), GROUND_LINK_ID);
        let mut vehicle_side = LinkAuth::new(Some(key.clone()), VEHICLE_LINK_ID);
        let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::from_millis(5) });
        let bytes = ground.encode(7, ping).unwrap().to_vec();
        let (id, message) =
            vehicle_side.decode_as::<GroundToVehicle>(&bytes).expect("a ping travels to vehicles");
        assert_eq!((id, Message::from(message)), (7, ping));
        // A vehicle's genuine pong, handed to a receiver of ground-to-vehicle
        // traffic, and to one of vehicle-to-ground traffic (both started
        // before it was signed: streams signed before a start are refused).
        let mut wrong_receiver = LinkAuth::new(Some(key.clone()), GROUND_LINK_ID);
        let mut right_receiver = LinkAuth::new(Some(key.clone()), GROUND_LINK_ID);
        let mut sender = LinkAuth::new(Some(key), VEHICLE_LINK_ID);
        let pong = Message::Pong(Pong {
            seq: 1,
            sent_ground: Time::from_millis(5),
            received_vehicle: Time::from_millis(6),
            sent_vehicle: Time::from_millis(7),
        });
        let bytes = sender.encode(7, pong).unwrap().to_vec();
        assert!(wrong_receiver.decode_as::<GroundToVehicle>(&bytes).is_none());
        assert_eq!(wrong_receiver.rejected.wrong_direction, 1);
        assert_eq!(wrong_receiver.rejected.total(), 1);
        let (_, message) =
            right_receiver.decode_as::<VehicleToGround>(&bytes).expect("pongs travel to grounds");
        assert_eq!(Message::from(message), pong);
        assert_eq!(right_receiver.rejected.total(), 0);
    }

    #[test]
    fn packets_signed_too_far_from_this_nodes_clock_are_counted_by_reason() {
        let key = random_key().unwrap();
        let mut vehicle = LinkAuth::new(Some(key.clone()), VEHICLE_LINK_ID);
        let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::from_millis(5) });
        let envelope = Envelope { vehicle_id: 7, message: ping };
        let minutes = |m: i64| Time::from_millis(m * 60_000);
        // A sender whose clock is two minutes behind opens no stream.
        let old =
            encode(&envelope, Some(&mut Signer::new(key.clone(), 5)), signing_time() - minutes(2)).unwrap();
        assert!(vehicle.decode(&old).is_none());
        // One two minutes ahead is refused on any stream.
        let future =
            encode(&envelope, Some(&mut Signer::new(key.clone(), 9)), signing_time() + minutes(2)).unwrap();
        assert!(vehicle.decode(&future).is_none());
        // A packet reordered behind a newer one on its stream is accepted.
        let mut ground = Signer::new(key, GROUND_LINK_ID);
        let earlier = encode(&envelope, Some(&mut ground), signing_time()).unwrap();
        let later = encode(&envelope, Some(&mut ground), signing_time()).unwrap();
        assert!(vehicle.decode(&later).is_some());
        assert!(vehicle.decode(&earlier).is_some(), "reordered, not replayed");
        assert_eq!(
            vehicle.rejected.replay_reasons,
            ReplayCounts { first_packet_too_far: 1, from_the_future: 1, ..ReplayCounts::default() }
        );
        assert_eq!(vehicle.rejected.replayed, 2);
        assert_eq!(vehicle.rejected.total(), 2);
    }

    #[test]
    fn a_stream_signed_before_this_node_started_is_refused_and_counted() {
        let key = random_key().unwrap();
        let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::from_millis(5) });
        let envelope = Envelope { vehicle_id: 7, message: ping };
        // Captured 10 s before the receiver started.
        let captured = encode(
            &envelope,
            Some(&mut Signer::new(key.clone(), GROUND_LINK_ID)),
            signing_time() - Time::from_millis(10_000),
        )
        .unwrap();
        let mut vehicle = LinkAuth::new(Some(key.clone()), VEHICLE_LINK_ID);
        assert!(vehicle.decode(&captured).is_none());
        assert_eq!(vehicle.rejected.replay_reasons.signed_before_start, 1);
        // A command signed for the wrong role counts as a bad signature.
        let mut as_pilot = LinkAuth::new(Some(key), 3);
        let wrong_role = as_pilot.encode(7, ping).unwrap().to_vec();
        assert!(vehicle.decode(&wrong_role).is_none());
        assert_eq!(vehicle.rejected.bad_signature, 1);
    }
}
