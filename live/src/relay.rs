//! The live netsim relay (SPEC section 2): a bridge between two zenoh
//! networks that are *not* connected to each other, the ground side and the
//! vehicle side, with one [`DelayLine`] per direction in between.
//!
//! * Forward (ground -> vehicle): the relay subscribes on the ground session
//!   to `keys_in_direction(Forward)` (`teleop/v/*/cmd`, `teleop/v/*/ping`)
//!   and republishes on the vehicle session.
//! * Backward (vehicle -> ground): `teleop/v/*/state`, `info`, `pong`, the
//!   other way.
//!
//! Each sample's payload is pushed, as received (a cheap reference-counted
//! [`ZBytes`], no copy), into that direction's delay line and republished
//! byte for byte under the same key, with the same encoding and attachment,
//! when the line lets it out. The delay-line core stays clock-free: the relay maps wall
//! clock to [`Time`] with one monotonic [`Instant`] taken at start (`now =
//! start.elapsed()`), and one delivery thread per direction sleeps on a
//! condvar until the line's `next_ready_time()` or until a new packet
//! arrives (liveliness and statistics are tokio tasks).
//!
//! Liveliness: vehicle tokens (`teleop/alive/v/{id}`) cross from the vehicle
//! side to the ground side. When a token appears on the vehicle side the
//! relay declares a mirror token with the same key on the ground side, and
//! undeclares it when the original goes (or when the relay stops). Tokens
//! are presence, not data: they cross immediately, outside the delay line
//! and its impairments (a lost link is seen by the ground through missing
//! state, not through liveliness). Ground tokens do not cross. The relay
//! declares its own token, `teleop/alive/netsim/{name}`, on both sides.
//!
//! Statistics: every `stats_interval_s` each direction's
//! [`LinkStatsReport`] is logged with `tracing` fields and published, as
//! `Message::LinkStats` (sources `NetsimForward` / `NetsimBackward`,
//! envelope vehicle id 0: the relay is not per vehicle) encoded with
//! `teleop_protocol::encode`, on `netsim_stats_key(name)` on both sides.
//! [`Relay::stats`] gives the same figures to the caller at any time.
//!
//! Timing: the delivery thread never wakes early, and late by the
//! condvar's wake-up latency (tens of microseconds on Linux; tokio's timer
//! would round every sleep up to its 1 ms tick) plus the zenoh hops; see
//! `benches/relay.rs` for the figures.

use crate::sched::{set_this_threads_priority, LoopPriority};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering as AtomicOrdering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use teleop_netsim::{ConfigError, DelayLine, LinkStatsReport, NetsimConfig};
use teleop_protocol::keys::{self, Direction};
use teleop_protocol::{encode, Envelope, LinkStats, Message, StatsSource, Time};
use tokio::sync::watch;
use tokio::task::JoinHandle;
use zenoh::bytes::{Encoding, ZBytes};
use zenoh::key_expr::KeyExpr;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

/// Most distinct keys a direction keeps a declared publisher for; packets on
/// further keys are still relayed, with a one-off `Session::put` of the
/// same QoS, so a flood of vehicle ids cannot grow the relay without bound.
pub const MAX_DECLARED_PUBLISHERS: usize = 4096;

/// Relay settings other than the link impairments (those are
/// [`NetsimConfig`]). Embedded as the relay's own section of a scenario or
/// of the `teleop netsim` TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RelayConfig {
    /// Relay name, the `{name}` of `teleop/netsim/{name}/stats`: one
    /// key-expression chunk (no `/`, `*`, `$`, `?`, `#`, not empty).
    /// Default `"netsim"`.
    pub name: String,
    /// Run seed; the forward line uses it, the backward line a seed derived
    /// from it (`NetsimConfig::build_lines`). Default 0.
    pub seed: u64,
    /// Period of the statistics log line and `LinkStats` publication,
    /// seconds, finite and > 0. Default 1.0.
    pub stats_interval_s: f64,
    /// Largest payload relayed, bytes (issue 14): a larger one is dropped
    /// on receipt, before it is queued, and counted (`oversized`, the
    /// published statistics' `rejected`), so a stranger's 50 MB puts cannot
    /// grow the relay. At least 1. Default
    /// [`teleop_protocol::codec::MAX_PACKET_LEN`] (1,056: the largest
    /// packet teleop sends, a signed command).
    pub max_payload_bytes: usize,
    /// Most vehicle liveliness tokens mirrored on the ground side at once
    /// (issue 14): further ones are refused and counted
    /// (`RelayStats::mirror_refused`), so a flood of tokens on the vehicle
    /// side cannot grow the relay or the ground's view. Only keys of the
    /// form `teleop/alive/v/{id}` are mirrored at all. At least 1. Default
    /// 1,024.
    pub max_mirrored_tokens: usize,
    /// Scheduling of the two delivery threads: 0 the system's normal
    /// time-sharing, 1 to 99 real-time FIFO at that priority, which also
    /// removes the kernel's timer slack from their timed waits (a normal
    /// thread's wait ran hundreds of microseconds over; `benches/relay.rs`).
    /// Refused without CAP_SYS_NICE or an rtprio limit: the threads then
    /// run at normal priority and a warning says so. Default 10
    /// ([`LoopPriority::DEFAULT_LEVEL`], the nodes' control loops').
    pub delivery_priority: u8,
}

