//! The MAVLink byte links that touch the operating system (issue 16: every
//! piece of I/O in `live/`): UDP (`udpin:` listens, locks to the first
//! sender of a valid MAVLink frame and ignores every other address, see
//! [`PeerLock`]; `udpout:` sends to a fixed address), TCP (`tcpout:`
//! connects, reconnecting on loss) and a serial port (`serial:PATH:BAUD`, a
//! telemetry radio or the autopilot's USB port), all non-blocking behind
//! `teleop_vehicle`'s [`MavTransport`]; and [`live_plant`], the plant a live
//! vehicle drives.

use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use teleop_pixhawk::codec::{MavSigning, MavSigningKey};
use teleop_pixhawk::peer_lock::{PeerLock, PeerLockStats};
use teleop_pixhawk::{load_signing_key, lockstep_plant, Endpoint, MavTransport, PixhawkBackend, PlantKind};
use teleop_vehicle::{ConfigError, PlantBackend, VehicleConfig};

/// Opens the link `connection` names (see [`Endpoint`]): the live Pixhawk
/// plant's transport. `signing_key`: the MAVLink 2 key frames must be
/// signed with (the backend's), which a `udpin:` link also requires of the
/// frame it locks its peer on.
pub fn open_transport(
    connection: &str,
    signing_key: Option<&MavSigningKey>,
) -> io::Result<Box<dyn MavTransport>> {
    let endpoint = Endpoint::parse(connection)
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
    Ok(match endpoint {
        Endpoint::UdpIn(_) | Endpoint::UdpOut(_) => Box::new(UdpTransport::open(connection, signing_key)?),
        Endpoint::TcpOut(addr) => Box::new(TcpTransport::connect(&addr)),
        Endpoint::Serial { path, baud } => Box::new(SerialTransport::open(&path, baud)?),
    })
}

/// Whom a UDP link sends to and hears from.
#[derive(Debug)]
enum UdpPeer {
    /// `udpout:`: the configured address (datagrams from any address are read).
    Fixed(SocketAddr),
    /// `udpin:`: the first sender of a valid frame; nothing is sent before it.
    Locked(Box<PeerLock>),
}

/// UDP, non-blocking.
#[derive(Debug)]
pub struct UdpTransport {
    socket: UdpSocket,
    peer: UdpPeer,
    datagram: Vec<u8>,
}

fn resolve(addr: &str) -> io::Result<SocketAddr> {
    addr.to_socket_addrs()?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, format!("{addr} does not resolve")))
}

impl UdpTransport {
    /// Opens `udpin:HOST:PORT` or `udpout:HOST:PORT` (port 0 in `udpin` binds
    /// any free port). `udpin` locks to the first sender of a frame that
    /// passes the CRC check and, with `signing_key`, is signed with it (the
    /// key the receiving framer requires); `udpout` does not use the key.
    pub fn open(connection: &str, signing_key: Option<&MavSigningKey>) -> io::Result<UdpTransport> {
        let endpoint = Endpoint::parse(connection)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        let (socket, peer) = match endpoint {
            Endpoint::UdpIn(addr) => {
                // Only verifies (never signs), so the link id is not used.
                let signing = signing_key.map(|k| MavSigning::new(k, 0));
                (UdpSocket::bind(resolve(&addr)?)?, UdpPeer::Locked(Box::new(PeerLock::new(signing))))
            }
            Endpoint::UdpOut(addr) => {
                let peer = resolve(&addr)?;
                let any: SocketAddr = if peer.is_ipv4() { "0.0.0.0:0" } else { "[::]:0" }
                    .parse()
                    .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "bad wildcard address"))?;
                (UdpSocket::bind(any)?, UdpPeer::Fixed(peer))
            }
            _ => {
                return Err(io::Error::new(
                    io::ErrorKind::InvalidInput,
                    format!("`{connection}` is not a UDP link (udpin:HOST:PORT or udpout:HOST:PORT)"),
                ))
            }
        };
        socket.set_nonblocking(true)?;
        Ok(UdpTransport { socket, peer, datagram: vec![0; 65536] })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Where `send` goes: the fixed address, or the locked peer (`None` before it).
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.peer {
            UdpPeer::Fixed(addr) => Some(*addr),
            UdpPeer::Locked(lock) => lock.peer(),
        }
    }
}

