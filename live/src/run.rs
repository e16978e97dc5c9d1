//! `teleop run` without `--lockstep`: the scenario live, every node in this
//! process with its own zenoh peer session on loopback (the embedded
//! default: nothing to install, nothing to start). The netsim relay joins a
//! ground network and a vehicle network; the ground station and each
//! vehicle connect to their network's hub. Scored by the same recorder as
//! the lockstep runtime, on the wall clock.

use crate::auth::{random_key, GROUND_LINK_ID};
use crate::clock::LiveClock;
use crate::error::{Context, LiveError, Result};
use crate::ground_node::{GroundNode, GroundShared, KnownVehicle};
use crate::relay::{Relay, RelayConfig};
use crate::sched::{spawn_control_loop, LoopPriority};
use crate::session::{
    free_loopback_port, loopback_endpoint, open_session_with, NodeRole, SessionConfig, TlsSource,
};
use crate::tls::RunCerts;
use crate::vehicle_node::{VehicleNode, VehicleSnapshot};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use teleop_protocol::KeyRing;
use teleop_protocol::{keys, StatsSource, Time, VehicleMode};
use teleop_scenarios::pipeline::initial_state_packet;
use teleop_scenarios::pipeline::{RunScorer, TruthSample, VehicleFinal};
use teleop_scenarios::recorder::LinkReport;
use teleop_scenarios::scenario::{derive_seed, STREAM_RELAY, STREAM_VEHICLE};
use teleop_scenarios::trace::{RunObserver, VehicleView};
use teleop_scenarios::{RunOutput, Scenario};
use teleop_vehicle::VehicleCore;
use tokio::sync::watch;

/// How long the nodes may take to find each other before the run starts.
const DISCOVERY_TIMEOUT: Duration = Duration::from_secs(10);
/// Period of the scoring loop.
const SAMPLE_PERIOD: Duration = Duration::from_millis(1);

/// Live-run choices besides the scenario.
#[derive(Debug, Clone, Copy)]
pub struct LiveOptions {
    pub trace: bool,
    /// Unsigned packets (no authentication).
    pub insecure: bool,
    /// The ground loop's scheduling (it runs on a thread of its own).
    pub loop_priority: LoopPriority,
    /// Every session over QUIC with mutual TLS and the fleet's access
    /// control, as separate nodes run with `--tls-dir`: from a CA and
    /// certificates made for this run (removed after it).
    pub tls: bool,
}

impl Default for LiveOptions {
    fn default() -> LiveOptions {
        LiveOptions {
            trace: false,
            insecure: false,
            loop_priority: LoopPriority::from_level(LoopPriority::DEFAULT_LEVEL),
            tls: false,
        }
    }
}

/// The session of a node of `role` on loopback `port`: the relay's sides
/// listen there, the others connect. Plain TCP (the ground also listening
/// on an ephemeral port, so gossip can mesh it with others on its network;
/// a vehicle not, [`SessionConfig::connecting_only`]); with `certs`, QUIC
/// with mutual TLS and the fleet's access control, and connectors without
/// a listener of their own.
fn node_session(role: NodeRole, port: u16, certs: Option<&RunCerts>) -> SessionConfig {
    let listens = matches!(role, NodeRole::NetsimGroundSide | NodeRole::NetsimVehicleSide);
    let Some(certs) = certs else {
        let endpoint = loopback_endpoint(port);
        return match (listens, role) {
            (true, _) => SessionConfig::listening(endpoint),
            (false, NodeRole::Vehicle(_)) => SessionConfig::connecting_only(endpoint),
            (false, _) => SessionConfig::connecting(endpoint),
        };
    };
    let endpoint = vec![format!("quic/127.0.0.1:{port}")];
    let (listen, connect) = match listens {
        true => (endpoint, Vec::new()),
        false => (Vec::new(), endpoint),
    };
    let tls = TlsSource { dir: certs.dir.clone(), name: None, role: None };
    SessionConfig { listen, connect, tls: Some(tls), ..SessionConfig::default() }.or_role_default(role)
}

/// A finished live run.
#[derive(Debug, Clone)]
pub struct LiveRun {
    pub output: RunOutput,
    /// The ground loop's processing time of every iteration that ran the
    /// station, us (for `teleop bench fleet`).
    pub ground_loop_us: Vec<u32>,
}