impl Default for RelayConfig {
    fn default() -> Self {
        RelayConfig {
            name: "netsim".to_string(),
            seed: 0,
            stats_interval_s: 1.0,
            max_payload_bytes: teleop_protocol::codec::MAX_PACKET_LEN,
            max_mirrored_tokens: 1024,
            delivery_priority: LoopPriority::DEFAULT_LEVEL,
        }
    }
}

impl RelayConfig {
    /// Checks every field; the error names the field (`stats_interval_s`).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.name.is_empty() || self.name.contains(['/', '*', '$', '?', '#']) {
            return Err(ConfigError::invalid(
                "name",
                format!("must be one non-empty key-expression chunk (no / * $ ? #), got \"{}\"", self.name),
            ));
        }
        if !(self.stats_interval_s.is_finite() && self.stats_interval_s > 0.0) {
            return Err(ConfigError::invalid(
                "stats_interval_s",
                format!("must be finite and > 0, got {}", self.stats_interval_s),
            ));
        }
        if self.max_payload_bytes == 0 {
            return Err(ConfigError::invalid("max_payload_bytes", "must be at least 1, got 0"));
        }
        if self.max_mirrored_tokens == 0 {
            return Err(ConfigError::invalid("max_mirrored_tokens", "must be at least 1, got 0"));
        }
        if self.delivery_priority > 99 {
            return Err(ConfigError::invalid(
                "delivery_priority",
                format!("must be 0 (normal) or a real-time priority 1 to 99, got {}", self.delivery_priority),
            ));
        }
        Ok(())
    }
}

/// Reads the relay's link file (the TOML of [`NetsimConfig`]: `[forward]`,
/// `[backward]`, as a scenario's `[netsim]` section), makes relative
/// `table_path`s relative to the file's directory, and validates it.
pub fn load_netsim_config(path: &Path) -> Result<NetsimConfig, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError::Parse(format!("could not read {}: {e}", path.display())))?;
    let mut config: NetsimConfig =
        toml::from_str(&text).map_err(|e| ConfigError::Parse(format!("{}: {e}", path.display())))?;
    config.resolve_paths(path.parent().unwrap_or(Path::new(".")));
    config.validate()?;
    Ok(config)
}

/// The text of a link file for `config` (what [`load_netsim_config`] reads),
/// so a scenario's resolved `[netsim]` can be handed to a relay process.
pub fn netsim_config_to_toml(config: &NetsimConfig) -> Result<String, ConfigError> {
    toml::to_string(config).map_err(|e| ConfigError::Parse(format!("writing the link file: {e}")))
}

/// Why the relay could not start.
#[derive(Debug, thiserror::Error)]
pub enum RelayError {
    /// A refused relay or link configuration (the field path is in it).
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A zenoh declaration failed (`what` says which).
    #[error("zenoh: could not {what}: {message}")]
    Zenoh { what: String, message: String },
    /// The operating system refused a delivery thread.
    #[error("could not start a delivery thread: {0}")]
    Thread(String),
    /// The operating system's random source failed (the probe's nonce).
    #[error("the operating system's random source failed: {0}")]
    Random(String),
}

fn zenoh_error(what: impl Into<String>, error: zenoh::Error) -> RelayError {
    RelayError::Zenoh { what: what.into(), message: error.to_string() }
}

/// One direction's figures.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DirectionStats {
    /// The delay line's cumulative statistics.
    pub link: LinkStatsReport,
    /// Copies handed to zenoh on the far side.
    pub republished: u64,
    /// Copies zenoh refused to publish (logged at `warn`).
    pub publish_failures: u64,
    /// Payloads over `max_payload_bytes`, dropped on receipt.
    pub oversized: u64,
}

/// Both directions plus liveliness, as of the call.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RelayStats {
    /// Ground to vehicle.
    pub forward: DirectionStats,
    /// Vehicle to ground.
    pub backward: DirectionStats,
    /// Vehicle liveliness tokens currently mirrored on the ground side.
    pub mirrored_tokens: usize,
    /// Vehicle-side tokens not mirrored: over `max_mirrored_tokens`, or
    /// not a vehicle's key.
    pub mirror_refused: u64,
}

/// What travels through a delay line: the sample as received.
#[derive(Debug, Clone)]
struct RelayPacket {
    key: KeyExpr<'static>,
    payload: ZBytes,
    encoding: Encoding,
    attachment: Option<ZBytes>,
}