impl MavTransport for UdpTransport {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        let Some(peer) = self.peer() else { return Ok(()) };
        match self.socket.send_to(bytes, peer) {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => Ok(()),
            // Nobody listening yet (ICMP port unreachable): like a lost datagram.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(e),
        }
    }

    /// Reads datagrams while fewer than `max_bytes` have been read, those
    /// dropped by the peer lock included (a flood from elsewhere costs the
    /// step no more than the peer's own traffic would).
    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize> {
        let mut read = 0;
        let mut total = 0;
        while read < max_bytes {
            match self.socket.recv_from(&mut self.datagram) {
                Ok((n, from)) => {
                    let room = max_bytes - read;
                    read += n;
                    let datagram = &self.datagram[..n];
                    if let UdpPeer::Locked(lock) = &mut self.peer {
                        if !lock.admit(from, datagram).delivers() {
                            continue;
                        }
                    }
                    let n = n.min(room);
                    out.extend_from_slice(&datagram[..n]);
                    total += n;
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(e),
            }
        }
        Ok(total)
    }

    fn peer_lock_stats(&self) -> PeerLockStats {
        match &self.peer {
            UdpPeer::Fixed(_) => PeerLockStats::default(),
            UdpPeer::Locked(lock) => lock.stats(),
        }
    }
}

/// Most bytes a stream link holds while the peer cannot take them; beyond
/// it whole `send` calls are dropped, so the stream never carries a torn frame.
pub const MAX_PENDING_BYTES: usize = 1 << 16;
/// A failed TCP connection attempt is retried after this.
const TCP_RETRY_DELAY: Duration = Duration::from_millis(500);
/// One TCP connection attempt (in its own thread) gives up after this.
const TCP_CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
/// A lost serial device is reopened this often.
const SERIAL_RETRY_DELAY: Duration = Duration::from_secs(1);

/// Counters of a stream (TCP or serial) link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StreamStats {
    /// Connections made (TCP) or device opens (serial), the first included.
    pub connects: u64,
    /// Connections or devices lost (each logged).
    pub losses: u64,
    /// Bytes dropped because the link was down or `MAX_PENDING_BYTES` were waiting.
    pub dropped_bytes: u64,
}

/// Bytes waiting for a stream that would block, written as it takes them.
#[derive(Debug, Default)]
struct Outbox {
    pending: Vec<u8>,
}

impl Outbox {
    /// Queues `bytes` (all or nothing) and writes as much as `w` takes now.
    /// `Ok(dropped)`: bytes refused; `Err`: the stream failed.
    fn send<W: Write + ?Sized>(&mut self, w: &mut W, bytes: &[u8]) -> io::Result<usize> {
        let dropped = if self.pending.len() + bytes.len() > MAX_PENDING_BYTES {
            bytes.len()
        } else {
            self.pending.extend_from_slice(bytes);
            0
        };
        self.flush(w)?;
        Ok(dropped)
    }

    fn flush<W: Write + ?Sized>(&mut self, w: &mut W) -> io::Result<()> {
        let mut written = 0;
        let result = loop {
            if written == self.pending.len() {
                break Ok(());
            }
            match w.write(&self.pending[written..]) {
                Ok(0) => break Err(io::Error::new(io::ErrorKind::WriteZero, "link took no bytes")),
                Ok(n) => written += n,
                Err(e) if would_block(&e) => break Ok(()),
                Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                Err(e) => break Err(e),
            }
        };
        self.pending.drain(..written);
        result
    }
}

