//! The one place every node opens its zenoh session (SPEC section 2,
//! "transport").
//!
//! Default layout on one machine, no router, no multicast: two networks that
//! only the netsim relay joins (section 2), each with the relay as its hub.
//!
//! | network | hub (listens)                       | other nodes (connect to) |
//! |---------|-------------------------------------|--------------------------|
//! | ground  | `teleop netsim`, [`GROUND_NETWORK_PORT`] 7450  | ground station, pilot, viewer |
//! | vehicle | `teleop netsim`, [`VEHICLE_NETWORK_PORT`] 7451 | every vehicle |
//!
//! (7447 is `zenohd`'s default and is avoided.) Peers that connect also
//! listen on an ephemeral loopback port ([`EPHEMERAL_LOOPBACK`]), so zenoh's
//! gossip scouting can mesh the nodes of one network directly (a pilot and
//! a station on the ground network, say) without a router. Without a relay
//! (direct link, no delay), the ground station takes the hub role of the
//! vehicle network: `--listen tcp/127.0.0.1:7451`.
//!
//! Several machines: the same nodes with explicit `--listen`/`--connect`
//! endpoints, or `--mode client --connect` to a `zenohd` router. Mutual
//! TLS (over QUIC) from a `teleop certs` directory with `--tls-dir`
//! ([`SessionConfig::tls`]), with the fleet's access control
//! ([`crate::acl`]); zenoh user/password authentication with `--auth-user`,
//! `--auth-password-file` and `--auth-dictionary` ([`UserPassword`]);
//! anything else (router settings, ...) goes in a zenoh JSON5 file given
//! with `--zenoh-config`.
//!
//! Precedence: the file (or zenoh's defaults) is the base; `--mode`, a
//! non-empty `--listen` and a non-empty `--connect` replace its values
//! (without a file, a plain peer given `--connect` alone listens on an
//! ephemeral loopback port, not on zenoh's every-interface default);
//! multicast scouting is set by `--multicast` alone (off unless given, even
//! over a file), so a default node never answers a stranger's scout.

use crate::error::{Context, LiveError, Result};
use crate::tls::{unix_now_s, TlsFiles};
use std::path::PathBuf;

/// Ground network hub port (the netsim relay's ground side listens on it).
pub const GROUND_NETWORK_PORT: u16 = 7450;
/// Vehicle network hub port (the netsim relay's vehicle side listens on it).
pub const VEHICLE_NETWORK_PORT: u16 = 7451;
/// A loopback listener on a port the OS picks.
pub const EPHEMERAL_LOOPBACK: &str = "tcp/127.0.0.1:0";

/// `tcp/127.0.0.1:{port}`.
pub fn loopback_endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// zenoh's node role (`mode` in its configuration).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum SessionMode {
    /// Talks to other peers directly; the embedded default, no router needed.
    #[default]
    Peer,
    /// Talks only through a router (`zenohd`) it connects to.
    Client,
    /// Routes for clients and peers (a hub for many nodes or machines).
    Router,
}

impl SessionMode {
    fn as_str(self) -> &'static str {
        match self {
            SessionMode::Peer => "peer",
            SessionMode::Client => "client",
            SessionMode::Router => "router",
        }
    }
}