/// The delay line and the stop flag, under one lock.
struct LaneState {
    line: DelayLine<RelayPacket>,
    stopped: bool,
    /// What the delivery thread sleeps for: `None` while it works (it
    /// re-reads the line before it sleeps again), `Some(None)` until a push,
    /// `Some(Some(t))` until line time `t`. A push wakes it only when the
    /// line's next due time comes before that: with a delay, each packet is
    /// due after those already in flight, so most pushes need no wake-up
    /// (one futex call and a context switch saved per packet).
    sleeping_until: Option<Option<Time>>,
}

/// State one direction shares between its subscriber callback (zenoh's
/// threads) and its delivery thread.
struct Lane {
    state: Mutex<LaneState>,
    /// Signalled on a push due before the delivery thread would wake
    /// ([`LaneState::sleeping_until`]) and on stop, so it re-reads
    /// `next_ready_time`.
    wake: Condvar,
    republished: AtomicU64,
    publish_failures: AtomicU64,
    oversized: AtomicU64,
    max_payload_bytes: usize,
}

impl Lane {
    /// The state, even if a panicking thread poisoned the lock (it is still
    /// consistent: every mutation is a single call).
    fn lock(&self) -> MutexGuard<'_, LaneState> {
        self.state.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    fn stats(&self) -> DirectionStats {
        DirectionStats {
            link: self.lock().line.stats(),
            republished: self.republished.load(AtomicOrdering::Relaxed),
            publish_failures: self.publish_failures.load(AtomicOrdering::Relaxed),
            oversized: self.oversized.load(AtomicOrdering::Relaxed),
        }
    }

    fn stop(&self) {
        self.lock().stopped = true;
        self.wake.notify_all();
    }
}

/// Whether this process batches link traffic (zenoh's adaptive batching)
/// instead of sending it `express` (each sample its own write). Off by
/// default; `teleop --link-batching` turns it on for the process and the
/// children it spawns. Process-wide, like the log level: it is a
/// deployment's choice of the transport, the same for every session the
/// process opens.
///
/// Batching holds a sample only under back-pressure (at most 1 ms) and
/// took a fleet of three processes from 8 to 32 vehicles at 500 Hz
/// (`teleop bench fleet`, 59 against 37 ms of CPU per second per vehicle at
/// 32, session 16); with the routing fixes of session 20, 128 against 32
/// (6.5 against 32 ms/s per vehicle at 128 and 32). Express stays the
/// default: with batching the spawned run's agreement with lockstep
/// (`tests/spawn_run.rs`) failed 2 runs of 8 in session 17 (the y settling
/// 1.6 s late), and 0 of 5 with express: a single vehicle's timing comes
/// first. Session 20's 10 batched spawned runs by hand all settled within
/// 0.03 s of lockstep, but the suite has not flown batched
/// (docs/performance.md).
static LINK_BATCHING: AtomicBool = AtomicBool::new(false);

/// Turns link batching on or off for this process (see `LINK_BATCHING`);
/// publishers declared afterwards follow it.
pub fn set_link_batching(on: bool) {
    LINK_BATCHING.store(on, AtomicOrdering::Relaxed);
}

/// Whether this process batches link traffic (see `LINK_BATCHING`).
pub fn link_batching() -> bool {
    LINK_BATCHING.load(AtomicOrdering::Relaxed)
}

/// Link traffic's `express` flag: the opposite of [`link_batching`].
pub fn link_express() -> bool {
    !link_batching()
}

/// Publisher QoS of relayed traffic, chosen on purpose:
/// * priority: forward (commands, pings) `RealTime`, the highest data
///   priority, since a command acts on the vehicle; backward (state, info,
///   pongs) `InteractiveHigh`, just below. Pings share the forward priority
///   and pongs the backward one, so clock probes see the queueing of the
///   traffic they are meant to measure.
/// * `express` (no batching; each sample is sent at once: latency over
///   throughput) unless the process batches ([`link_batching`]).
/// * congestion control `Drop`: stale control data must never block newer
///   data; a sample that finds a full queue is dropped, as on a real link.
///
/// The ground and vehicle nodes publish with the same QoS
/// ([`declare_link_publisher`]), so this is the one place it is chosen.
pub fn data_priority(direction: Direction) -> Priority {
    match direction {
        Direction::Forward => Priority::RealTime,
        _ => Priority::InteractiveHigh,
    }
}

/// A publisher for link traffic on `key` in `direction`, with the QoS above.
pub async fn declare_link_publisher(
    session: &Session,
    key: String,
    direction: Direction,
) -> zenoh::Result<Publisher<'static>> {
    session
        .declare_publisher(key)
        .priority(data_priority(direction))
        .express(link_express())
        .congestion_control(CongestionControl::Drop)
        .await
}

/// Statistics are informative and periodic: `Data` priority, batched,
/// dropped under congestion (the next report supersedes a lost one).
const STATS_PRIORITY: Priority = Priority::Data;

