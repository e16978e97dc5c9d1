//! The ground node (issue 7): the sans-I/O `StationCore` driven by the wall
//! clock over zenoh. Discovers vehicles by their liveliness tokens and info
//! messages, feeds their state and pongs to the station, and publishes its
//! commands and pings; one station serves every vehicle.

use crate::auth::{LinkAuth, RejectionCounts};
use crate::error::{Context, LiveError, Result};
use crate::gcs_link::GcsLink;
use crate::relay::declare_link_publisher;
use crate::ros2_link::Ros2Link;
use crate::telemetry::{declare_telemetry_publisher, ground_record_message, unix_time_of};
use crate::LiveClock;
use nalgebra::Vector3;
use std::collections::{BTreeMap, BTreeSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use teleop_ground::reference::ReferenceConfig;
use teleop_ground::station::{GroundConfig, GroundCounters, Outgoing, StationCore, TickRecord};
use teleop_protocol::keys::{self, Direction, Topic};
use teleop_protocol::{
    DelaySummary, KeyRing, Message, PilotToGround, State, Time, VehicleInfo, VehicleToGround,
};
use teleop_scenarios::recorder::LinkReport;
use tokio::sync::watch;
use zenoh::key_expr::KeyExpr;
use zenoh::pubsub::Publisher;
use zenoh::sample::SampleKind;
use zenoh::Session;

const LOOP_PERIOD: Duration = Duration::from_millis(1);
const MAX_PACKETS_PER_LOOP: usize = 1024;
/// Most vehicle liveliness tokens the ground tracks (issue 14: a stranger
/// without TLS can declare any number). Past it, a new token is ignored
/// and counted; a vehicle already attached is still detached when its
/// token goes, whether tracked or not. As the relay's mirror bound.
const MAX_TRACKED_TOKENS: usize = 1024;
/// No state from a vehicle for this long is logged as a degraded link.
const DEGRADED_AFTER: Time = Time::from_millis(500);
/// How often a record's delay percentiles are recomputed (each costs a
/// walk of two 1,620-bucket histograms).
const DELAY_SUMMARY_PERIOD: Time = Time::from_millis(100);

/// A vehicle the ground knows before discovery (in-process runs).
#[derive(Debug, Clone)]
pub struct KnownVehicle {
    pub info: VehicleInfo,
    pub reference: ReferenceConfig,
    /// The state at t = 0, if the ground is given it (SPEC 5.1's initial
    /// condition).
    pub prior: Option<State>,
}

/// What a ground node shares with an in-process observer.
#[derive(Debug, Clone, Default)]
pub struct GroundShared {
    /// Predictions made since the observer last took them, one per command.
    pub predictions: BTreeMap<u32, Vec<SentPrediction>>,
    pub records: BTreeMap<u32, TickRecord>,
    pub stats: BTreeMap<u32, GroundCounters>,
    pub attached: BTreeSet<u32>,
    /// Arm length of each vehicle attached so far (from its info), m.
    pub arms_m: BTreeMap<u32, f64>,
    pub rejected: RejectionCounts,
    /// Processing time of each loop iteration that ran the station, us
    /// (the loop's deadline is its control period).
    pub loop_times_us: Vec<u32>,
    /// What the station measured of each vehicle's links, filled when the
    /// node stops: the one-way delay percentiles and the playout delay.
    pub links: BTreeMap<u32, LinkReport>,
}

/// What the ground predicted for one command it sent.
#[derive(Debug, Clone, Copy)]
pub struct SentPrediction {
    /// When the command was issued, ground clock.
    pub issue_time_ground: Time,
    /// When the command acts, ground clock (the prediction's instant).
    pub apply_at_ground: Time,
    /// The same instant as stamped on the command, vehicle clock (through
    /// the clock estimate).
    pub apply_at_vehicle: Time,
    pub position_m: Vector3<f64>,
}

/// One ground station node.
pub struct GroundNode {
    pub config: GroundConfig,
    pub key: Option<KeyRing>,
    pub link_id: u8,
    /// References by vehicle id for vehicles discovered later; others get
    /// `config.reference`.
    pub references: BTreeMap<u32, ReferenceConfig>,
    pub known: Vec<KnownVehicle>,
    /// The session admits only peers of the fleet (mutual TLS): what
    /// `ground.ros2.accept_setpoints` needs (unsigned ROS 2 setpoints).
    pub peers_authenticated: bool,
}

impl GroundNode {
    pub async fn run(
        self,
        session: Session,
        clock: LiveClock,
        shared: Option<Arc<Mutex<GroundShared>>>,
        cancel: watch::Receiver<bool>,
    ) -> Result<GroundShared> {
        self.run_with_telemetry(session, clock, shared, false, cancel).await
    }

    /// [`GroundNode::run`], also publishing (when `telemetry`) a
    /// [`teleop_protocol::GroundRecord`] on [`Topic::Record`] for every
    /// command sent, signed like the commands: every prediction, none
    /// decimated, so an observer in another process can score them all.
    pub async fn run_with_telemetry(
        self,
        session: Session,
        clock: LiveClock,
        shared: Option<Arc<Mutex<GroundShared>>>,
        telemetry: bool,
        mut cancel: watch::Receiver<bool>,
    ) -> Result<GroundShared> {
        let zerr = |what: &str, e: zenoh::Error| LiveError::refused(format!("ground: {what}: {e}"));
        let mut config = self.config.clone();
        if config.identity == 0 {
            // A fresh identity per start: two stations never share one by
            // accident, and a restarted one waits for its old lease to lapse.
            use rand::TryRngCore;
            let random =
                rand::rngs::OsRng.try_next_u64().context("the operating system's random source failed")?;
            config.identity = random.max(1);
        }
        let mut station = StationCore::new(&config, Time::ZERO)?;
        for (id, reference) in &self.references {
            station.set_reference(*id, reference.clone());
        }
        tracing::info!(
            ground = station.ground_id(),
            arm = config.arm,
            takeover = config.takeover,
            "ground identity"
        );
        let mut auth = LinkAuth::new(self.key, self.link_id);
        let subscribe = |topic: Topic| {
            let key = keys::all_vehicles_key(topic);
            let session = session.clone();
            async move { session.declare_subscriber(key).await }
        };
        let state_sub = subscribe(Topic::State).await.map_err(|e| zerr("subscribing to states", e))?;
        let pong_sub = subscribe(Topic::Pong).await.map_err(|e| zerr("subscribing to pongs", e))?;
        let info_sub = subscribe(Topic::Info).await.map_err(|e| zerr("subscribing to infos", e))?;
        let setpoint_sub =
            subscribe(Topic::Setpoint).await.map_err(|e| zerr("subscribing to setpoints", e))?;
        // This station's own token (`teleop list`), held while it runs.
        let _alive_token = session
            .liveliness()
            .declare_token(keys::ground_alive_key(&station.ground_id().to_string()))
            .await
            .map_err(|e| zerr("declaring the ground's liveliness token", e))?;
        let alive_sub = session
            .liveliness()
            .declare_subscriber(keys::all_vehicles_alive_key())
            .history(true)
            .await
            .map_err(|e| zerr("subscribing to vehicle liveliness", e))?;
        let mut publishers: BTreeMap<(u32, Topic), Publisher<'static>> = BTreeMap::new();
        let mut inbound_keys: BTreeMap<u32, Vec<KeyExpr<'static>>> = BTreeMap::new();
        let mut alive: BTreeSet<u32> = BTreeSet::new();
        let mut tokens_ignored: u64 = 0;
        let mut last_state: BTreeMap<u32, Time> = BTreeMap::new();
        let mut degraded: BTreeSet<u32> = BTreeSet::new();
        let mut view = GroundShared::default();

        let mut record_publishers: BTreeMap<u32, Publisher<'static>> = BTreeMap::new();
        // Delay percentiles per vehicle for the records, with when they were
        // taken: refreshed at most every `DELAY_SUMMARY_PERIOD`.
        let mut delay_summaries: BTreeMap<u32, (Time, DelaySummary, DelaySummary)> = BTreeMap::new();

        for known in &self.known {
            for topic in [Topic::Ping, Topic::Cmd] {
                link_publisher(&session, &mut publishers, known.info.id, topic).await?;
            }
            declare_inbound_keys(&session, &mut inbound_keys, known.info.id).await?;
        }
        let start = clock.started().await;
        let start_unix = unix_time_of(start);
        for known in &self.known {
            station.attach_with_reference(Time::ZERO, &known.info, known.reference.clone());
            view.arms_m.insert(known.info.id, known.info.nominal.arm_m);
            if let Some(prior) = &known.prior {
                station.on_state(Time::ZERO, known.info.id, prior);
            }
            tracing::info!(vehicle = known.info.id, "vehicle attached (known at start)");
        }
        let mut gcs = if config.gcs.enabled() { Some(GcsLink::open(&config.gcs)?) } else { None };
        let mut ros2 = if config.ros2.enabled {
            Some(Ros2Link::open(&session, &config.ros2, start_unix, self.peers_authenticated).await?)
        } else {
            None
        };
        let mut ticker = crate::clock::Ticker::new(LOOP_PERIOD);
        while ticker.tick_unless_cancelled(&mut cancel).await {
            let now = LiveClock::since(start);
            let loop_start = std::time::Instant::now();
            let mut ticked = false;
            for sample in alive_sub.drain().take(MAX_PACKETS_PER_LOOP) {
                let Some(id) = keys::parse_vehicle_alive_key(sample.key_expr().as_str()) else { continue };
                match sample.kind() {
                    SampleKind::Put if alive.len() < MAX_TRACKED_TOKENS || alive.contains(&id) => {
                        alive.insert(id);
                    }
                    SampleKind::Put => {
                        if tokens_ignored == 0 {
                            tracing::warn!(
                                vehicle = id,
                                tracked = MAX_TRACKED_TOKENS,
                                "liveliness tokens past the bound are ignored (counted)"
                            );
                        }
                        tokens_ignored += 1;
                    }
                    SampleKind::Delete => {
                        alive.remove(&id);
                        if station.vehicle_ids().contains(&id) {
                            station.detach(id);
                            tracing::info!(
                                vehicle = id,
                                t_s = now.as_secs_f64(),
                                "vehicle detached (liveliness lost)"
                            );
                        }
                    }
                }
            }
            // Infos, states and pongs, each subscriber's share bounded per
            // loop, handled by the core in one exhaustive match
            // (`StationCore::on_message`); then this node's own part.
            let samples = info_sub
                .drain()
                .take(MAX_PACKETS_PER_LOOP)
                .chain(state_sub.drain().take(MAX_PACKETS_PER_LOOP))
                .chain(pong_sub.drain().take(MAX_PACKETS_PER_LOOP));
            for sample in samples {
                let Some((id, message)) = auth.decode_as::<VehicleToGround>(&sample.payload().to_bytes())
                else {
                    continue;
                };
                let attached = station.on_message(now, id, &message);
                match message {
                    VehicleToGround::Info(info) => {
                        if attached {
                            for topic in [Topic::Ping, Topic::Cmd] {
                                link_publisher(&session, &mut publishers, id, topic).await?;
                            }
                            declare_inbound_keys(&session, &mut inbound_keys, id).await?;
                            view.arms_m.insert(id, info.nominal.arm_m);
                            tracing::info!(
                                vehicle = id,
                                t_s = now.as_secs_f64(),
                                alive = alive.contains(&id),
                                "vehicle attached"
                            );
                        }
                    }
                    VehicleToGround::State(_) => {
                        last_state.insert(id, now);
                        if degraded.remove(&id) {
                            tracing::info!(vehicle = id, t_s = now.as_secs_f64(), "link recovered");
                        }
                    }
                    VehicleToGround::Pong(pong) => {
                        if let Some(clock) = station.clock(id) {
                            // Saturating: the stamps come off the network.
                            let rtt = now
                                .saturating_sub(pong.sent_ground)
                                .saturating_sub(pong.sent_vehicle.saturating_sub(pong.received_vehicle));
                            tracing::debug!(
                                vehicle = id,
                                seq = pong.seq,
                                t_s = now.as_secs_f64(),
                                rtt_ms = rtt.as_secs_f64() * 1e3,
                                offset_s = clock.offset_at(now).as_secs_f64(),
                                drift_ppm = clock.drift() * 1e6,
                                "pong"
                            );
                        }
                    }
                }
            }
            for sample in setpoint_sub.drain().take(MAX_PACKETS_PER_LOOP) {
                let Some((id, message)) = auth.decode_as::<PilotToGround>(&sample.payload().to_bytes())
                else {
                    continue;
                };
                match message {
                    PilotToGround::Setpoint(setpoint) => {
                        if let Err(refused) = station.set_setpoint(now, id, &setpoint) {
                            tracing::warn!(vehicle = id, %refused, "setpoint refused");
                        }
                    }
                }
            }
            if let Some(gcs) = gcs.as_mut() {
                gcs.step(now, &mut station);
            }
            if let Some(ros2) = ros2.as_mut() {
                ros2.step(&session, now, &mut station).await;
            }
            for id in station.vehicle_ids() {
                let silent = now - last_state.get(&id).copied().unwrap_or(Time::ZERO);
                if silent > DEGRADED_AFTER && degraded.insert(id) {
                    tracing::warn!(
                        vehicle = id,
                        silent_s = silent.as_secs_f64(),
                        "link degraded: no state received"
                    );
                }
            }
            if station.next_tick_time() <= now {
                ticked = true;
                for (id, outgoing) in station.tick(now) {
                    let (topic, message) = match outgoing {
                        Outgoing::Command(cmd) => {
                            if let Some(record) = station.last_record(id) {
                                view.predictions.entry(id).or_default().push(SentPrediction {
                                    issue_time_ground: record.now_ground,
                                    apply_at_ground: record.apply_at_ground,
                                    apply_at_vehicle: record.apply_at_vehicle,
                                    position_m: record.predicted.position_m,
                                });
                            }
                            (Topic::Cmd, Message::Command(cmd))
                        }
                        Outgoing::Ping(ping) => (Topic::Ping, Message::Ping(ping)),
                    };
                    let publisher = link_publisher(&session, &mut publishers, id, topic).await?;
                    let is_command = matches!(message, Message::Command(_));
                    let Ok(bytes) = auth.encode(id, message) else { continue };
                    if let Err(error) = publisher.put(bytes.to_vec()).await {
                        tracing::warn!(vehicle = id, %error, "publish failed");
                    }
                    if telemetry && is_command {
                        let (Some(record), Some(stats)) =
                            (station.last_record(id), station.vehicle_stats(id))
                        else {
                            continue;
                        };
                        let summary = delay_summaries.get(&id).copied();
                        let delays = match summary {
                            Some((taken, f, b)) if now - taken < DELAY_SUMMARY_PERIOD => (f, b),
                            _ => {
                                let (f, b) = station
                                    .delay_histograms(id)
                                    .map(|(f, b)| (f.summary(), b.summary()))
                                    .unwrap_or_default();
                                delay_summaries.insert(id, (now, f, b));
                                (f, b)
                            }
                        };
                        let message = Message::GroundRecord(ground_record_message(
                            start_unix,
                            record,
                            &stats,
                            auth.rejected.total(),
                            delays,
                        ));
                        let publisher = match record_publishers.entry(id) {
                            std::collections::btree_map::Entry::Occupied(entry) => entry.into_mut(),
                            std::collections::btree_map::Entry::Vacant(entry) => entry.insert(
                                declare_telemetry_publisher(&session, keys::vehicle_key(id, Topic::Record))
                                    .await
                                    .map_err(|e| zerr("declaring a record publisher", e))?,
                            ),
                        };
                        let Ok(bytes) = auth.encode(id, message) else { continue };
                        if let Err(error) = publisher.put(bytes.to_vec()).await {
                            tracing::warn!(vehicle = id, %error, "record publish failed");
                        }
                    }
                }
            }
            view.attached = station.vehicle_ids().into_iter().collect();
            for &id in &view.attached {
                if let Some(record) = station.last_record(id) {
                    view.records.insert(id, *record);
                }
                if let Some(stats) = station.vehicle_stats(id) {
                    view.stats.insert(id, stats);
                }
            }
            view.rejected = auth.rejected;
            if ticked && shared.is_some() {
                view.loop_times_us.push(loop_start.elapsed().as_micros().min(u32::MAX as u128) as u32);
            }
            if let Some(shared) = &shared {
                if let Ok(mut s) = shared.lock() {
                    for (id, predictions) in std::mem::take(&mut view.predictions) {
                        s.predictions.entry(id).or_default().extend(predictions);
                    }
                    s.records.clone_from(&view.records);
                    s.stats.clone_from(&view.stats);
                    s.attached.clone_from(&view.attached);
                    s.arms_m.clone_from(&view.arms_m);
                    s.rejected = view.rejected;
                    s.loop_times_us.append(&mut view.loop_times_us);
                }
            }
        }
        for id in station.vehicle_ids() {
            let link = LinkReport::from_station(&station, id);
            if let Some(playout) = station.playout(id) {
                tracing::info!(
                    vehicle = id,
                    playout_start_ms = playout.start.as_secs_f64() * 1e3,
                    playout_final_ms = playout.current.as_secs_f64() * 1e3,
                    playout_max_ms = playout.max.as_secs_f64() * 1e3,
                    forward_p99_ms = link.forward_delay.map(|d| d.p99_s * 1e3),
                    backward_p99_ms = link.backward_delay.map(|d| d.p99_s * 1e3),
                    "link measured"
                );
            }
            view.links.insert(id, link);
        }
        tracing::info!(
            rejected = auth.rejected.total(),
            tokens_ignored,
            attaches_refused = station.attaches_refused(),
            "ground node down"
        );
        if let Some(gcs) = &gcs {
            let s = gcs.stats();
            tracing::info!(
                frames = s.frames.messages,
                bad_frames = s.frames.bad_frames,
                unsigned_refused = s.frames.unsigned_refused,
                bad_signatures = s.frames.bad_signatures,
                requests = s.requests,
                refused_by_station = gcs.refused,
                denied = s.denied,
                unsupported = s.unsupported,
                not_ours = s.not_ours,
                unshown_vehicles = s.unshown_vehicles,
                "GCS endpoint down"
            );
        }
        if let Some(ros2) = &ros2 {
            let s = ros2.stats();
            tracing::info!(
                published = s.published,
                not_newer = s.not_newer,
                setpoints_applied = s.setpoints_applied,
                setpoints_refused = s.setpoints_refused,
                "ROS 2 topics down"
            );
        }
        Ok(view)
    }
}

/// Declares vehicle `id`'s keys of the topics this node subscribes to with
/// wildcards (states, pongs, infos), once, held in `declared` while the
/// node runs.
///
/// Why: an arriving sample's key (`teleop/v/7/state`) names no resource in
/// this session's routing tables when only the wildcard is subscribed, so
/// zenoh matches it against every resource on every sample, with no
/// resource to cache the route on: a third of a 128-vehicle ground's CPU
/// (docs/performance.md). The declared key is that resource.
async fn declare_inbound_keys(
    session: &Session,
    declared: &mut BTreeMap<u32, Vec<KeyExpr<'static>>>,
    id: u32,
) -> Result<()> {
    if declared.contains_key(&id) {
        return Ok(());
    }
    let mut keys_of_id = Vec::new();
    for topic in [Topic::State, Topic::Pong, Topic::Info] {
        let key = session
            .declare_keyexpr(keys::vehicle_key(id, topic))
            .await
            .with_context(|| format!("ground: declaring the {topic:?} key of vehicle {id}"))?;
        keys_of_id.push(key);
    }
    declared.insert(id, keys_of_id);
    Ok(())
}

/// The command or ping publisher for vehicle `id`, declared on first use.
/// Declared when the vehicle attaches, so the first ping (which the clock
/// estimate, and with it the first command, waits for) does not wait for a
/// declaration in the loop.
async fn link_publisher<'a>(
    session: &Session,
    publishers: &'a mut BTreeMap<(u32, Topic), Publisher<'static>>,
    id: u32,
    topic: Topic,
) -> Result<&'a Publisher<'static>> {
    match publishers.entry((id, topic)) {
        std::collections::btree_map::Entry::Occupied(entry) => Ok(entry.into_mut()),
        std::collections::btree_map::Entry::Vacant(entry) => Ok(entry.insert(
            declare_link_publisher(session, keys::vehicle_key(id, topic), Direction::Forward)
                .await
                .with_context(|| format!("ground: declaring the {topic:?} publisher of vehicle {id}"))?,
        )),
    }
}