/// Session settings as flags; `#[command(flatten)]` it into a subcommand.
/// Converted with [`SessionArgs::to_config`], opened by [`open_session`].
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct SessionArgs {
    /// zenoh mode: peer (no router needed) or client (through a router).
    /// Default: peer, or the --zenoh-config file's mode.
    #[arg(long, value_enum, value_name = "MODE")]
    pub mode: Option<SessionMode>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:7450; repeatable.
    /// Default: the node's role default (see `teleop <command> --help`);
    /// with --connect alone, an ephemeral loopback port.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Endpoint to connect to, e.g. tcp/192.168.1.10:7450; repeatable;
    /// peers retry in the background until it answers.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// zenoh JSON5 configuration file for anything else (TLS, router,
    /// access control); the flags above override its values.
    #[arg(long, value_name = "PATH")]
    pub zenoh_config: Option<PathBuf>,
    /// Turn on multicast scouting (discovery on the LAN). Default off: nodes
    /// find each other through --listen/--connect only.
    #[arg(long)]
    pub multicast: bool,
    /// TLS with mutual authentication, from a `teleop certs` directory:
    /// every endpoint is then quic/... (or tls/...), only peers holding a
    /// certificate of the same CA can open a session, plain TCP is refused,
    /// and the fleet's access control applies (`teleop acl`).
    #[arg(long, value_name = "DIR")]
    pub tls_dir: Option<PathBuf>,
    /// This node's certificate in --tls-dir (NAME.pem, NAME.key), and its
    /// identity in the fleet's access control. Default: the node's role:
    /// relay, ground, pilot, observer (list, echo) or vehicle-ID.
    #[arg(long, value_name = "NAME", requires = "tls_dir")]
    pub tls_name: Option<String>,
    #[command(flatten)]
    pub user_password: UserPasswordArgs,
}

/// zenoh user/password authentication, as flags (`transport/auth/usrpwd`).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct UserPasswordArgs {
    /// User name this node presents to the listeners it connects to
    /// (zenoh user/password authentication; with --auth-password-file).
    #[arg(long, value_name = "NAME", requires = "auth_password_file")]
    pub auth_user: Option<String>,
    /// File holding this node's password (one line; keep it mode 0600).
    #[arg(long, value_name = "PATH", requires = "auth_user")]
    pub auth_password_file: Option<PathBuf>,
    /// File of `user:password` lines: only peers presenting one of them may
    /// open a session on this node's listeners.
    #[arg(long, value_name = "PATH")]
    pub auth_dictionary: Option<PathBuf>,
}

impl UserPasswordArgs {
    /// The plain configuration these flags describe (`None`: none given).
    pub fn to_config(&self) -> Option<UserPassword> {
        let user = self.auth_user.clone().zip(self.auth_password_file.clone());
        (user.is_some() || self.auth_dictionary.is_some())
            .then(|| UserPassword { user, dictionary: self.auth_dictionary.clone() })
    }
}

/// zenoh user/password authentication of a session (issue 14): the user
/// name and password file this node presents, and the dictionary of those
/// it accepts on its listeners. Checked before zenoh sees them: a missing
/// or empty password file, a user name with a `:`, and a dictionary line
/// that is not `user:password` are refused with the file and line.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct UserPassword {
    pub user: Option<(String, PathBuf)>,
    pub dictionary: Option<PathBuf>,
}

impl UserPassword {
    fn apply(&self, config: &mut zenoh::Config) -> Result<()> {
        if let Some((user, password_file)) = &self.user {
            if user.is_empty() || user.contains(':') || user.contains(char::is_whitespace) {
                return Err(LiveError::refused(format!(
                    "--auth-user {user:?}: a user name is not empty and has no `:` or white space"
                )));
            }
            let text = crate::key_file::read_key_file(password_file).with_context(|| {
                format!("user/password: cannot read the password file {}", password_file.display())
            })?;
            let password = text.trim_end_matches(['\n', '\r']);
            if password.is_empty() || password.contains('\n') {
                return Err(LiveError::refused(format!(
                    "user/password: {} must hold one non-empty line, the password",
                    password_file.display()
                )));
            }
            insert(config, "transport/auth/usrpwd/user", &json(user)?)?;
            insert(config, "transport/auth/usrpwd/password", &json(password)?)?;
        }
        if let Some(dictionary) = &self.dictionary {
            let text = crate::key_file::read_key_file(dictionary).with_context(|| {
                format!("user/password: cannot read the dictionary {}", dictionary.display())
            })?;
            let mut users = 0;
            for (n, line) in text.lines().enumerate() {
                if line.trim().is_empty() {
                    continue;
                }
                match line.split_once(':') {
                    Some((user, password)) if !user.is_empty() && !password.is_empty() => users += 1,
                    _ => {
                        return Err(LiveError::refused(format!(
                            "user/password: {} line {}: expected user:password",
                            dictionary.display(),
                            n + 1
                        )))
                    }
                }
            }
            if users == 0 {
                return Err(LiveError::refused(format!(
                    "user/password: {} names no user: no peer could connect",
                    dictionary.display()
                )));
            }
            insert(config, "transport/auth/usrpwd/dictionary_file", &json(dictionary.to_string_lossy())?)?;
        }
        Ok(())
    }
}

