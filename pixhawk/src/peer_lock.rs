//! Which sender a listening UDP link (`udpin:`) talks to, sans-I/O. The
//! link locks to the first sender whose datagram holds a MAVLink 2 frame
//! that passes the CRC check (and, when signing is configured, the
//! signature check: the same [`Framer`] rules the backend and the emulator
//! apply), and from then on ignores datagrams from every other address, so
//! a stray or hostile sender can neither take the autopilot's (or the
//! backend's) place nor be answered. Before the lock, a datagram without
//! such a frame is dropped and does not choose the peer. Both kinds of
//! dropped datagram are counted, and each new address is logged once.
//! Each datagram is checked on its own (MAVLink over UDP carries whole
//! frames per datagram); the lock lasts as long as the link.

use crate::codec::{Framer, MavSigning};
use std::collections::HashSet;
use std::net::SocketAddr;

/// Distinct addresses logged per kind of dropped datagram; past it one
/// line says that further addresses go unlogged (memory stays bounded).
const MAX_LOGGED_ADDRESSES: usize = 32;

/// Counters of the datagrams a [`PeerLock`] dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PeerLockStats {
    /// Datagrams from an address other than the locked peer.
    pub foreign_datagrams: u64,
    /// Datagrams that arrived before the lock without a valid frame.
    pub unverified_datagrams: u64,
}

/// Why a datagram did not lock the peer: the furthest check any of its frames reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No complete MAVLink 2 frame of the dialect in it.
    NoFrame,
    /// A frame whose CRC did not match (or whose payload did not parse).
    BadCrc,
    /// A good frame without a signature, while signing is required.
    Unsigned,
    /// A good frame with a wrong or replayed signature.
    BadSignature,
}

/// What [`PeerLock::admit`] decided about one datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admission {
    /// From the locked peer: deliver it (the framer checks its frames).
    FromPeer,
    /// It holds a valid frame and no peer was locked: its sender is now the peer; deliver it.
    Locked,
    /// From another address than the locked peer: drop it. `first_from_address`:
    /// this address had not been seen before (and was logged).
    Foreign { first_from_address: bool },
    /// Before the lock, without a valid frame: drop it.
    Refused(Refusal),
}

impl Admission {
    /// Whether the datagram's bytes go on to the framer.
    pub fn delivers(self) -> bool {
        matches!(self, Admission::FromPeer | Admission::Locked)
    }
}

/// Addresses already logged, bounded.
#[derive(Debug, Default)]
struct AddressLog {
    seen: HashSet<SocketAddr>,
    overflow_logged: bool,
}

impl AddressLog {
    /// True the first time `addr` is noted (while there is room to remember it).
    fn first_sighting(&mut self, addr: SocketAddr, kind: &'static str) -> bool {
        if self.seen.contains(&addr) {
            return false;
        }
        if self.seen.len() >= MAX_LOGGED_ADDRESSES {
            if !self.overflow_logged {
                self.overflow_logged = true;
                tracing::warn!(
                    kind,
                    addresses = MAX_LOGGED_ADDRESSES,
                    "mavlink udpin: datagrams from many addresses dropped; further addresses are not logged"
                );
            }
            return false;
        }
        self.seen.insert(addr);
        true
    }
}

/// The peer choice of one listening UDP link.
#[derive(Debug)]
pub struct PeerLock {
    /// Checks the datagrams that arrive before the lock; never sees delivered traffic.
    check: Framer,
    peer: Option<SocketAddr>,
    logged_foreign: AddressLog,
    logged_refused: AddressLog,
    stats: PeerLockStats,
}

impl PeerLock {
    /// A lock that requires the first peer's frame to pass the CRC check and,
    /// with `signing`, to be signed with its key.
    pub fn new(signing: Option<MavSigning>) -> PeerLock {
        let mut check = Framer::new();
        check.set_signing(signing);
        PeerLock {
            check,
            peer: None,
            logged_foreign: AddressLog::default(),
            logged_refused: AddressLog::default(),
            stats: PeerLockStats::default(),
        }
    }