/// Runs `scenario` live for its duration (wall clock) or until divergence;
/// `observer`, if given, watches it as it goes.
pub async fn run_live(
    scenario: &Scenario,
    options: LiveOptions,
    progress: &mut dyn FnMut(f64),
    observer: Option<&mut dyn RunObserver>,
) -> Result<LiveRun> {
    let key = if options.insecure {
        tracing::warn!("authentication is off (--insecure)");
        None
    } else {
        Some(random_key()?)
    };
    let members = scenario.members();
    let certs = match options.tls {
        true => {
            let mut names = vec![NodeRole::NetsimGroundSide.tls_name(), NodeRole::Ground.tls_name()];
            names.extend(members.iter().map(|m| NodeRole::Vehicle(m.id).tls_name()));
            Some(RunCerts::make(&names)?)
        }
        false => None,
    };
    let (ground_port, vehicle_port) = (free_loopback_port()?, free_loopback_port()?);
    let session = |role: NodeRole, port: u16| node_session(role, port, certs.as_ref());
    let relay_ground = open_session_with(&session(NodeRole::NetsimGroundSide, ground_port)).await?;
    let relay_vehicle = open_session_with(&session(NodeRole::NetsimVehicleSide, vehicle_port)).await?;
    // The relay's delivery threads are scheduled as the nodes' loops are.
    let relay_config = RelayConfig {
        seed: derive_seed(scenario.seed, 0, STREAM_RELAY),
        delivery_priority: options.loop_priority.level(),
        ..RelayConfig::default()
    };
    let relay = Relay::start(relay_ground, relay_vehicle, &scenario.netsim, &relay_config)
        .await
        .context("starting the netsim relay")?;
    let ground_session = open_session_with(&session(NodeRole::Ground, ground_port)).await?;

    let (starter, clock) = LiveClock::pending();
    let (cancel_tx, cancel) = watch::channel(false);
    let mut known = Vec::new();
    let mut vehicle_tasks = Vec::new();
    let mut snapshots = BTreeMap::new();
    for member in &members {
        let config = scenario.vehicle_config(member);
        let seed = derive_seed(scenario.seed, member.id, STREAM_VEHICLE);
        let info = VehicleCore::new_simulated(member.id, &config, seed)?.info();
        let prior = scenario
            .ground_knows_initial_state
            .then(|| initial_state_packet(&config, config.clock.vehicle_from_true(Time::ZERO)));
        known.push(KnownVehicle { info, reference: scenario.reference(member), prior });
        let session = open_session_with(&session(NodeRole::Vehicle(member.id), vehicle_port)).await?;
        let snapshot = Arc::new(Mutex::new(VehicleSnapshot::default()));
        snapshots.insert(member.id, snapshot.clone());
        // Each vehicle holds only its own key, derived from the fleet's.
        let fleet = key.clone().map(KeyRing::Fleet);
        let own =
            fleet.and_then(|f| f.vehicle_key(member.id)).map(|k| KeyRing::Vehicle { id: member.id, key: k });
        let node = VehicleNode { id: member.id, config, seed, key: own };
        vehicle_tasks.push(tokio::spawn(node.run(session, clock.clone(), Some(snapshot), cancel.clone())));
    }
    let shared = Arc::new(Mutex::new(GroundShared::default()));
    let mut ground_config = scenario.ground.clone();
    ground_config.forward_delay_nominal_s += scenario.live_transport_margin_s;
    let ground = GroundNode {
        config: ground_config,
        key: key.map(KeyRing::Fleet),
        link_id: GROUND_LINK_ID,
        references: Default::default(),
        known,
        peers_authenticated: certs.is_some(),
    };
    let ground_task = spawn_control_loop(
        "ground",
        options.loop_priority,
        ground.run(ground_session.clone(), clock.clone(), Some(shared.clone()), cancel),
    )?;

    // Start when every vehicle's liveliness token has crossed to the ground
    // network: the paths are up both ways.
    let deadline = tokio::time::Instant::now() + DISCOVERY_TIMEOUT;
    loop {
        let replies = ground_session
            .liveliness()
            .get(keys::all_vehicles_alive_key())
            .await
            .context("liveliness query")?;
        let mut seen = 0;
        while let Ok(reply) = replies.recv_async().await {
            seen += reply.result().is_ok() as usize;
        }
        if seen >= members.len() {
            break;
        }
        if tokio::time::Instant::now() > deadline {
            return Err(LiveError::refused(format!(
                "only {seen} of {} vehicles were discovered within {DISCOVERY_TIMEOUT:?}",
                members.len()
            )));
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let start = starter.start();

    let mut scorer = RunScorer::new(scenario, options.trace, observer);
    let end = Time::from_secs_f64(scenario.duration_s);
    let mut ticker = crate::clock::Ticker::new(SAMPLE_PERIOD);
    let mut next_progress = 0.0;
    let mut diverged = false;
    let mut now = Time::ZERO;
    let mut ground_loop_us = Vec::new();
    while now < end && !diverged {
        ticker.tick().await;
        now = LiveClock::since(start);
        let ground_view = shared.lock().map(|mut g| {
            let predictions = std::mem::take(&mut g.predictions);
            ground_loop_us.append(&mut g.loop_times_us);
            (predictions, g.records.clone())
        });
        let Ok((predictions, records)) = ground_view else {
            return Err(LiveError::refused("the ground node's state is poisoned"));
        };
        for (&id, predictions) in &predictions {
            for prediction in predictions {
                scorer.on_prediction(
                    id,
                    prediction.issue_time_ground,
                    prediction.apply_at_ground,
                    prediction.apply_at_vehicle,
                    prediction.position_m,
                );
            }
        }
        let mut poisoned = None;
        diverged |= scorer.sample(
            now,
            |id| match snapshots.get(&id).map(|s| s.lock().map(|s| s.clone())) {
                Some(Ok(vehicle)) => vehicle.truth.map(|truth| TruthSample {
                    now: vehicle.now,
                    truth,
                    view: Some(VehicleView {
                        applied: vehicle.applied,
                        motor_speeds_rad_s: vehicle.motor_speeds_rad_s,
                        mode: vehicle.mode.unwrap_or(VehicleMode::Idle),
                    }),
                }),
                Some(Err(_)) => {
                    poisoned = Some(id);
                    None
                }
                None => None,
            },
            |id| records.get(&id).copied(),
        );
        if let Some(id) = poisoned {
            return Err(LiveError::refused(format!("vehicle {id}'s state is poisoned")));
        }
        if scorer.link_stats_due(now) {
            let stats = relay.stats();
            scorer.on_link_stats(
                now,
                &[(
                    None,
                    stats.forward.link.to_wire(StatsSource::NetsimForward),
                    stats.backward.link.to_wire(StatsSource::NetsimBackward),
                )],
            );
        }
        let fraction = now.as_secs_f64() / scenario.duration_s;
        if fraction >= next_progress {
            progress(fraction.min(1.0));
            next_progress += 0.01;
        }
    }
    progress(1.0);
    let _ = cancel_tx.send(true);
    let mut finals = Vec::new();
    for task in vehicle_tasks {
        finals.push(task.await.context("a vehicle node panicked")??);
    }
    let ground_final = ground_task.await.context("the ground node panicked")??;
    let relay_stats = relay.stop().await;
    let cmd_in_flight = relay_stats.forward.link.in_flight();
    let state_in_flight = relay_stats.backward.link.in_flight();
    // The relay counts every vehicle's traffic together: its packets in
    // flight, and the ground's refusals (not kept per vehicle), are shared
    // out evenly.
    let fleet = members.len().max(1) as u64;
    let output = scorer.finish("live", scenario, now.min(end).as_secs_f64(), |id| {
        let Some(vehicle) = members.iter().position(|m| m.id == id).and_then(|i| finals.get(i)) else {
            return VehicleFinal::counted_by_the_nodes(Default::default(), LinkReport::default());
        };
        let link = LinkReport {
            ground: ground_final.stats.get(&id).cloned().unwrap_or_default(),
            cmd_in_flight: cmd_in_flight / fleet,
            state_in_flight: state_in_flight / fleet,
            cmd_rejected: vehicle.rejected.total(),
            state_rejected: ground_final.rejected.total() / fleet,
            ..ground_final.links.get(&id).copied().unwrap_or_default()
        };
        VehicleFinal::counted_by_the_nodes(vehicle.stats, link)
    });
    Ok(LiveRun { output, ground_loop_us })
}