impl SessionArgs {
    /// The plain configuration these flags describe.
    #[allow(dead_code)] // for the live nodes (ground, vehicle, in-process runtime)
    pub fn to_config(&self) -> SessionConfig {
        SessionConfig {
            mode: self.mode,
            listen: self.listen.clone(),
            connect: self.connect.clone(),
            zenoh_config: self.zenoh_config.clone(),
            multicast: self.multicast,
            tls: self.tls_dir.clone().map(|dir| TlsSource { dir, name: self.tls_name.clone(), role: None }),
            user_password: self.user_password.to_config(),
            no_listener: false,
        }
    }
}

/// Where a session's TLS files are: a `teleop certs` directory and the
/// node's name in it (`None`: the role's, see [`NodeRole::tls_name`]),
/// and the role whose access control the session applies (set by
/// [`SessionConfig::or_role_default`]; `None`: no access control).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsSource {
    pub dir: PathBuf,
    pub name: Option<String>,
    pub role: Option<NodeRole>,
}

/// Session settings for code that opens sessions itself (the in-process
/// live runtime opens several). Same meaning as [`SessionArgs`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SessionConfig {
    /// `None`: the file's mode, else peer.
    pub mode: Option<SessionMode>,
    /// Listen endpoints; empty: the file's, or zenoh's default (for a peer,
    /// a random port on every interface; [`SessionConfig::or_role_default`]
    /// fills in a loopback one instead).
    pub listen: Vec<String>,
    /// Connect endpoints; empty: the file's.
    pub connect: Vec<String>,
    /// Base zenoh JSON5 file.
    pub zenoh_config: Option<PathBuf>,
    /// Multicast scouting on (default off).
    pub multicast: bool,
    /// TLS with mutual authentication (`None`: plain TCP).
    pub tls: Option<TlsSource>,
    /// zenoh user/password authentication (`None`: none, or the file's).
    pub user_password: Option<UserPassword>,
    /// Listen nowhere: `listen` must be empty, and zenoh's own default for
    /// a peer (`tcp/[::]:0`) is not used either.
    pub no_listener: bool,
}

/// Who a node is on its network: its default endpoints (module docs), the
/// certificate it presents and the access control it applies
/// ([`crate::acl`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NodeRole {
    /// The netsim relay's ground-side session: listens on 7450.
    NetsimGroundSide,
    /// The netsim relay's vehicle-side session: listens on 7451.
    NetsimVehicleSide,
    /// A ground station: connects to 7450.
    Ground,
    /// A pilot (`teleop pilot`): connects to 7450.
    Pilot,
    /// A reader (`teleop list`, `teleop echo`): connects to 7450 unless told.
    Observer,
    /// Vehicle `id`: connects to 7451.
    Vehicle(teleop_protocol::VehicleId),
}

impl NodeRole {
    /// The certificate a node of this role presents unless told otherwise.
    pub fn tls_name(self) -> String {
        match self {
            NodeRole::NetsimGroundSide | NodeRole::NetsimVehicleSide => "relay".into(),
            NodeRole::Ground => "ground".into(),
            NodeRole::Pilot => "pilot".into(),
            NodeRole::Observer => "observer".into(),
            NodeRole::Vehicle(id) => crate::acl::vehicle_common_name(id),
        }
    }
}

impl SessionConfig {
    /// Listens on `endpoint` only.
    pub fn listening(endpoint: impl Into<String>) -> SessionConfig {
        SessionConfig { listen: vec![endpoint.into()], ..SessionConfig::default() }
    }

    /// Connects to `endpoint` and listens on an ephemeral loopback port (so
    /// gossip can mesh it with the other connectors).
    pub fn connecting(endpoint: impl Into<String>) -> SessionConfig {
        SessionConfig {
            listen: vec![EPHEMERAL_LOOPBACK.to_string()],
            connect: vec![endpoint.into()],
            ..SessionConfig::default()
        }
    }