/// Wall clock -> line clock: time since the relay's start `Instant`.
fn line_time(start: Instant) -> Time {
    Time::from_nanos(i64::try_from(start.elapsed().as_nanos()).unwrap_or(i64::MAX))
}

/// How long from line time `now` until `at` (zero if `at` has passed).
fn wait_until(now: Time, at: Time) -> Duration {
    Duration::from_nanos(u64::try_from(at.saturating_sub(now).as_nanos()).unwrap_or(0))
}

/// A running relay. Stop it with [`Relay::stop`]; dropping it without
/// stopping also ends its threads and tasks (without waiting for them) and
/// undeclares its subscribers, but gives no final statistics.
pub struct Relay {
    forward: Arc<Lane>,
    backward: Arc<Lane>,
    mirrored_tokens: Arc<AtomicUsize>,
    mirror_refused: Arc<AtomicU64>,
    cancel: watch::Sender<bool>,
    tasks: Vec<JoinHandle<()>>,
    threads: Vec<std::thread::JoinHandle<()>>,
    subscribers: Vec<Subscriber<()>>,
    stats_publishers: Arc<Vec<Publisher<'static>>>,
    name: String,
    start: Instant,
    /// The relay's own liveliness tokens, one per side (`teleop list`),
    /// undeclared when the relay is dropped; and the ground side's probe
    /// token ([`Relay::networks_joined`]).
    _alive: [LivelinessToken; 3],
    /// Turns true when the vehicle side sees the ground side's probe.
    joined: watch::Receiver<bool>,
    /// Held so the sessions outlive the tasks (the final report is
    /// published after they end; a session closes with its last handle).
    _sessions: [Session; 2],
}

impl Relay {
    /// Validates both configurations, builds the two delay lines from
    /// `config.seed`, declares the subscriptions and spawns the delivery,
    /// liveliness and statistics tasks on the current tokio runtime (which
    /// must be multi-threaded, as zenoh requires). The line clock starts
    /// now. `ground` and `vehicle` must be sessions on two different
    /// networks, else every packet loops.
    pub async fn start(
        ground: Session,
        vehicle: Session,
        netsim: &NetsimConfig,
        config: &RelayConfig,
    ) -> Result<Relay, RelayError> {
        config.validate()?;
        netsim.validate()?;
        let lines = netsim.build_lines::<RelayPacket, RelayPacket>(config.seed)?;
        let lane = |line| {
            Arc::new(Lane {
                state: Mutex::new(LaneState { line, stopped: false, sleeping_until: None }),
                wake: Condvar::new(),
                republished: AtomicU64::new(0),
                publish_failures: AtomicU64::new(0),
                oversized: AtomicU64::new(0),
                max_payload_bytes: config.max_payload_bytes,
            })
        };
        let forward = lane(lines.forward);
        let backward = lane(lines.backward);
        let (cancel, cancel_rx) = watch::channel(false);
        let start = Instant::now();

        let mut subscribers = Vec::new();
        for (from, direction, lane) in
            [(&ground, Direction::Forward, &forward), (&vehicle, Direction::Backward, &backward)]
        {
            for key in keys::keys_in_direction(direction) {
                subscribers.push(subscribe(from, &key, lane.clone(), start).await?);
            }
        }

        let mut stats_publishers = Vec::new();
        let stats_key = keys::netsim_stats_key(&config.name);
        for side in [&ground, &vehicle] {
            let publisher = side
                .declare_publisher(stats_key.clone())
                .priority(STATS_PRIORITY)
                .congestion_control(CongestionControl::Drop)
                .await
                .map_err(|e| zenoh_error(format!("declare publisher {stats_key}"), e))?;
            stats_publishers.push(publisher);
        }

        let alive = vehicle
            .liveliness()
            .declare_subscriber(keys::all_vehicles_alive_key())
            .history(true)
            .await
            .map_err(|e| zenoh_error("declare the vehicle liveliness subscriber", e))?;

        let stats_publishers = Arc::new(stats_publishers);
        let mirrored_tokens = Arc::new(AtomicUsize::new(0));
        let mirror_refused = Arc::new(AtomicU64::new(0));
        let mut threads = Vec::new();
        let scheduling = LoopPriority::from_level(config.delivery_priority);
        for (lane, out, direction) in
            [(&forward, &vehicle, Direction::Forward), (&backward, &ground, Direction::Backward)]
        {
            let inbound = if direction == Direction::Forward { ground.clone() } else { vehicle.clone() };
            let (lane, out) = (lane.clone(), out.clone());
            let thread = std::thread::Builder::new()
                .name(format!("netsim-{direction:?}").to_lowercase())
                .spawn(move || deliver(lane, Sides { inbound, out }, direction, start, scheduling))
                .map_err(|e| RelayError::Thread(e.to_string()))?;
            threads.push(thread);
        }
        let tasks = vec![
            tokio::spawn(mirror_liveliness(
                alive,
                ground.clone(),
                MirrorCounts {
                    mirrored: mirrored_tokens.clone(),
                    refused: mirror_refused.clone(),
                    max: config.max_mirrored_tokens,
                },
                cancel_rx.clone(),
            )),
            tokio::spawn(report_stats(
                forward.clone(),
                backward.clone(),
                stats_publishers.clone(),
                Duration::from_secs_f64(config.stats_interval_s),
                start,
                cancel_rx,
            )),
        ];
        tracing::info!(name = %config.name, seed = config.seed, "netsim relay started");
        let own_token = |session: &Session| {
            let session = session.clone();
            let key = keys::netsim_alive_key(&config.name);
            async move {
                session
                    .liveliness()
                    .declare_token(key)
                    .await
                    .map_err(|e| zenoh_error("declare the relay's liveliness token", e))
            }
        };
        // The probe: a token only the ground side declares, watched for on
        // the vehicle side. Seeing it there means the two sessions reach
        // each other (one network, through a router or a direct link), and
        // every relayed packet would come round again undelayed.
        let nonce = {
            use rand::TryRngCore;
            rand::rngs::OsRng.try_next_u64().map_err(|e| RelayError::Random(e.to_string()))?
        };
        let probe_key = format!("{}/netsim/{}/probe/{nonce:016x}", keys::ROOT, config.name);
        let probe_watch = vehicle
            .liveliness()
            .declare_subscriber(format!("{}/netsim/{}/probe/*", keys::ROOT, config.name))
            .await
            .map_err(|e| zenoh_error("declare the probe subscriber", e))?;
        let probe = ground
            .liveliness()
            .declare_token(probe_key.clone())
            .await
            .map_err(|e| zenoh_error("declare the probe token", e))?;
        let (joined_tx, joined) = watch::channel(false);
        let mut probe_cancel = cancel.subscribe();
        let mut tasks = tasks;
        tasks.push(tokio::spawn(async move {
            loop {
                let sample = tokio::select! {
                    sample = probe_watch.recv_async() => match sample {
                        Ok(sample) => sample,
                        Err(_) => break,
                    },
                    _ = probe_cancel.changed() => break,
                };
                if sample.kind() == SampleKind::Put && sample.key_expr().as_str() == probe_key {
                    tracing::error!(
                        probe = %probe_key,
                        "netsim relay: the ground-side and vehicle-side sessions reach each other (one network): \
                         every packet would loop undelayed"
                    );
                    let _ = joined_tx.send(true);
                    break;
                }
            }
        }));
        let alive = [own_token(&ground).await?, own_token(&vehicle).await?, probe];
        Ok(Relay {
            forward,
            backward,
            mirrored_tokens,
            mirror_refused,
            cancel,
            tasks,
            threads,
            subscribers,
            stats_publishers,
            name: config.name.clone(),
            start,
            _alive: alive,
            joined,
            _sessions: [ground, vehicle],
        })
    }

