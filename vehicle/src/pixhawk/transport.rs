//! Byte transports under the MAVLink framer: the non-blocking
//! [`MavTransport`] every backend and the emulator sit on, the [`Endpoint`]
//! connection strings (`udpin:`, `udpout:`, `tcpout:`, `serial:`), and the
//! in-memory pair of byte queues for lockstep. The socket and serial links
//! are I/O and live in `teleop_live::mavlink_link` (issue 16). The `mavlink`
//! crate's own connections are not used: they block and own their framing,
//! ours must be non-blocking and bounded (the motor loop steps at 1 kHz and
//! must never wait on a link).

use std::collections::VecDeque;
use std::io;
use std::sync::{Arc, Mutex};

use crate::pixhawk::peer_lock::PeerLockStats;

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

/// Where a live link goes: one parser for every connection string.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpin:HOST:PORT` (or `udp:`): bind here; answer the first sender of a
    /// valid frame and ignore everyone else ([`PeerLock`]).
    UdpIn(String),
    /// `udpout:HOST:PORT`: bind an ephemeral port, send here.
    UdpOut(String),
    /// `tcpout:HOST:PORT`: connect here (and again after a loss).
    TcpOut(String),
    /// `serial:PATH:BAUD`: a serial device at `baud` bit/s, 8N1, no flow control.
    Serial { path: String, baud: u32 },
}

/// Why a connection string was refused; each names the part that is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    #[error("`{0}` has no scheme: expected udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT or serial:PATH:BAUD")]
    NoScheme(String),
    #[error("unknown scheme `{0}`: expected udpin, udp, udpout, tcpout or serial")]
    Scheme(String),
    #[error("`{0}` is not HOST:PORT (port an integer in [0, 65535])")]
    Address(String),
    #[error("tcpout needs a port in [1, 65535], got 0")]
    TcpPortZero,
    #[error("`{0}` is not PATH:BAUD")]
    SerialSpec(String),
    #[error("serial device path is empty in `{0}`")]
    SerialPath(String),
    #[error("serial baud rate `{0}` is not an integer in [1, 4000000]")]
    SerialBaud(String),
}

/// Highest baud rate accepted (well above the Pixhawk's 921600 and 3 Mbit/s USB-serial bridges).
const MAX_BAUD: u32 = 4_000_000;

impl Endpoint {
    pub fn parse(text: &str) -> Result<Endpoint, EndpointError> {
        let (scheme, rest) = text.split_once(':').ok_or_else(|| EndpointError::NoScheme(text.to_string()))?;
        let host_port = |addr: &str| -> Result<u16, EndpointError> {
            match addr.rsplit_once(':') {
                Some((h, p)) if !h.is_empty() => {
                    p.parse::<u16>().map_err(|_| EndpointError::Address(addr.to_string()))
                }
                _ => Err(EndpointError::Address(addr.to_string())),
            }
        };
        match scheme {
            "udpin" | "udp" => host_port(rest).map(|_| Endpoint::UdpIn(rest.to_string())),
            "udpout" => host_port(rest).map(|_| Endpoint::UdpOut(rest.to_string())),
            "tcpout" | "tcp" => match host_port(rest)? {
                0 => Err(EndpointError::TcpPortZero),
                _ => Ok(Endpoint::TcpOut(rest.to_string())),
            },
            "serial" => {
                // The path may itself hold colons; the baud rate is after the last.
                let (path, baud) =
                    rest.rsplit_once(':').ok_or_else(|| EndpointError::SerialSpec(rest.to_string()))?;
                if path.is_empty() {
                    return Err(EndpointError::SerialPath(rest.to_string()));
                }
                match baud.parse::<u32>() {
                    Ok(b) if (1..=MAX_BAUD).contains(&b) => {
                        Ok(Endpoint::Serial { path: path.to_string(), baud: b })
                    }
                    _ => Err(EndpointError::SerialBaud(baud.to_string())),
                }
            }
            other => Err(EndpointError::Scheme(other.to_string())),
        }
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
    fn endpoints_parse_and_bad_parts_are_named() {
        assert_eq!(Endpoint::parse("udpin:0.0.0.0:14540").unwrap(), Endpoint::UdpIn("0.0.0.0:14540".into()));
        assert_eq!(Endpoint::parse("udp:127.0.0.1:0").unwrap(), Endpoint::UdpIn("127.0.0.1:0".into()));
        assert_eq!(
            Endpoint::parse("udpout:127.0.0.1:14540").unwrap(),
            Endpoint::UdpOut("127.0.0.1:14540".into())
        );
        assert_eq!(
            Endpoint::parse("tcpout:127.0.0.1:5760").unwrap(),
            Endpoint::TcpOut("127.0.0.1:5760".into())
        );
        assert_eq!(
            Endpoint::parse("serial:/dev/ttyACM0:921600").unwrap(),
            Endpoint::Serial { path: "/dev/ttyACM0".into(), baud: 921600 }
        );
        // A path with colons keeps them; the baud rate is after the last one.
        assert_eq!(
            Endpoint::parse("serial:/dev/serial/by-id/usb-PX4:if00:57600").unwrap(),
            Endpoint::Serial { path: "/dev/serial/by-id/usb-PX4:if00".into(), baud: 57600 }
        );
        let err = |s: &str| Endpoint::parse(s).unwrap_err().to_string();
        assert!(err("udpin:nohost").contains("`nohost` is not HOST:PORT"), "{}", err("udpin:nohost"));
        assert!(err("tcpout:host:99999").contains("`host:99999`"));
        assert!(err("tcpout:127.0.0.1:0").contains("port in [1, 65535]"));
        assert!(err("ftp:host:1").contains("unknown scheme `ftp`"));
        assert!(err("/dev/ttyACM0").contains("no scheme"));
        assert!(err("serial:/dev/ttyACM0").contains("`/dev/ttyACM0` is not PATH:BAUD"));
        assert!(err("serial::57600").contains("path is empty"));
        assert!(err("serial:/dev/ttyACM0:fast").contains("baud rate `fast`"));
        assert!(err("serial:/dev/ttyACM0:0").contains("baud rate `0`"));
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