    /// Connects to `endpoint` and listens nowhere, so gossip cannot mesh
    /// it with the other connectors: for the vehicles of an in-process run,
    /// which only the relay talks to. Listening, N of them meshed into N^2/2
    /// connections: 128 ran out of 20,000 file descriptors.
    pub fn connecting_only(endpoint: impl Into<String>) -> SessionConfig {
        SessionConfig { connect: vec![endpoint.into()], no_listener: true, ..SessionConfig::default() }
    }

    /// This configuration, or `role`'s default endpoints (module docs) if it
    /// names no endpoint and no file.
    pub fn or_role_default(mut self, role: NodeRole) -> SessionConfig {
        if let Some(tls) = self.tls.as_mut() {
            tls.name.get_or_insert_with(|| role.tls_name());
            tls.role = Some(role);
        }
        if self.zenoh_config.is_some() {
            return self;
        }
        if !self.listen.is_empty() || !self.connect.is_empty() {
            // Given only `--connect`, a plain peer listens where a connector
            // does by default, on an ephemeral loopback port, not where zenoh
            // would put a peer with no listen endpoint: a random port on
            // every interface, open to the whole network. (With TLS no
            // listener: `apply_tls`; a client listens nowhere anyway.)
            let plain_peer = self.tls.is_none() && matches!(self.mode, None | Some(SessionMode::Peer));
            if self.listen.is_empty() && !self.no_listener && plain_peer {
                self.listen = vec![EPHEMERAL_LOOPBACK.to_string()];
            }
            return self;
        }
        let defaults = match role {
            NodeRole::NetsimGroundSide => SessionConfig::listening(loopback_endpoint(GROUND_NETWORK_PORT)),
            NodeRole::NetsimVehicleSide => SessionConfig::listening(loopback_endpoint(VEHICLE_NETWORK_PORT)),
            NodeRole::Ground | NodeRole::Pilot | NodeRole::Observer => {
                SessionConfig::connecting(loopback_endpoint(GROUND_NETWORK_PORT))
            }
            NodeRole::Vehicle(_) => SessionConfig::connecting(loopback_endpoint(VEHICLE_NETWORK_PORT)),
        };
        // With TLS the same hosts and ports, over QUIC (TLS 1.3 inside;
        // see `apply_tls` for why not TLS over TCP).
        let scheme = |endpoints: Vec<String>| -> Vec<String> {
            match &self.tls {
                Some(_) => endpoints.into_iter().map(|e| e.replacen("tcp/", "quic/", 1)).collect(),
                None => endpoints,
            }
        };
        SessionConfig { listen: scheme(defaults.listen), connect: scheme(defaults.connect), ..self }
    }

    /// The zenoh configuration (precedence in the module docs).
    pub fn to_zenoh_config(&self) -> Result<zenoh::Config> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .with_context(|| format!("reading zenoh configuration {}", path.display()))?,
            None => zenoh::Config::default(),
        };
        let mode = match (self.mode, &self.zenoh_config) {
            (Some(mode), _) => Some(mode),
            (None, None) => Some(SessionMode::Peer),
            (None, Some(_)) => None,
        };
        if let Some(mode) = mode {
            insert(&mut config, "mode", &json(mode.as_str())?)?;
        }
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", &json(&self.listen)?)?;
        } else if self.no_listener {
            insert(&mut config, "listen/endpoints", "[]")?;
        }
        if !self.connect.is_empty() {
            insert(&mut config, "connect/endpoints", &json(&self.connect)?)?;
        }
        insert(&mut config, "scouting/multicast/enabled", if self.multicast { "true" } else { "false" })?;
        // Control traffic is express (one batch per message) and dropped
        // after `wait_before_drop` (1 ms) when its priority queue has no free
        // batch. zenoh's 2 batches per queue lose a third of 1 kHz states on a
        // VM whose transmit task is late by a few ms; 16 (the most zenoh
        // allows) rides out 16 ms. Only where the file left zenoh's default.
        for priority in CONTROL_QUEUES {
            let key = format!("transport/link/tx/queue/size/{priority}");
            if config.get_json(&key).ok().as_deref() == Some(ZENOH_DEFAULT_QUEUE_SIZE) {
                insert(&mut config, &key, CONTROL_QUEUE_SIZE)?;
            }
        }
        if let Some(tls) = &self.tls {
            self.apply_tls(&mut config, tls)?;
        }
        if let Some(user_password) = &self.user_password {
            user_password.apply(&mut config)?;
        }
        // Input bound, again only where the file left zenoh's default.
        let key = "transport/link/rx/max_message_size";
        if config.get_json(key).ok().as_deref() == Some(ZENOH_DEFAULT_MAX_MESSAGE_SIZE) {
            insert(&mut config, key, MAX_MESSAGE_SIZE)?;
        }
        Ok(config)
    }
}