    /// Resolves if the relay's two sessions turn out to reach each other
    /// (one network: a router both sides use, or one side connected to the
    /// other's listener), the moment the vehicle side sees the ground
    /// side's probe token; `teleop netsim` then stops with the reason.
    /// Pending forever while the networks stay apart.
    pub fn networks_joined(&self) -> impl std::future::Future<Output = ()> + Send + 'static {
        let mut joined = self.joined.clone();
        async move {
            if joined.wait_for(|j| *j).await.is_err() {
                std::future::pending::<()>().await;
            }
        }
    }

    /// Current statistics of both directions.
    pub fn stats(&self) -> RelayStats {
        RelayStats {
            forward: self.forward.stats(),
            backward: self.backward.stats(),
            mirrored_tokens: self.mirrored_tokens.load(AtomicOrdering::Relaxed),
            mirror_refused: self.mirror_refused.load(AtomicOrdering::Relaxed),
        }
    }

    /// The relay's line clock now (time since start), for callers that
    /// compare with `LinkStats` or schedule outages.
    pub fn now(&self) -> Time {
        line_time(self.start)
    }

    /// Stops taking packets, ends the tasks (packets still in flight are
    /// dropped, as a pulled cable would), undeclares the mirror tokens,
    /// publishes and logs one last report, and returns the final figures.
    pub async fn stop(mut self) -> RelayStats {
        for subscriber in self.subscribers.drain(..) {
            if let Err(error) = subscriber.undeclare().await {
                tracing::warn!(%error, "netsim relay: could not undeclare a subscriber");
            }
        }
        let _ = self.cancel.send(true);
        self.forward.stop();
        self.backward.stop();
        let threads: Vec<_> = self.threads.drain(..).collect();
        let joined = tokio::task::spawn_blocking(move || threads.into_iter().all(|t| t.join().is_ok())).await;
        if !matches!(joined, Ok(true)) {
            tracing::warn!("netsim relay: a delivery thread ended abnormally");
        }
        for task in self.tasks.drain(..) {
            if let Err(error) = task.await {
                tracing::warn!(%error, "netsim relay: a task ended abnormally");
            }
        }
        let stats = self.stats();
        publish_report(&self.forward, &self.backward, &self.stats_publishers, line_time(self.start)).await;
        tracing::info!(name = %self.name, "netsim relay stopped");
        stats
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        // After `stop` this is a no-op; otherwise the delivery threads end
        // (tasks end when `cancel` drops with the struct).
        self.forward.stop();
        self.backward.stop();
    }
}