    /// The locked peer, once a valid frame has arrived.
    pub fn peer(&self) -> Option<SocketAddr> {
        self.peer
    }

    pub fn stats(&self) -> PeerLockStats {
        self.stats
    }

    /// Decides about one datagram `datagram` received from `from`.
    pub fn admit(&mut self, from: SocketAddr, datagram: &[u8]) -> Admission {
        if let Some(peer) = self.peer {
            if from == peer {
                return Admission::FromPeer;
            }
            self.stats.foreign_datagrams += 1;
            let first_from_address = self.logged_foreign.first_sighting(from, "foreign");
            if first_from_address {
                tracing::warn!(
                    %from,
                    %peer,
                    "mavlink udpin: ignoring datagrams from an address other than the locked peer"
                );
            }
            return Admission::Foreign { first_from_address };
        }
        match self.check_datagram(datagram) {
            Ok(()) => {
                self.peer = Some(from);
                tracing::info!(peer = %from, "mavlink udpin: locked to the first peer with a valid frame");
                Admission::Locked
            }
            Err(refusal) => {
                self.stats.unverified_datagrams += 1;
                if self.logged_refused.first_sighting(from, "unverified") {
                    tracing::warn!(
                        %from,
                        ?refusal,
                        "mavlink udpin: datagram without a valid MAVLink frame; not locking to its sender"
                    );
                }
                Admission::Refused(refusal)
            }
        }
    }