/// "Nothing to do now" on a non-blocking stream (a serial port with a zero timeout says `TimedOut`).
fn would_block(e: &io::Error) -> bool {
    matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut)
}

/// Reads what `r` has now, up to `max_bytes`. `Ok(None)`: end of stream.
fn read_available<R: Read + ?Sized>(
    r: &mut R,
    chunk: &mut [u8],
    out: &mut Vec<u8>,
    max_bytes: usize,
) -> io::Result<Option<usize>> {
    let mut total = 0;
    while total < max_bytes {
        let want = chunk.len().min(max_bytes - total);
        match r.read(&mut chunk[..want]) {
            Ok(0) => return if total > 0 { Ok(Some(total)) } else { Ok(None) },
            Ok(n) => {
                out.extend_from_slice(&chunk[..n]);
                total += n;
            }
            Err(e) if would_block(&e) => break,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(Some(total))
}

/// TCP, non-blocking. `tcpout:` connects in a helper thread (a connect can
/// take seconds; the motor loop must not wait for it) and, when the
/// connection is lost, logs it and connects again; while down, sends are
/// dropped like lost datagrams. An accepted stream ([`TcpTransport::from_stream`],
/// the emulator's side in tests) is not reconnected.
#[derive(Debug)]
pub struct TcpTransport {
    /// `HOST:PORT` to (re)connect to; `None` for an accepted stream.
    target: Option<String>,
    stream: Option<TcpStream>,
    connecting: Option<mpsc::Receiver<io::Result<TcpStream>>>,
    retry_at: Instant,
    /// The latest connection failure was logged (one log line per outage).
    failure_logged: bool,
    outbox: Outbox,
    chunk: Vec<u8>,
    stats: StreamStats,
}

impl TcpTransport {
    /// Starts connecting to `addr` (`HOST:PORT`); returns at once.
    pub fn connect(addr: &str) -> TcpTransport {
        TcpTransport {
            target: Some(addr.to_string()),
            stream: None,
            connecting: None,
            retry_at: Instant::now(),
            failure_logged: false,
            outbox: Outbox::default(),
            chunk: vec![0; 4096],
            stats: StreamStats::default(),
        }
    }

    /// An established stream (e.g. from a `TcpListener`), made non-blocking.
    pub fn from_stream(stream: TcpStream) -> io::Result<TcpTransport> {
        stream.set_nonblocking(true)?;
        let _ = stream.set_nodelay(true);
        let mut t = TcpTransport::connect("");
        t.target = None;
        t.stream = Some(stream);
        t.stats.connects = 1;
        Ok(t)
    }

    pub fn is_connected(&self) -> bool {
        self.stream.is_some()
    }

    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    /// Picks up a finished connection attempt or starts one when due.
    fn poll_connection(&mut self) {
        if self.stream.is_some() {
            return;
        }
        let Some(target) = self.target.clone() else { return };
        if let Some(rx) = &self.connecting {
            let result = match rx.try_recv() {
                Ok(result) => result,
                Err(mpsc::TryRecvError::Empty) => return,
                Err(mpsc::TryRecvError::Disconnected) => Err(io::Error::other("connect thread ended")),
            };
            self.connecting = None;
            match result.and_then(|s| s.set_nonblocking(true).map(|_| s)) {
                Ok(stream) => {
                    let _ = stream.set_nodelay(true);
                    tracing::info!("mavlink tcpout:{target}: connected");
                    self.stream = Some(stream);
                    self.stats.connects += 1;
                    self.failure_logged = false;
                }
                Err(e) => {
                    if !self.failure_logged {
                        tracing::error!("mavlink tcpout:{target}: cannot connect ({e}); retrying every {TCP_RETRY_DELAY:?}");
                        self.failure_logged = true;
                    }
                    self.retry_at = Instant::now() + TCP_RETRY_DELAY;
                }
            }
            return;
        }
        if Instant::now() < self.retry_at {
            return;
        }
        let (tx, rx) = mpsc::channel();
        let spawned = std::thread::Builder::new().name("mavlink-tcp-connect".into()).spawn(move || {
            let result = resolve(&target).and_then(|a| TcpStream::connect_timeout(&a, TCP_CONNECT_TIMEOUT));
            let _ = tx.send(result);
        });
        match spawned {
            Ok(_) => self.connecting = Some(rx),
            Err(_) => self.retry_at = Instant::now() + TCP_RETRY_DELAY,
        }
    }

    /// Drops a failed connection (and its half-sent bytes) and schedules a reconnect.
    fn lose(&mut self, e: &io::Error) {
        let target = self.target.as_deref().unwrap_or("accepted stream");
        tracing::error!("mavlink tcpout:{target}: connection lost ({e}); reconnecting");
        self.stream = None;
        self.outbox.pending.clear();
        self.stats.losses += 1;
        self.retry_at = Instant::now();
        self.failure_logged = false;
    }
}

impl MavTransport for TcpTransport {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.poll_connection();
        let Some(stream) = self.stream.as_mut() else {
            self.stats.dropped_bytes += bytes.len() as u64;
            return Ok(());
        };
        match self.outbox.send(stream, bytes) {
            Ok(dropped) => {
                self.stats.dropped_bytes += dropped as u64;
                Ok(())
            }
            Err(e) => {
                self.lose(&e);
                Err(e)
            }
        }
    }

    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize> {
        self.poll_connection();
        let Some(stream) = self.stream.as_mut() else { return Ok(0) };
        match read_available(stream, &mut self.chunk, out, max_bytes) {
            Ok(Some(n)) => Ok(n),
            Ok(None) => {
                let e = io::Error::new(io::ErrorKind::ConnectionAborted, "closed by the peer");
                self.lose(&e);
                Err(e)
            }
            Err(e) => {
                self.lose(&e);
                Err(e)
            }
        }
    }
}

/// A serial device (telemetry radio, or the autopilot's USB CDC port), 8N1,
/// no flow control, zero timeout so reads and writes never wait. A device
/// that fails (unplugged) is logged and reopened every second. Not tested
/// against hardware here (none is attached to the build machine): the tests
/// cover the connection-string parser and the error for a missing device.
pub struct SerialTransport {
    path: String,
    baud: u32,
    port: Option<Box<dyn serialport::SerialPort>>,
    retry_at: Instant,
    outbox: Outbox,
    chunk: Vec<u8>,
    stats: StreamStats,
}

fn open_serial(path: &str, baud: u32) -> io::Result<Box<dyn serialport::SerialPort>> {
    serialport::new(path, baud)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .timeout(Duration::ZERO)
        .open()
        .map_err(|e| {
            let kind = match e.kind() {
                serialport::ErrorKind::NoDevice => io::ErrorKind::NotFound,
                serialport::ErrorKind::InvalidInput => io::ErrorKind::InvalidInput,
                serialport::ErrorKind::Io(kind) => kind,
                serialport::ErrorKind::Unknown => io::ErrorKind::Other,
            };
            io::Error::new(kind, format!("serial device {path} at {baud} baud: {e}"))
        })
}

impl SerialTransport {
    /// Opens `path` at `baud`; a missing device is an error naming the path.
    pub fn open(path: &str, baud: u32) -> io::Result<SerialTransport> {
        let port = open_serial(path, baud)?;
        Ok(SerialTransport {
            path: path.to_string(),
            baud,
            port: Some(port),
            retry_at: Instant::now(),
            outbox: Outbox::default(),
            chunk: vec![0; 4096],
            stats: StreamStats { connects: 1, ..Default::default() },
        })
    }

    pub fn stats(&self) -> StreamStats {
        self.stats
    }

    fn poll_device(&mut self) {
        if self.port.is_some() || Instant::now() < self.retry_at {
            return;
        }
        match open_serial(&self.path, self.baud) {
            Ok(port) => {
                tracing::info!("mavlink serial:{}: reopened", self.path);
                self.port = Some(port);
                self.stats.connects += 1;
            }
            Err(_) => self.retry_at = Instant::now() + SERIAL_RETRY_DELAY,
        }
    }

    fn lose(&mut self, e: &io::Error) {
        tracing::error!(
            "mavlink serial:{}: device lost ({e}); reopening every {SERIAL_RETRY_DELAY:?}",
            self.path
        );
        self.port = None;
        self.outbox.pending.clear();
        self.stats.losses += 1;
        self.retry_at = Instant::now() + SERIAL_RETRY_DELAY;
    }
}

impl MavTransport for SerialTransport {
    fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.poll_device();
        let Some(port) = self.port.as_mut() else {
            self.stats.dropped_bytes += bytes.len() as u64;
            return Ok(());
        };
        match self.outbox.send(port.as_mut(), bytes) {
            Ok(dropped) => {
                self.stats.dropped_bytes += dropped as u64;
                Ok(())
            }
            Err(e) => {
                self.lose(&e);
                Err(e)
            }
        }
    }

    fn recv(&mut self, out: &mut Vec<u8>, max_bytes: usize) -> io::Result<usize> {
        self.poll_device();
        let Some(port) = self.port.as_mut() else { return Ok(0) };
        match read_available(port.as_mut(), &mut self.chunk, out, max_bytes) {
            Ok(Some(n)) => Ok(n),
            // A tty read of 0 with data expected: treat as nothing yet (not end of stream).
            Ok(None) => Ok(0),
            Err(e) => {
                self.lose(&e);
                Err(e)
            }
        }
    }
}