/// Subscribes `lane` to `key` on `session`: every put is pushed into the
/// line at the line time read under the line's lock (so `now` never goes
/// backwards between pushes, whichever zenoh thread runs the callback).
async fn subscribe(
    session: &Session,
    key: &str,
    lane: Arc<Lane>,
    start: Instant,
) -> Result<Subscriber<()>, RelayError> {
    session
        .declare_subscriber(key.to_string())
        .callback(move |sample: Sample| {
            if sample.kind() != SampleKind::Put {
                return;
            }
            let size_bytes = sample.payload().len();
            if size_bytes > lane.max_payload_bytes {
                // Counted, not queued, not logged per packet (a flood).
                lane.oversized.fetch_add(1, AtomicOrdering::Relaxed);
                return;
            }
            let packet = RelayPacket {
                key: sample.key_expr().clone(),
                payload: sample.payload().clone(),
                encoding: sample.encoding().clone(),
                attachment: sample.attachment().cloned(),
            };
            let wake = {
                let mut state = lane.lock();
                let now = line_time(start);
                state.line.push(now, size_bytes, packet);
                match state.sleeping_until {
                    None => false,
                    Some(None) => true,
                    Some(Some(until)) => state.line.next_ready_time().is_some_and(|next| next < until),
                }
            };
            if wake {
                lane.wake.notify_one();
            }
        })
        .await
        .map_err(|e| zenoh_error(format!("subscribe to {key}"), e))
}

/// A direction's two sessions: the one its packets arrive on and the one
/// they are republished on.
struct Sides {
    inbound: Session,
    out: Session,
}

/// A key the relay has seen in one direction: its publisher on the out
/// side, and the same key declared on the inbound side.
///
/// Why the inbound declaration: the relay subscribes with wildcards
/// (`teleop/v/*/cmd`), so an arriving key such as `teleop/v/7/cmd` names no
/// resource in the inbound session's routing tables, and zenoh matches it
/// against every resource there (`Resource::get_matches`) on every sample,
/// for want of a resource to cache the route on: a third of the relay's
/// CPU with a fleet of 128 (docs/performance.md). Declaring the key makes
/// that resource, and zenoh then routes later samples on it from its cache.
struct DeclaredKey {
    publisher: Publisher<'static>,
    _inbound: KeyExpr<'static>,
}

/// One direction's delivery loop, on its own thread: pop what is due,
/// publish it, sleep on the condvar until the next due time or the next
/// push. A thread rather than a tokio task because tokio's timer rounds
/// every sleep up to its 1 ms tick, while a condvar timeout on Linux wakes
/// within tens of microseconds (measured in `benches/relay.rs`).
fn deliver(lane: Arc<Lane>, sides: Sides, direction: Direction, start: Instant, scheduling: LoopPriority) {
    if let Err(error) = set_this_threads_priority(scheduling) {
        tracing::warn!(
            ?direction,
            ?scheduling,
            %error,
            "netsim relay: delivery thread left at normal priority (real-time scheduling needs \
             CAP_SYS_NICE or an rtprio limit; delivery_priority 0 asks for none)"
        );
    }
    let priority = data_priority(direction);
    let mut declared: HashMap<String, DeclaredKey> = HashMap::new();
    let mut due = Vec::new();
    let mut state = lane.lock();
    while !state.stopped {
        let now = line_time(start);
        state.line.pop_ready_into(now, &mut due);
        if !due.is_empty() {
            drop(state);
            for packet in due.drain(..) {
                match publish(&sides, &mut declared, priority, packet) {
                    Ok(()) => lane.republished.fetch_add(1, AtomicOrdering::Relaxed),
                    Err(error) => {
                        tracing::warn!(?direction, %error, "netsim relay: publish failed");
                        lane.publish_failures.fetch_add(1, AtomicOrdering::Relaxed)
                    }
                };
            }
            state = lane.lock();
            continue;
        }
        let next = state.line.next_ready_time();
        state.sleeping_until = Some(next);
        state = match next {
            Some(at) => {
                lane.wake
                    .wait_timeout(state, wait_until(now, at))
                    .unwrap_or_else(|poisoned| poisoned.into_inner())
                    .0
            }
            None => lane.wake.wait(state).unwrap_or_else(|poisoned| poisoned.into_inner()),
        };
        state.sleeping_until = None;
    }
}