    /// `Ok` when `datagram` holds at least one frame the framer accepts.
    fn check_datagram(&mut self, datagram: &[u8]) -> Result<(), Refusal> {
        let before = self.check.stats();
        self.check.clear();
        self.check.push(datagram);
        let found = self.check.next_message().is_some();
        self.check.clear();
        if found {
            return Ok(());
        }
        let after = self.check.stats();
        Err(if after.bad_signatures > before.bad_signatures {
            Refusal::BadSignature
        } else if after.unsigned_refused > before.unsigned_refused {
            Refusal::Unsigned
        } else if after.bad_frames > before.bad_frames {
            Refusal::BadCrc
        } else {
            Refusal::NoFrame
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::codec::{encode_into, encode_signed_into, MavSigningKey};
    use mavlink::dialects::common::*;
    use mavlink::MavHeader;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    const HEADER: MavHeader = MavHeader { system_id: 1, component_id: 1, sequence: 0 };

    fn valid_frame() -> Vec<u8> {
        let mut out = Vec::new();
        encode_into(&mut out, HEADER, &heartbeat());
        out
    }

    fn crc_bad_frame() -> Vec<u8> {
        let mut out = valid_frame();
        let last = out.len() - 1;
        out[last] ^= 0xFF;
        out
    }

    fn signed_frame(key: [u8; 32]) -> Vec<u8> {
        let mut out = Vec::new();
        let signing = MavSigning::new(&MavSigningKey::from_bytes(key), 3);
        encode_signed_into(&mut out, HEADER, &heartbeat(), &signing);
        out
    }

    #[test]
    fn a_valid_frame_locks_its_sender_and_its_datagrams_are_delivered() {
        let mut lock = PeerLock::new(None);
        assert_eq!(lock.peer(), None);
        // Garbage around the frame does not matter: the datagram holds one.
        let mut datagram = vec![0x00, 0x13, 0x37];
        datagram.extend(valid_frame());
        assert_eq!(lock.admit(addr(1000), &datagram), Admission::Locked);
        assert_eq!(lock.peer(), Some(addr(1000)));
        // From then on, anything from the peer goes to the framer, which does its own checks.
        assert_eq!(lock.admit(addr(1000), b"not a frame"), Admission::FromPeer);
        assert_eq!(lock.admit(addr(1000), &crc_bad_frame()), Admission::FromPeer);
        assert_eq!(lock.stats(), PeerLockStats::default());
    }

    #[test]
    fn garbage_from_one_sender_then_a_valid_frame_from_another_locks_the_second() {
        let mut lock = PeerLock::new(None);
        assert_eq!(lock.admit(addr(1000), b"hello"), Admission::Refused(Refusal::NoFrame));
        assert_eq!(lock.admit(addr(1000), &[]), Admission::Refused(Refusal::NoFrame));
        // Half a frame is no frame.
        let half = valid_frame();
        assert_eq!(lock.admit(addr(1000), &half[..half.len() / 2]), Admission::Refused(Refusal::NoFrame));
        assert_eq!(lock.peer(), None);
        assert_eq!(lock.admit(addr(2000), &valid_frame()), Admission::Locked);
        assert_eq!(lock.peer(), Some(addr(2000)));
        assert_eq!(lock.stats().unverified_datagrams, 3);
        // The first sender is now foreign, even with a valid frame.
        assert!(!lock.admit(addr(1000), &valid_frame()).delivers());
    }

    #[test]
    fn after_the_lock_valid_frames_from_other_addresses_are_ignored_counted_and_logged_once() {
        let mut lock = PeerLock::new(None);
        assert_eq!(lock.admit(addr(1000), &valid_frame()), Admission::Locked);
        let c = addr(3000);
        assert_eq!(lock.admit(c, &valid_frame()), Admission::Foreign { first_from_address: true });
        assert_eq!(lock.admit(c, &valid_frame()), Admission::Foreign { first_from_address: false });
        // Same host, other port: another address.
        assert_eq!(lock.admit(addr(1001), &valid_frame()), Admission::Foreign { first_from_address: true });
        assert_eq!(lock.stats().foreign_datagrams, 3);
        assert_eq!(lock.peer(), Some(addr(1000)));
        assert_eq!(lock.admit(addr(1000), &valid_frame()), Admission::FromPeer);
    }

    #[test]
    fn the_foreign_address_log_is_bounded() {
        let mut lock = PeerLock::new(None);
        lock.admit(addr(1), &valid_frame());
        let firsts = (0..MAX_LOGGED_ADDRESSES as u16 + 10)
            .filter(|i| {
                let a = lock.admit(addr(10_000 + i), &valid_frame());
                a == Admission::Foreign { first_from_address: true }
            })
            .count();
        assert_eq!(firsts, MAX_LOGGED_ADDRESSES);
        assert_eq!(lock.stats().foreign_datagrams, MAX_LOGGED_ADDRESSES as u64 + 10);
    }

    #[test]
    fn crc_bad_frames_never_lock() {
        let mut lock = PeerLock::new(None);
        for port in [1000, 2000, 1000] {
            assert_eq!(lock.admit(addr(port), &crc_bad_frame()), Admission::Refused(Refusal::BadCrc));
        }
        assert_eq!(lock.peer(), None);
        assert_eq!(lock.stats().unverified_datagrams, 3);
        // A bad frame followed by a good one in the same datagram: the good one counts.
        let mut both = crc_bad_frame();
        both.extend(valid_frame());
        assert_eq!(lock.admit(addr(2000), &both), Admission::Locked);
    }

    #[test]
    fn with_signing_unsigned_or_wrongly_signed_frames_never_lock() {
        let key = [7u8; 32];
        let mut lock = PeerLock::new(Some(MavSigning::new(&MavSigningKey::from_bytes(key), 0)));
        assert_eq!(lock.admit(addr(1000), &valid_frame()), Admission::Refused(Refusal::Unsigned));
        assert_eq!(lock.admit(addr(1000), &signed_frame([8; 32])), Admission::Refused(Refusal::BadSignature));
        assert_eq!(lock.admit(addr(1000), &crc_bad_frame()), Admission::Refused(Refusal::BadCrc));
        assert_eq!(lock.peer(), None);
        assert_eq!(lock.stats().unverified_datagrams, 3);
        assert_eq!(lock.admit(addr(2000), &signed_frame(key)), Admission::Locked);
        assert_eq!(lock.peer(), Some(addr(2000)));
    }
}