/// Why the live plant could not be made.
#[derive(Debug, thiserror::Error)]
pub enum LivePlantError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("pixhawk.connection {connection}: {source}")]
    Connection { connection: String, source: std::io::Error },
}

/// The plant a live vehicle drives for `config.plant`: as
/// [`lockstep_plant`] for `sim` and `px4-emu` (the emulator then runs in
/// the vehicle's own steps), and for `pixhawk` the backend on the link
/// `config.pixhawk.connection` names (UDP, TCP or serial: [`open_transport`]).
pub fn live_plant(config: &VehicleConfig, seed: u64) -> Result<Box<dyn PlantBackend>, LivePlantError> {
    Ok(match config.plant {
        PlantKind::Sim | PlantKind::Px4Emu => lockstep_plant(config, seed)?,
        PlantKind::Pixhawk => {
            config.validate()?;
            let key = load_signing_key(&config.pixhawk)?;
            let link = open_transport(&config.pixhawk.connection, key.as_ref()).map_err(|source| {
                LivePlantError::Connection { connection: config.pixhawk.connection.clone(), source }
            })?;
            Box::new(PixhawkBackend::new(config, link)?)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_serial_device_is_a_clear_error() {
        let path = "/dev/teleop-no-such-serial-device";
        let e = SerialTransport::open(path, 57600).err().expect("no such device");
        assert!(e.to_string().contains(path), "{e}");
        let e = open_transport(&format!("serial:{path}:57600"), None).err().expect("no such device");
        assert!(e.to_string().contains(path), "{e}");
        assert_eq!(e.kind(), io::ErrorKind::NotFound, "{e}");
    }

    /// A loopback TCP server takes frames whole and the client reconnects after the server drops it.
    #[test]
    fn tcp_reconnects_after_the_peer_closes() {
        let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        let mut client = TcpTransport::connect(&addr.to_string());
        let deadline = Instant::now() + Duration::from_secs(5);
        let accept = |l: &std::net::TcpListener| l.accept().unwrap().0;
        // The first send starts the (threaded) connect.
        client.send(b"x").unwrap();
        let first = accept(&listener);
        while !client.is_connected() {
            assert!(Instant::now() < deadline, "no connection");
            client.send(b"x").unwrap();
            std::thread::sleep(Duration::from_millis(1));
        }
        drop(first);
        let mut out = Vec::new();
        // The loss shows as one error; then a new connection is made.
        let mut errors = 0;
        let second = loop {
            assert!(Instant::now() < deadline, "no reconnection");
            if client.recv(&mut out, 100).is_err() {
                errors += 1;
            }
            if client.stats().connects == 2 {
                break accept(&listener);
            }
            std::thread::sleep(Duration::from_millis(1));
        };
        assert_eq!(errors, 1);
        assert_eq!(client.stats().losses, 1);
        client.send(b"hello").unwrap();
        let mut server = TcpTransport::from_stream(second).unwrap();
        let mut got = Vec::new();
        while got.len() < 5 {
            assert!(Instant::now() < deadline, "nothing received");
            server.recv(&mut got, 100).unwrap();
        }
        assert_eq!(got, b"hello");
    }

    /// `udpin:` on loopback: the first sender of a valid frame is answered;
    /// a second sender, valid frames and all, is neither delivered nor answered.
    #[test]
    fn udpin_locks_to_the_first_valid_sender_and_ignores_a_second() {
        use mavlink::dialects::common::{MavMessage, SYSTEM_TIME_DATA};
        use teleop_pixhawk::codec::encode_into;
        let mut link = UdpTransport::open("udpin:127.0.0.1:0", None).unwrap();
        let to = link.local_addr().unwrap();
        let first = UdpSocket::bind("127.0.0.1:0").unwrap();
        let second = UdpSocket::bind("127.0.0.1:0").unwrap();
        for s in [&first, &second] {
            s.set_read_timeout(Some(Duration::from_millis(200))).unwrap();
        }
        let frame = |time_boot_ms: u32| {
            let mut out = Vec::new();
            let header = mavlink::MavHeader { system_id: 1, component_id: 1, sequence: 0 };
            let m = MavMessage::SYSTEM_TIME(SYSTEM_TIME_DATA { time_unix_usec: 0, time_boot_ms });
            encode_into(&mut out, header, &m);
            out
        };
        let deadline = Instant::now() + Duration::from_secs(5);
        // Reads until `want` bytes were delivered or `dropped` datagrams were counted.
        let recv_until = |link: &mut UdpTransport, want: usize, dropped: u64| {
            let mut got = Vec::new();
            while got.len() < want || link.peer_lock_stats().foreign_datagrams < dropped {
                assert!(Instant::now() < deadline, "got {} bytes, {:?}", got.len(), link.peer_lock_stats());
                link.recv(&mut got, 1 << 16).unwrap();
                std::thread::sleep(Duration::from_millis(1));
            }
            got
        };
        // Nobody to answer yet: a send goes nowhere (and is no error).
        link.send(b"unheard").unwrap();
        assert_eq!(link.peer(), None);
        first.send_to(&frame(1), to).unwrap();
        assert_eq!(recv_until(&mut link, frame(1).len(), 0), frame(1));
        assert_eq!(link.peer(), Some(first.local_addr().unwrap()));
        second.send_to(&frame(2), to).unwrap();
        assert!(recv_until(&mut link, 0, 1).is_empty(), "the second sender's frame was delivered");
        // The peer is still heard, after the ignored datagram.
        first.send_to(&frame(3), to).unwrap();
        assert_eq!(recv_until(&mut link, frame(3).len(), 1), frame(3));
        assert_eq!(link.peer_lock_stats().foreign_datagrams, 1);
        // Answers go to the first sender only.
        link.send(b"answer").unwrap();
        let mut buf = [0u8; 64];
        let (n, from) = first.recv_from(&mut buf).unwrap();
        assert_eq!((&buf[..n], from), (&b"answer"[..], to));
        let e = second.recv_from(&mut buf).expect_err("the ignored sender got an answer");
        assert!(matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut), "{e}");
        // Through the boxed trait object too (what the backend holds).
        let boxed: Box<dyn MavTransport> = Box::new(link);
        assert_eq!(boxed.peer_lock_stats().foreign_datagrams, 1);
    }
}