/// Publishes one copy on its key, through a publisher declared once per key
/// (QoS: [`data_priority`]), the key then also declared on the inbound side
/// ([`DeclaredKey`]).
fn publish(
    sides: &Sides,
    declared: &mut HashMap<String, DeclaredKey>,
    priority: Priority,
    packet: RelayPacket,
) -> zenoh::Result<()> {
    if !declared.contains_key(packet.key.as_str()) {
        if declared.len() >= MAX_DECLARED_PUBLISHERS {
            return sides
                .out
                .put(packet.key, packet.payload)
                .encoding(packet.encoding)
                .attachment(packet.attachment)
                .priority(priority)
                .express(link_express())
                .congestion_control(CongestionControl::Drop)
                .wait();
        }
        let publisher = sides
            .out
            .declare_publisher(packet.key.clone())
            .priority(priority)
            .express(link_express())
            .congestion_control(CongestionControl::Drop)
            .wait()?;
        let inbound = sides.inbound.declare_keyexpr(packet.key.clone().into_owned()).wait()?;
        declared.insert(packet.key.as_str().to_string(), DeclaredKey { publisher, _inbound: inbound });
    }
    match declared.get(packet.key.as_str()) {
        Some(key) => {
            key.publisher.put(packet.payload).encoding(packet.encoding).attachment(packet.attachment).wait()
        }
        None => Ok(()),
    }
}

/// The mirror's bound and counters, shared with [`Relay::stats`].
struct MirrorCounts {
    mirrored: Arc<AtomicUsize>,
    refused: Arc<AtomicU64>,
    max: usize,
}

/// Mirrors vehicle liveliness tokens onto the ground side (module docs),
/// at most `counts.max` at once.
async fn mirror_liveliness(
    alive: Subscriber<zenoh::handlers::FifoChannelHandler<Sample>>,
    ground: Session,
    counts: MirrorCounts,
    mut cancel: watch::Receiver<bool>,
) {
    let MirrorCounts { mirrored, refused, max } = counts;
    let mut tokens: HashMap<String, LivelinessToken> = HashMap::new();
    loop {
        let sample = tokio::select! {
            sample = alive.recv_async() => match sample {
                Ok(sample) => sample,
                Err(_) => break,
            },
            _ = cancel.changed() => break,
        };
        let key = sample.key_expr().as_str().to_string();
        match sample.kind() {
            SampleKind::Put => {
                if tokens.contains_key(&key) {
                    continue;
                }
                if keys::parse_vehicle_alive_key(&key).is_none() || tokens.len() >= max {
                    let n = refused.fetch_add(1, AtomicOrdering::Relaxed) + 1;
                    if n.is_power_of_two() {
                        tracing::warn!(key = %key, refused = n, max, "netsim relay: token not mirrored");
                    }
                    continue;
                }
                match ground.liveliness().declare_token(key.clone()).await {
                    Ok(token) => {
                        tracing::info!(key = %key, "netsim relay: vehicle alive, mirrored");
                        tokens.insert(key, token);
                    }
                    Err(error) => tracing::warn!(key = %key, %error, "netsim relay: could not mirror token"),
                }
            }
            SampleKind::Delete => {
                if let Some(token) = tokens.remove(&key) {
                    tracing::info!(key = %key, "netsim relay: vehicle gone, mirror undeclared");
                    if let Err(error) = token.undeclare().await {
                        tracing::warn!(key = %key, %error, "netsim relay: could not undeclare mirror");
                    }
                }
            }
        }
        mirrored.store(tokens.len(), AtomicOrdering::Relaxed);
    }
    for (key, token) in tokens.drain() {
        if let Err(error) = token.undeclare().await {
            tracing::warn!(key = %key, %error, "netsim relay: could not undeclare mirror");
        }
    }
    mirrored.store(0, AtomicOrdering::Relaxed);
    if let Err(error) = alive.undeclare().await {
        tracing::warn!(%error, "netsim relay: could not undeclare the liveliness subscriber");
    }
}

/// Periodic statistics: log and publish (module docs).
async fn report_stats(
    forward: Arc<Lane>,
    backward: Arc<Lane>,
    publishers: Arc<Vec<Publisher<'static>>>,
    interval: Duration,
    start: Instant,
    mut cancel: watch::Receiver<bool>,
) {
    let mut ticker = tokio::time::interval_at(tokio::time::Instant::now() + interval, interval);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        tokio::select! {
            _ = ticker.tick() => publish_report(&forward, &backward, &publishers, line_time(start)).await,
            _ = cancel.changed() => return,
        }
    }
}