impl SessionConfig {
    /// TLS with mutual authentication on every link, and nothing else: the
    /// files checked first (missing, expired, mismatched: refused here with
    /// the reason), every endpoint `quic/` or `tls/`, the other protocols
    /// refused. QUIC is the default: zenoh 1.10's TLS-over-TCP link reads
    /// and writes one rustls stream from two tasks at once (zenoh issue
    /// #2557), and under teleop's traffic both ways it drops the link every
    /// second or two (measured: the vehicle's liveliness flapped and it fell
    /// into its failsafe); over QUIC the same flight held. `tls/` endpoints
    /// are still accepted, with a warning.
    fn apply_tls(&self, config: &mut zenoh::Config, tls: &TlsSource) -> Result<()> {
        let Some(name) = tls.name.as_deref() else {
            return Err(LiveError::refused(format!(
                "--tls-dir {} needs --tls-name: which node's certificate to present",
                tls.dir.display()
            )));
        };
        let files = TlsFiles::in_dir(&tls.dir, name);
        files.check(unix_now_s())?;
        let secure = |e: &&String| e.starts_with("tls/") || e.starts_with("quic/");
        if let Some(plain) = self.listen.iter().chain(&self.connect).find(|e| !secure(e)) {
            return Err(LiveError::refused(format!(
                "endpoint {plain} is not TLS: with --tls-dir every endpoint is quic/HOST:PORT (or tls/HOST:PORT)"
            )));
        }
        if let Some(tcp) = self.listen.iter().chain(&self.connect).find(|e| e.starts_with("tls/")) {
            tracing::warn!(
                endpoint = %tcp,
                "TLS over TCP drops its link under traffic both ways in zenoh 1.10 (zenoh issue #2557); use quic/"
            );
        }
        if self.listen.is_empty() && self.zenoh_config.is_none() {
            // Not zenoh's default plain-TCP listener.
            insert(config, "listen/endpoints", "[]")?;
        }
        let path = |p: &std::path::Path| json(p.to_string_lossy());
        insert(config, "transport/link/tls/root_ca_certificate", &path(&files.ca)?)?;
        insert(config, "transport/link/tls/listen_certificate", &path(&files.cert)?)?;
        insert(config, "transport/link/tls/listen_private_key", &path(&files.key)?)?;
        insert(config, "transport/link/tls/connect_certificate", &path(&files.cert)?)?;
        insert(config, "transport/link/tls/connect_private_key", &path(&files.key)?)?;
        insert(config, "transport/link/tls/enable_mtls", "true")?;
        insert(config, "transport/link/protocols", "[\"quic\", \"tls\"]")?;
        // The fleet's access control (crate::acl), unless the file has its own.
        let file_has_acl = config.get_json("access_control/enabled").ok().as_deref() == Some("true");
        match tls.role {
            Some(role) if !file_has_acl => {
                let fleet = crate::acl::Fleet::in_dir(&tls.dir)?;
                if !fleet.unknown.is_empty() {
                    tracing::warn!(
                        names = ?fleet.unknown,
                        "access control: certificates whose names have no rights (see `teleop acl`)"
                    );
                }
                let acl = crate::acl::access_control(role, name, &fleet)?;
                insert(config, "access_control", &acl.to_string())
            }
            _ => Ok(()),
        }
    }
}

