//! Byte transports under the MAVLink framer: the non-blocking
//! [`MavTransport`] every backend and the emulator sit on, and the
//! in-memory pair of byte queues for lockstep. The socket and serial links
//! are I/O and live in `teleop_live::mavlink_link` (issue 16). The `mavlink`
//! crate's own connections are not used: they block and own their framing,
//! ours must be non-blocking and bounded (the motor loop steps at 1 kHz and
//! must never wait on a link).

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex};

use crate::peer_lock::PeerLockStats;
pub use teleop_vehicle::pixhawk_config::{Endpoint, EndpointError};

/// A non-blocking byte link to the autopilot (or to the backend, for the emulator).
pub trait MavTransport: Send {
    /// Sends `bytes` (one or more whole frames). Never blocks; a link that
    /// cannot take them now drops them (UDP semantics).
    fn send(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Appends up to `max_bytes` received bytes to `out` (fewer, or none,
    /// if that is all there is) and returns how many. Never blocks.
    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize>;
    /// What a listening link dropped to stay with its peer (`udpin:`, see
    /// [`PeerLock`]); zero for links whose peer is fixed by construction.
    fn peer_lock_stats(&self) -> PeerLockStats {
        PeerLockStats::default()
    }
}

impl MavTransport for Box<dyn MavTransport> {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        (**self).send(bytes)
    }

    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize> {
        (**self).recv(out, max_bytes)
    }

    fn peer_lock_stats(&self) -> PeerLockStats {
        (**self).peer_lock_stats()
    }
}

type Queue = Arc<Mutex<VecDeque<u8>>>;

/// One end of an in-memory byte link (lockstep): lossless, in order, no delay.
#[derive(Debug, Clone)]
pub struct MemoryTransport {
    tx: Queue,
    rx: Queue,
}

/// Two connected ends: bytes sent on one are received on the other.
pub fn memory_pair() -> (MemoryTransport, MemoryTransport) {
    let a: Queue = Arc::default();
    let b: Queue = Arc::default();
    (MemoryTransport { tx: a.clone(), rx: b.clone() }, MemoryTransport { tx: b, rx: a })
}

impl MemoryTransport {
    /// Bytes waiting to be received on this end.
    pub fn pending(&self) -> usize {
        self.rx.lock().map(|q| q.len()).unwrap_or(0)
    }
}

impl MavTransport for MemoryTransport {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        let mut q = self.tx.lock().map_err(|_| io::Error::other("memory link poisoned"))?;
        q.extend(bytes.iter().copied());
        Ok(())
    }

    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize> {
        let mut q = self.rx.lock().map_err(|_| io::Error::other("memory link poisoned"))?;
        let n = q.len().min(max_bytes);
        out.extend(q.drain(..n));
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn memory_pair_is_a_bounded_read_byte_pipe() {
        let (mut a, mut b) = memory_pair();
        a.send(&[1, 2, 3, 4, 5]).unwrap();
        let mut out = Vec::new();
        assert_eq!(b.recv(&mut out, 3).unwrap(), 3);
        assert_eq!(b.recv(&mut out, 10).unwrap(), 2);
        assert_eq!(out, [1, 2, 3, 4, 5]);
        assert_eq!(a.recv(&mut out, 10).unwrap(), 0);
    }
}