async fn publish_report(forward: &Lane, backward: &Lane, publishers: &[Publisher<'static>], now: Time) {
    for (lane, source, direction) in [
        (forward, StatsSource::NetsimForward, "forward"),
        (backward, StatsSource::NetsimBackward, "backward"),
    ] {
        let stats = lane.stats();
        let link = stats.link;
        tracing::info!(
            direction,
            packets_in = link.packets_in,
            packets_out = link.packets_out,
            lost = link.lost,
            outage_drops = link.outage_drops,
            duplicated = link.duplicated,
            reordered = link.reordered,
            queue_drops = link.queue_drops,
            delay_p50_s = link.delay_p50.as_secs_f64(),
            delay_p90_s = link.delay_p90.as_secs_f64(),
            delay_p99_s = link.delay_p99.as_secs_f64(),
            delay_max_s = link.delay_max.as_secs_f64(),
            republished = stats.republished,
            publish_failures = stats.publish_failures,
            oversized = stats.oversized,
            "netsim link stats"
        );
        let wire = LinkStats { rejected: stats.oversized, ..link.to_wire(source) };
        let envelope = Envelope { vehicle_id: 0, message: Message::LinkStats(wire) };
        let bytes = match encode(&envelope, None, now) {
            Ok(bytes) => bytes,
            Err(error) => {
                tracing::warn!(%error, "netsim relay: could not encode link stats");
                continue;
            }
        };
        for publisher in publishers {
            if let Err(error) = publisher.put(bytes.clone()).await {
                tracing::warn!(%error, "netsim relay: could not publish link stats");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relay_config_defaults_validate_and_round_trip() {
        let config = RelayConfig::default();
        config.validate().unwrap();
        let text = toml::to_string(&config).unwrap();
        assert_eq!(toml::from_str::<RelayConfig>(&text).unwrap(), config);
        let partial: RelayConfig = toml::from_str("stats_interval_s = 0.5").unwrap();
        assert_eq!(partial, RelayConfig { stats_interval_s: 0.5, ..RelayConfig::default() });
        assert!(toml::from_str::<RelayConfig>("stats_interval = 1.0").is_err());
    }

    #[test]
    fn relay_config_errors_name_the_field() {
        let bad = RelayConfig { stats_interval_s: 0.0, ..RelayConfig::default() };
        assert_eq!(bad.validate().unwrap_err().to_string(), "stats_interval_s must be finite and > 0, got 0");
        for name in ["", "a/b", "x*", "$y"] {
            let bad = RelayConfig { name: name.to_string(), ..RelayConfig::default() };
            assert!(bad.validate().unwrap_err().to_string().starts_with("name must be"), "{name:?}");
        }
        let bad = RelayConfig { max_payload_bytes: 0, ..RelayConfig::default() };
        assert_eq!(bad.validate().unwrap_err().to_string(), "max_payload_bytes must be at least 1, got 0");
        let bad = RelayConfig { delivery_priority: 100, ..RelayConfig::default() };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "delivery_priority must be 0 (normal) or a real-time priority 1 to 99, got 100"
        );
        assert_eq!(RelayConfig::default().delivery_priority, LoopPriority::DEFAULT_LEVEL);
    }

    #[test]
    fn link_file_loads_and_its_errors_name_file_and_field() {
        let dir = std::env::temp_dir().join(format!("teleop-relay-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let good = dir.join("good.toml");
        std::fs::write(&good, "[forward]\ndelay_s = 0.1\n[backward.loss]\nmodel = \"bernoulli\"\np = 0.02\n")
            .unwrap();
        let config = load_netsim_config(&good).unwrap();
        assert_eq!(config.forward.delay_s, 0.1);
        assert_eq!(config.backward.loss.p, 0.02);
        let written = dir.join("written.toml");
        std::fs::write(&written, netsim_config_to_toml(&config).unwrap()).unwrap();
        assert_eq!(load_netsim_config(&written).unwrap(), config, "a written link file reads back");
        let bad = dir.join("bad.toml");
        std::fs::write(&bad, "[forward.loss]\np = 1.5\n").unwrap();
        assert_eq!(
            load_netsim_config(&bad).unwrap_err().to_string(),
            "forward.loss.p must be within [0, 1], got 1.5"
        );
        let unknown = dir.join("unknown.toml");
        std::fs::write(&unknown, "[forward]\ndelay = 0.1\n").unwrap();
        let message = load_netsim_config(&unknown).unwrap_err().to_string();
        assert!(message.contains("unknown.toml") && message.contains("delay"), "{message}");
        assert!(load_netsim_config(&dir.join("missing.toml")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn waits_are_never_negative() {
        assert_eq!(wait_until(Time::from_millis(10), Time::from_millis(60)), Duration::from_millis(50));
        assert_eq!(wait_until(Time::from_millis(60), Time::from_millis(10)), Duration::ZERO);
        assert_eq!(wait_until(Time::from_nanos(i64::MIN), Time::MAX), Duration::from_nanos(i64::MAX as u64));
        let start = Instant::now();
        assert!(line_time(start) >= Time::ZERO);
    }
}