/// The priority queues of link traffic (`crate::relay::data_priority`:
/// commands and pings real-time, states and pongs interactive-high).
const CONTROL_QUEUES: [&str; 2] = ["real_time", "interactive_high"];
const ZENOH_DEFAULT_QUEUE_SIZE: &str = "2";
const CONTROL_QUEUE_SIZE: &str = "16";
/// zenoh's default largest message a session reassembles: 1 GiB.
const ZENOH_DEFAULT_MAX_MESSAGE_SIZE: &str = "1073741824";
/// The largest message a teleop session reassembles (issue 14): 64 KiB,
/// far above teleop's largest packet (1,056 bytes) and zenoh's own
/// declarations, so a stranger's 50 MB put is dropped by the receiving
/// session's transport instead of being buffered.
const MAX_MESSAGE_SIZE: &str = "65536";

/// `value` as the JSON text zenoh's configuration takes.
fn json(value: impl serde::Serialize) -> Result<String> {
    serde_json::to_string(&value).context("writing a zenoh configuration value")
}

fn insert(config: &mut zenoh::Config, key: &str, value: &str) -> Result<()> {
    config.insert_json5(key, value).with_context(|| format!("zenoh configuration {key} = {value}"))
}

/// Opens the session the flags describe (no role defaults applied: call
/// `args.to_config().or_role_default(..)` and [`open_session_with`] for
/// those).
#[allow(dead_code)] // for the live nodes (ground, vehicle, in-process runtime)
pub async fn open_session(args: &SessionArgs) -> Result<zenoh::Session> {
    open_session_with(&args.to_config()).await
}

/// Opens a session from a plain configuration. A listen endpoint already
/// in use fails here; a connect endpoint nobody answers does not (a peer
/// retries in the background), a client's does.
pub async fn open_session_with(config: &SessionConfig) -> Result<zenoh::Session> {
    let zenoh_config = config.to_zenoh_config()?;
    zenoh::open(zenoh_config).await.with_context(|| {
        format!("opening the zenoh session (listen {:?}, connect {:?})", config.listen, config.connect)
    })
}

/// A loopback TCP port free at the time of the call, for in-process runs
/// and tests that need a listener's port before zenoh opens it (zenoh's
/// stable API cannot read back the port of a `:0` listener).
///
/// Taken from the band just below the kernel's ephemeral range
/// ([`fixed_port_band`]), walking it from a per-process start, so that
/// between this call and the listener's bind no outgoing connection and no
/// `:0` listener (both take ephemeral ports) can take it, and no two calls
/// in one process return the same port. A `:0` port, the fallback, was
/// taken that way: a fleet bench's relay once found its port in use. Another
/// process binding the same port explicitly in between still makes the
/// subsequent open fail loudly.
#[allow(dead_code)] // for the live nodes (ground, vehicle, in-process runtime)
pub fn free_loopback_port() -> Result<u16> {
    use std::sync::atomic::{AtomicU32, Ordering};
    use std::sync::OnceLock;
    static START: OnceLock<u32> = OnceLock::new();
    static TAKEN: AtomicU32 = AtomicU32::new(0);
    if let Some((low, high)) = fixed_port_band() {
        let span = u32::from(high - low);
        let start = *START.get_or_init(|| {
            let nanos = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.subsec_nanos())
                .unwrap_or(0);
            (std::process::id().wrapping_mul(2_654_435_761) ^ nanos) % span
        });
        for _ in 0..FREE_PORT_TRIES {
            let offset = TAKEN.fetch_add(1, Ordering::Relaxed);
            let port = low + (start.wrapping_add(offset) % span) as u16;
            if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
                return Ok(port);
            }
        }
    }
    let listener = std::net::TcpListener::bind("127.0.0.1:0").context("binding a loopback port")?;
    Ok(listener.local_addr().context("reading a loopback port")?.port())
}

/// Ports [`free_loopback_port`] tries before it falls back to `:0`.
const FREE_PORT_TRIES: usize = 512;

