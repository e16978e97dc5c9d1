//! Byte transports under the MAVLink framer: non-blocking send and receive.
//! UDP (`udpin:` listens and answers the latest sender, `udpout:` sends to a
//! fixed address) for live links; an in-memory pair of byte queues for
//! lockstep. `tcpout:` and `serial:` are not implemented (the `mavlink`
//! crate's connections are blocking and own their framing; ours must be
//! non-blocking and bounded): they are refused with a clear error.

use std::collections::VecDeque;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::{Arc, Mutex};

/// A non-blocking byte link to the autopilot (or to the backend, for the emulator).
pub trait MavTransport: Send {
    /// Sends `bytes` (one or more whole frames). Never blocks; a link that
    /// cannot take them now drops them (UDP semantics).
    fn send(&mut self, bytes: &[u8]) -> io::Result<()>;
    /// Appends up to `max_bytes` received bytes to `out` (fewer, or none,
    /// if that is all there is) and returns how many. Never blocks.
    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize>;
}

/// Where a live link goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Bind here, answer whoever sent last.
    UdpIn(String),
    /// Bind an ephemeral port, send here.
    UdpOut(String),
}

#[derive(Debug, thiserror::Error)]
pub enum EndpointError {
    #[error("expected udpin:HOST:PORT or udpout:HOST:PORT (tcpout: and serial: are not implemented)")]
    Scheme,
    #[error("`{0}` is not HOST:PORT")]
    Address(String),
}

impl Endpoint {
    pub fn parse(text: &str) -> Result<Endpoint, EndpointError> {
        let (scheme, addr) = text.split_once(':').ok_or(EndpointError::Scheme)?;
        let ok_addr = addr.rsplit_once(':').is_some_and(|(h, p)| !h.is_empty() && p.parse::<u16>().is_ok());
        if !ok_addr {
            return Err(EndpointError::Address(addr.to_string()));
        }
        match scheme {
            "udpin" | "udp" => Ok(Endpoint::UdpIn(addr.to_string())),
            "udpout" => Ok(Endpoint::UdpOut(addr.to_string())),
            _ => Err(EndpointError::Scheme),
        }
    }
}

/// UDP, non-blocking.
#[derive(Debug)]
pub struct UdpTransport {
    socket: UdpSocket,
    /// Where `send` goes: fixed (`udpout`) or the latest sender (`udpin`).
    peer: Option<SocketAddr>,
    fixed_peer: bool,
    datagram: Vec<u8>,
}

fn resolve(addr: &str) -> io::Result<SocketAddr> {
    addr.to_socket_addrs()?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, format!("{addr} does not resolve")))
}

impl UdpTransport {
    /// Opens `udpin:HOST:PORT` or `udpout:HOST:PORT` (port 0 in `udpin` binds any free port).
    pub fn open(connection: &str) -> io::Result<UdpTransport> {
        let endpoint = Endpoint::parse(connection)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        let (socket, peer, fixed_peer) = match endpoint {
            Endpoint::UdpIn(addr) => (UdpSocket::bind(resolve(&addr)?)?, None, false),
            Endpoint::UdpOut(addr) => {
                let peer = resolve(&addr)?;
                let any: SocketAddr = if peer.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }
                    .parse()
                    .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "bad wildcard address"))?;
                (UdpSocket::bind(any)?, Some(peer), true)
            }
        };
        socket.set_nonblocking(true)?;
        Ok(UdpTransport { socket, peer, fixed_peer, datagram: vec![0; 65536] })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }
}

impl MavTransport for UdpTransport {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        let Some(peer) = self.peer else { return Ok(()) };
        match self.socket.send_to(bytes, peer) {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(()),
            // Nobody listening yet (ICMP port unreachable): like a lost datagram.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(e),
        }
    }

    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize> {
        let mut total = 0;
        while total < max_bytes {
            match self.socket.recv_from(&mut self.datagram) {
                Ok((n, from)) => {
                    if !self.fixed_peer {
                        self.peer = Some(from);
                    }
                    let n = n.min(max_bytes - total);
                    out.extend_from_slice(&self.datagram[..n]);
                    total += n;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(e),
            }
        }
        Ok(total)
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
    fn endpoints_parse_and_unsupported_schemes_are_refused() {
        assert_eq!(Endpoint::parse("udpin:0.0.0.0:14540").unwrap(), Endpoint::UdpIn("0.0.0.0:14540".into()));
        assert_eq!(Endpoint::parse("udp:127.0.0.1:0").unwrap(), Endpoint::UdpIn("127.0.0.1:0".into()));
        assert_eq!(
            Endpoint::parse("udpout:127.0.0.1:14540").unwrap(),
            Endpoint::UdpOut("127.0.0.1:14540".into())
        );
        assert!(Endpoint::parse("tcpout:127.0.0.1:5760").is_err());
        assert!(Endpoint::parse("serial:/dev/ttyACM0:921600").is_err());
        assert!(Endpoint::parse("udpin:nohost").is_err());
    }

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