/// Width of the band below the ephemeral range that
/// [`free_loopback_port`] takes ports from.
const FIXED_PORT_BAND: u16 = 8192;

/// The ports `[low, high)` just below the kernel's ephemeral range
/// (`/proc/sys/net/ipv4/ip_local_port_range`, 32768 by default), above the
/// well-known and registered ports most services use; `None` where the
/// range cannot be read or leaves no room (then `:0` it is).
fn fixed_port_band() -> Option<(u16, u16)> {
    let text = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range").ok()?;
    let ephemeral_low: u16 = text.split_whitespace().next()?.parse().ok()?;
    let low = ephemeral_low.checked_sub(FIXED_PORT_BAND)?;
    (low >= 10_000).then_some((low, ephemeral_low))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn json(config: &zenoh::Config, key: &str) -> String {
        config.get_json(key).unwrap()
    }

    #[test]
    fn a_connector_only_listens_nowhere_and_a_connector_on_loopback() {
        let only = SessionConfig::connecting_only("tcp/127.0.0.1:7451").to_zenoh_config().unwrap();
        assert_eq!(json(&only, "listen/endpoints"), "[]");
        assert_eq!(json(&only, "connect/endpoints"), r#"["tcp/127.0.0.1:7451"]"#);
        let meshing = SessionConfig::connecting("tcp/127.0.0.1:7451").to_zenoh_config().unwrap();
        assert_eq!(json(&meshing, "listen/endpoints"), format!(r#"["{EPHEMERAL_LOOPBACK}"]"#));
        // An empty `listen` without the flag leaves zenoh's default.
        let default = zenoh::Config::default();
        let plain = SessionConfig::default().to_zenoh_config().unwrap();
        assert_eq!(json(&plain, "listen/endpoints"), json(&default, "listen/endpoints"));
    }

    #[test]
    fn free_ports_are_distinct_and_outside_the_ephemeral_range() {
        let ports: Vec<u16> = (0..64).map(|_| free_loopback_port().unwrap()).collect();
        let distinct: std::collections::BTreeSet<u16> = ports.iter().copied().collect();
        assert_eq!(distinct.len(), ports.len(), "a port was handed out twice: {ports:?}");
        if let Some((low, high)) = fixed_port_band() {
            assert!(ports.iter().all(|p| (low..high).contains(p)), "{ports:?} not all in [{low}, {high})");
        }
        // Each is bindable right after the call.
        let port = free_loopback_port().unwrap();
        assert!(std::net::TcpListener::bind(("127.0.0.1", port)).is_ok());
    }

    #[test]
    fn defaults_are_peer_without_multicast() {
        let config = SessionConfig::default().to_zenoh_config().unwrap();
        assert_eq!(json(&config, "mode"), "\"peer\"");
        assert_eq!(json(&config, "scouting/multicast/enabled"), "false");
        // Control queues deepened, the others left at zenoh's default.
        assert_eq!(json(&config, "transport/link/tx/queue/size/real_time"), CONTROL_QUEUE_SIZE);
        assert_eq!(json(&config, "transport/link/tx/queue/size/interactive_high"), CONTROL_QUEUE_SIZE);
        assert_eq!(json(&config, "transport/link/tx/queue/size/data"), ZENOH_DEFAULT_QUEUE_SIZE);
    }

    #[test]
    fn role_defaults_pair_each_hub_with_its_connectors() {
        let hub = SessionConfig::default().or_role_default(NodeRole::NetsimGroundSide);
        let station = SessionConfig::default().or_role_default(NodeRole::Ground);
        assert_eq!(hub.listen, vec!["tcp/127.0.0.1:7450"]);
        assert_eq!(station.connect, hub.listen);
        let vehicle = SessionConfig::default().or_role_default(NodeRole::Vehicle(1));
        assert_eq!(vehicle.connect, vec!["tcp/127.0.0.1:7451"]);
        // Explicit endpoints win.
        let explicit = SessionConfig::listening("tcp/0.0.0.0:9000").or_role_default(NodeRole::Vehicle(1));
        assert_eq!(explicit.listen, vec!["tcp/0.0.0.0:9000"]);
        assert!(explicit.connect.is_empty());
    }

    #[test]
    fn a_peer_given_only_connect_listens_on_loopback_not_on_every_interface() {
        let connect =
            || SessionConfig { connect: vec!["tcp/10.0.0.2:7451".into()], ..SessionConfig::default() };
        let peer = connect().or_role_default(NodeRole::Vehicle(1));
        assert_eq!(peer.listen, vec![EPHEMERAL_LOOPBACK]);
        assert_eq!(peer.connect, vec!["tcp/10.0.0.2:7451"]);
        assert_eq!(json(&peer.to_zenoh_config().unwrap(), "listen/endpoints"), r#"["tcp/127.0.0.1:0"]"#);
        // Without the role default, zenoh's would listen on every interface:
        // what this guards against.
        assert!(json(&connect().to_zenoh_config().unwrap(), "listen/endpoints").contains("tcp/[::]:0"));
        // A client, a node with a zenoh file and a node that listens
        // nowhere are left as they are.
        let client =
            SessionConfig { mode: Some(SessionMode::Client), ..connect() }.or_role_default(NodeRole::Ground);
        assert!(client.listen.is_empty());
        let file = SessionConfig { zenoh_config: Some("z.json5".into()), ..connect() }
            .or_role_default(NodeRole::Ground);
        assert!(file.listen.is_empty());
        let nowhere =
            SessionConfig::connecting_only("tcp/10.0.0.2:7451").or_role_default(NodeRole::Vehicle(1));
        assert!(nowhere.listen.is_empty());
    }

    #[test]
    fn endpoints_and_mode_reach_the_zenoh_config() {
        let config = SessionConfig {
            mode: Some(SessionMode::Client),
            connect: vec!["tcp/10.0.0.2:7450".into()],
            multicast: true,
            ..SessionConfig::default()
        }
        .to_zenoh_config()
        .unwrap();
        assert_eq!(json(&config, "mode"), "\"client\"");
        assert_eq!(json(&config, "connect/endpoints"), "[\"tcp/10.0.0.2:7450\"]");
        assert_eq!(json(&config, "scouting/multicast/enabled"), "true");
        let bad = SessionConfig::listening("nonsense").to_zenoh_config();
        assert!(bad.is_err(), "an endpoint without a protocol is refused");
        assert_eq!(json(&config, "transport/link/rx/max_message_size"), MAX_MESSAGE_SIZE);
    }

    /// Issue 14: a teleop session drops a message larger than 64 KiB on
    /// receipt (zenoh's reassembly bound) and keeps delivering normal ones.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_teleop_session_drops_messages_over_its_size_bound() {
        let port = free_loopback_port().unwrap();
        let listener = open_session_with(&SessionConfig::listening(loopback_endpoint(port))).await.unwrap();
        let sender = open_session_with(&SessionConfig::connecting(loopback_endpoint(port))).await.unwrap();
        let sub = listener.declare_subscriber("teleop/test/size").await.unwrap();
        // Until the subscription has propagated, small probes.
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(5);
        loop {
            assert!(std::time::Instant::now() < deadline, "no route within 5 s");
            sender.put("teleop/test/size", vec![1u8]).await.unwrap();
            if tokio::time::timeout(std::time::Duration::from_millis(100), sub.recv_async()).await.is_ok() {
                break;
            }
        }
        while sub.try_recv().ok().flatten().is_some() {}
        let bound: usize = MAX_MESSAGE_SIZE.parse().unwrap();
        sender.put("teleop/test/size", vec![2u8; 5_000_000]).await.unwrap();
        sender.put("teleop/test/size", vec![3u8; bound / 2]).await.unwrap();
        let got =
            tokio::time::timeout(std::time::Duration::from_secs(3), sub.recv_async()).await.unwrap().unwrap();
        assert_eq!(got.payload().len(), bound / 2, "the 5 MB message must not arrive");
        let more = tokio::time::timeout(std::time::Duration::from_millis(300), sub.recv_async()).await;
        assert!(more.is_err(), "something else arrived");
    }
}
