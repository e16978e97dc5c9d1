//! The live nodes as their own processes (issue 7): `teleop vehicle`,
//! `teleop ground` and `teleop router`. Each runs until Ctrl-C (or, for the
//! ground, `--duration`), then prints what it counted.

use super::parse_overrides;
use crate::cli::{LoopArgs, RerunArgs};
use crate::viz::{RerunLog, RerunTarget};
use anyhow::{bail, Context, Result};
use clap::Args;
use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use teleop_live::auth::{AuthArgs, GROUND_LINK_ID};
use teleop_live::clock::{instant_at_unix, LiveClock};
use teleop_live::fleet_bench::{GroundLoopReport, VehicleReport};
use teleop_live::ground_node::{GroundNode, GroundShared, KnownVehicle};
use teleop_live::orchestrator::{never_gone, orchestrator_gone, watch_stdin};
use teleop_live::sched::spawn_control_loop;
use teleop_live::session::{open_session_with, NodeRole, SessionArgs, SessionMode};
use teleop_live::vehicle_node::VehicleNode;
use teleop_protocol::KeyRing;
use teleop_protocol::{keys, Message, Time};
use teleop_scenarios::pipeline::initial_state_packet;
use teleop_scenarios::scenario::{derive_seed, FleetMember, STREAM_VEHICLE};
use teleop_scenarios::RunObserver;
use teleop_scenarios::Scenario;
use teleop_vehicle::VehicleCore;
use tokio::sync::watch;

/// Where a node's settings come from: a scenario file (its `[vehicle]` or
/// `[ground]` section) plus `--set` overrides; defaults without a file.
#[derive(Debug, Args)]
pub struct ScenarioSource {
    /// Scenario TOML file to take this node's section from.
    #[arg(long, value_name = "FILE")]
    pub scenario: Option<PathBuf>,
    /// Override a scenario field (as for `teleop run`); repeatable.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
}

impl ScenarioSource {
    fn load(&self) -> Result<Scenario> {
        let overrides = parse_overrides(&self.set)?;
        match &self.scenario {
            Some(path) => Ok(Scenario::load(path, &overrides)?),
            None => Ok(Scenario::from_toml_str(
                "duration_s = 1.0",
                std::path::Path::new("<defaults>"),
                &overrides,
            )?),
        }
    }
}

#[derive(Debug, Args)]
pub struct VehicleArgs {
    /// Vehicle id (its keys are teleop/v/<id>/...), or several (`1-128`,
    /// `1,4,7-9`): a fleet simulator, one node per id in this process on
    /// one session, each with its own key (derived from a fleet key file)
    /// and its own liveliness token.
    #[arg(long, value_name = "ID|LIST")]
    pub id: VehicleIds,
    /// Write what each vehicle counted to this file when the node stops
    /// (JSON: one object per vehicle), for an orchestrator
    /// (`teleop bench fleet`). Default: none.
    #[arg(long, value_name = "PATH")]
    pub report: Option<PathBuf>,
    #[command(flatten)]
    pub source: ScenarioSource,
    /// The plant: `sim` (simulated rigid body), `px4-emu` (the PX4 emulator
    /// in this process, over an in-memory MAVLink link) or `pixhawk` (a real
    /// autopilot over MAVLink, see --mavlink). Default: the scenario's
    /// `vehicle.plant`, else `sim`.
    #[arg(long, value_name = "KIND")]
    pub plant: Option<String>,
    /// MAVLink connection of a `pixhawk` plant, e.g. `udpin:0.0.0.0:14540`
    /// or `udpout:127.0.0.1:14540`. Default: the scenario's
    /// `vehicle.pixhawk.connection`.
    #[arg(long, value_name = "CONNECTION")]
    pub mavlink: Option<String>,
    /// Publish the simulation truth on teleop/v/<id>/truth this many times
    /// a second, for an observer scoring the run (`teleop run --spawn`).
    /// Default: off.
    #[arg(long, value_name = "HZ", value_parser = positive_hz)]
    pub telemetry_hz: Option<f64>,
    #[command(flatten)]
    pub start: StartArgs,
    #[command(flatten)]
    pub scheduling: LoopArgs,
    #[command(flatten)]
    pub session: SessionArgs,
    #[command(flatten)]
    pub auth: AuthArgs,
}

#[derive(Debug, Args)]
pub struct GroundArgs {
    #[command(flatten)]
    pub source: ScenarioSource,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long, value_name = "SECONDS")]
    pub duration: Option<f64>,
    /// Link id this station signs with (give a second station its own).
    #[arg(long, default_value_t = GROUND_LINK_ID)]
    pub link_id: u8,
    /// Publish a record of every control tick (prediction, reference,
    /// measurement, counters) on teleop/v/<id>/record, for an observer
    /// scoring the run (`teleop run --spawn`). Default: off.
    #[arg(long)]
    pub telemetry: bool,
    /// Attach the scenario's fleet at start as simulated vehicles (with the
    /// initial-state prior when the scenario gives the ground one), as the
    /// in-process run does, instead of waiting to discover them.
    #[arg(long)]
    pub fleet_known: bool,
    /// Arm every vehicle once it is ready to fly (`ground.arm`); without
    /// it, a vehicle that starts disarmed stays so until a pilot arms it.
    #[arg(long)]
    pub arm: bool,
    /// Take control of every vehicle from whichever ground holds it
    /// (`ground.takeover`).
    #[arg(long)]
    pub takeover: bool,
    /// Write the loop's processing times and what it counted per vehicle
    /// to this file when the node stops (JSON), for an orchestrator
    /// (`teleop bench fleet`). Keeps every iteration's time in memory until
    /// then (4 bytes each). Default: none.
    #[arg(long, value_name = "PATH")]
    pub loop_report: Option<PathBuf>,
    #[command(flatten)]
    pub start: StartArgs,
    #[command(flatten)]
    pub scheduling: LoopArgs,
    #[command(flatten)]
    pub rerun: RerunArgs,
    #[command(flatten)]
    pub session: SessionArgs,
    #[command(flatten)]
    pub auth: AuthArgs,
}

#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoint to listen on; repeatable. Default tcp/0.0.0.0:7447 (zenoh's).
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// zenoh JSON5 configuration file for anything else.
    #[arg(long, value_name = "PATH")]
    pub zenoh_config: Option<PathBuf>,
}

/// `--id`: one vehicle id, or a list of ids and ranges (`1,4,7-9`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct VehicleIds(pub Vec<u32>);

/// Most vehicles one process simulates.
const MAX_VEHICLES_PER_PROCESS: usize = 4096;

impl std::str::FromStr for VehicleIds {
    type Err = String;

    fn from_str(text: &str) -> Result<VehicleIds, String> {
        let mut ids = Vec::new();
        for part in text.split(',').map(str::trim) {
            let parse = |t: &str| t.trim().parse::<u32>().map_err(|e| format!("`{t}`: {e}"));
            let (first, last) = match part.split_once('-') {
                Some((a, b)) => (parse(a)?, parse(b)?),
                None => (parse(part)?, parse(part)?),
            };
            if first > last {
                return Err(format!("`{part}`: the range ends before it starts"));
            }
            if (last - first) as usize + ids.len() >= MAX_VEHICLES_PER_PROCESS {
                return Err(format!("more than {MAX_VEHICLES_PER_PROCESS} vehicles in one process"));
            }
            ids.extend(first..=last);
        }
        let mut sorted = ids.clone();
        sorted.sort_unstable();
        if let Some(w) = sorted.windows(2).find(|w| w[0] == w[1]) {
            return Err(format!("vehicle {} is listed twice", w[0]));
        }
        Ok(VehicleIds(ids))
    }
}

/// A `--report` / `--loop-report` file, created before the run.
fn create_report_file(path: &std::path::Path) -> Result<std::fs::File> {
    std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))
}

/// Writes a report's JSON to `file` (at `path`).
fn write_report(
    path: &std::path::Path,
    mut file: std::fs::File,
    json: serde_json::Result<String>,
) -> Result<()> {
    use std::io::Write;
    let json = json.context("encoding the report")?;
    file.write_all(json.as_bytes()).with_context(|| format!("writing {}", path.display()))
}

/// How a node's run clock starts.
#[derive(Debug, Clone, Copy, Args)]
pub struct StartArgs {
    /// Hold the run clock until a line with the UNIX start time (integer
    /// nanoseconds since 1970) arrives on stdin, and stop when stdin closes
    /// (for an orchestrator starting several processes together, as
    /// `teleop run --spawn` does). Default: start at once.
    #[arg(long)]
    pub start_from_stdin: bool,
}

impl StartArgs {
    /// The node's clock and a receiver that turns true when the node must
    /// stop because its orchestrator has gone (never, without the flag).
    fn clock(self) -> (LiveClock, watch::Receiver<bool>) {
        if !self.start_from_stdin {
            return (LiveClock::starting_now(), never_gone());
        }
        let (starter, clock) = LiveClock::pending();
        let gone = watch_stdin(move |line| match line.trim().parse::<i64>() {
            Ok(at_unix_ns) => {
                starter.start_at(instant_at_unix(Time::from_nanos(at_unix_ns)));
                true
            }
            Err(error) => {
                tracing::error!(%error, line, "start time on stdin is not an integer");
                false
            }
        });
        (clock, gone)
    }
}

/// A rate flag: finite and above zero.
fn positive_hz(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(hz) if hz.is_finite() && hz > 0.0 => Ok(hz),
        Ok(hz) => Err(format!("must be finite and > 0, got {hz}")),
        Err(e) => Err(e.to_string()),
    }
}

/// Runs a node's task until it ends by itself (its error then ends the
/// process at once: a node whose loop died must not linger silently), or
/// until Ctrl-C, the orchestrator's stdin closing, or `until`; then cancels
/// it and returns its last state.
async fn run_node<T>(
    mut task: tokio::task::JoinHandle<teleop_live::Result<T>>,
    cancel: watch::Sender<bool>,
    gone: watch::Receiver<bool>,
    until: impl std::future::Future<Output = ()>,
    what: &str,
) -> Result<T> {
    let finished = tokio::select! {
        _ = until => None,
        signal = tokio::signal::ctrl_c() => {
            signal.context("waiting for Ctrl-C")?;
            None
        }
        _ = orchestrator_gone(gone) => {
            tracing::info!("stdin closed: stopping");
            None
        }
        result = &mut task => Some(result),
    };
    let _ = cancel.send(true);
    let result = match finished {
        Some(result) => result,
        None => task.await,
    };
    Ok(result.with_context(|| format!("the {what} node panicked"))??)
}

/// `teleop vehicle`: one vehicle node, or a fleet simulator of several
/// (one node per id, on one session).
pub fn vehicle(args: VehicleArgs) -> Result<ExitCode> {
    // --plant and --mavlink are scenario overrides, checked like the file.
    let mut source_set = args.source.set.clone();
    if let Some(plant) = &args.plant {
        source_set.push(format!("vehicle.plant=\"{plant}\""));
    }
    if let Some(connection) = &args.mavlink {
        source_set.push(format!("vehicle.pixhawk.connection=\"{connection}\""));
    }
    let source = ScenarioSource { scenario: args.source.scenario.clone(), set: source_set };
    let scenario = source.load()?;
    let key = args.auth.key()?;
    let ids = &args.id.0;
    let Some(&first) = ids.first() else { bail!("--id names no vehicle") };
    if ids.len() > 1 && args.session.tls_dir.is_some() {
        bail!(
            "--tls-dir needs one vehicle per process: a session presents one vehicle's certificate, \
             and {} vehicles would share it",
            ids.len()
        );
    }
    match key.as_ref().and_then(KeyRing::only_vehicle) {
        Some(own) if ids.len() > 1 || own != first => bail!(
            "the key file holds vehicle {own}'s key only; {} needs the fleet key (each vehicle signs with \
             its own key, derived from it)",
            if ids.len() > 1 {
                format!("a simulator of {} vehicles", ids.len())
            } else {
                format!("vehicle {first}")
            }
        ),
        None if key.is_some() && ids.len() == 1 => tracing::warn!(
            vehicle = first,
            "this vehicle holds the fleet key, which signs for every vehicle and role: give it its own \
             (`teleop keygen --vehicle {first} vehicle.key`)"
        ),
        _ => {}
    }
    let mut nodes = Vec::with_capacity(ids.len());
    for &id in ids {
        let member = scenario
            .members()
            .into_iter()
            .find(|m| m.id == id)
            .unwrap_or(FleetMember { id, offset_m: [0.0; 3] });
        // Each node holds its own vehicle's key only.
        let own_key = key.as_ref().and_then(|k| k.vehicle_key(id)).map(|key| KeyRing::Vehicle { id, key });
        nodes.push(VehicleNode {
            id,
            config: scenario.vehicle_config(&member),
            seed: derive_seed(scenario.seed, id, STREAM_VEHICLE),
            key: own_key,
        });
    }
    let session_config = args.session.to_config().or_role_default(NodeRole::Vehicle(first));
    let telemetry_hz = args.telemetry_hz;
    let start = args.start;
    let priority = args.scheduling.priority();
    let report_path = args.report.clone();
    // Created now: a path that cannot be written fails before the run.
    let report_file = report_path.as_ref().map(|p| create_report_file(p)).transpose()?;
    teleop_live::runtime()?.block_on(async move {
        let (clock, gone) = start.clock();
        let session = open_session_with(&session_config).await?;
        let (cancel_tx, cancel) = watch::channel(false);
        // Every node on the one control loop's runtime: its own task each.
        let fleet = async move {
            let mut tasks = tokio::task::JoinSet::new();
            for node in nodes {
                let id = node.id;
                let run = node.run_with_telemetry(
                    session.clone(),
                    clock.clone(),
                    None,
                    telemetry_hz,
                    cancel.clone(),
                );
                tasks.spawn(async move { run.await.map(|snapshot| (id, snapshot)) });
            }
            let mut last = Vec::new();
            while let Some(joined) = tasks.join_next().await {
                match joined {
                    Ok(Ok(snapshot)) => last.push(snapshot),
                    // One node's failure ends the simulator (a node that
                    // died must not linger silently).
                    Ok(Err(error)) => return Err(error),
                    Err(join) => {
                        return Err(teleop_live::LiveError::refused(format!(
                            "a vehicle node panicked: {join}"
                        )))
                    }
                }
            }
            Ok(last)
        };
        let task = spawn_control_loop("vehicle", priority, fleet)?;
        let mut last = run_node(task, cancel_tx, gone, std::future::pending::<()>(), "vehicle").await?;
        last.sort_by_key(|(id, _)| *id);
        let mut reports = Vec::with_capacity(last.len());
        for (id, snapshot) in &last {
            let s = &snapshot.stats;
            println!(
                "vehicle {id}: commands received {} applied {} late {} rejected {}; failsafe events {}",
                s.cmd_received,
                s.cmd_applied,
                s.cmd_late,
                snapshot.rejected.total(),
                s.failsafe_events
            );
            reports.push(VehicleReport { id: *id, counters: *s, rejected: snapshot.rejected.total() });
        }
        if let (Some(path), Some(file)) = (&report_path, report_file) {
            write_report(path, file, serde_json::to_string_pretty(&reports))?;
        }
        Ok(ExitCode::SUCCESS)
    })
}

/// `teleop ground`: the ground station node.
pub fn ground(args: GroundArgs) -> Result<ExitCode> {
    let scenario = args.source.load()?;
    let key = args.auth.key()?;
    let references = scenario.members().iter().map(|m| (m.id, scenario.reference(m))).collect();
    let mut config = scenario.ground.clone();
    config.forward_delay_nominal_s += scenario.live_transport_margin_s;
    config.arm |= args.arm;
    config.takeover |= args.takeover;
    let known = if args.fleet_known { known_fleet(&scenario)? } else { Vec::new() };
    let session_config = args.session.to_config().or_role_default(NodeRole::Ground);
    let peers_authenticated = session_config.tls.is_some();
    if config.ros2.accept_setpoints && !peers_authenticated {
        bail!(
            "ground.ros2.accept_setpoints needs --tls-dir (mutual TLS): a ROS 2 setpoint carries no signature, \
             so without it anyone who reaches the ground's zenoh network could move the fleet; with it only \
             a `pilot` certificate of the fleet may publish one"
        );
    }
    let node = GroundNode { config, key, link_id: args.link_id, references, known, peers_authenticated };
    let duration = args.duration;
    let telemetry = args.telemetry;
    let start = args.start;
    let priority = args.scheduling.priority();
    let loop_report = args.loop_report.clone();
    let loop_report_file = loop_report.as_ref().map(|p| create_report_file(p)).transpose()?;
    let target = args.rerun.rerun.clone().unwrap_or(RerunTarget::Off);
    let rerun = RerunLog::open(&target, &format!("{} (ground)", scenario.name), args.rerun.rerun_rate)?;
    teleop_live::runtime()?.block_on(async move {
        let (clock, gone) = start.clock();
        let session = open_session_with(&session_config).await?;
        let (cancel_tx, cancel) = watch::channel(false);
        let keep_loop_times = loop_report.is_some();
        let shared =
            (rerun.is_some() || keep_loop_times).then(|| Arc::new(Mutex::new(GroundShared::default())));
        let task = spawn_control_loop(
            "ground",
            priority,
            node.run_with_telemetry(
                session.clone(),
                clock.clone(),
                shared.clone(),
                telemetry,
                cancel.clone(),
            ),
        )?;
        let logger = match (rerun, shared.clone()) {
            (Some(log), Some(shared)) => Some(tokio::spawn(log_ground(
                log,
                session,
                clock.clone(),
                shared.clone(),
                keep_loop_times,
                cancel.clone(),
            ))),
            _ => None,
        };
        // --duration counts from the run clock's start.
        let elapsed = async {
            let start = clock.started().await;
            // A duration too long to represent runs until Ctrl-C.
            let end = duration
                .and_then(|seconds| Duration::try_from_secs_f64(seconds.max(0.0)).ok())
                .and_then(|d| start.checked_add(d));
            match end {
                Some(end) => tokio::time::sleep_until(end.into()).await,
                None => std::future::pending().await,
            }
        };
        let last = run_node(task, cancel_tx, gone, elapsed, "ground").await?;
        if let Some(logger) = logger {
            logger.await.context("the Rerun logger panicked")??;
        }
        if let (Some(path), Some(file), Some(shared)) = (&loop_report, loop_report_file, &shared) {
            let loop_us = shared.lock().map(|g| g.loop_times_us.clone()).unwrap_or_default();
            let report = GroundLoopReport::new(loop_us, last.stats.clone());
            write_report(path, file, serde_json::to_string_pretty(&report))?;
        }
        for (id, s) in &last.stats {
            println!(
                "vehicle {id}: states received {} commands sent {} pongs {}",
                s.states_received, s.commands_sent, s.pongs_received
            );
        }
        let r = &last.rejected;
        println!(
            "packets refused: {} (unsigned {} bad signature {} malformed {} wrong direction {} replayed {}: \
             duplicate {} below window {} signed before start {} from the future {} first too far {})",
            r.total(),
            r.unsigned,
            r.bad_signature,
            r.malformed,
            r.wrong_direction,
            r.replayed,
            r.replay_reasons.duplicate,
            r.replay_reasons.below_window,
            r.replay_reasons.signed_before_start,
            r.replay_reasons.from_the_future,
            r.replay_reasons.first_packet_too_far
        );
        Ok(ExitCode::SUCCESS)
    })
}

/// The scenario's fleet as the ground would discover it (simulated
/// vehicles), with the initial-state prior when the scenario gives it.
fn known_fleet(scenario: &Scenario) -> Result<Vec<KnownVehicle>> {
    let mut known = Vec::new();
    for member in scenario.members() {
        let config = scenario.vehicle_config(&member);
        let seed = derive_seed(scenario.seed, member.id, STREAM_VEHICLE);
        let info = VehicleCore::new_simulated(member.id, &config, seed)?.info();
        let prior = scenario
            .ground_knows_initial_state
            .then(|| initial_state_packet(&config, config.clock.vehicle_from_true(Time::ZERO)));
        known.push(KnownVehicle { info, reference: scenario.reference(&member), prior });
    }
    Ok(known)
}

/// The ground node's Rerun log: its newest record per vehicle at the log's
/// rate, its loop times, and the relay's link statistics (from
/// `teleop/netsim/*/stats` on the ground network).
async fn log_ground(
    mut log: RerunLog,
    session: zenoh::Session,
    clock: LiveClock,
    shared: Arc<Mutex<GroundShared>>,
    keep_loop_times: bool,
    mut cancel: watch::Receiver<bool>,
) -> Result<()> {
    let stats_sub = session
        .declare_subscriber(keys::netsim_stats_key("*"))
        .await
        .map_err(|e| anyhow::anyhow!("ground: subscribing to netsim statistics: {e}"))?;
    let start = clock.started().await;
    // At most one pass per millisecond (the ground loop's own period).
    let period = Duration::try_from_secs_f64(1.0 / log.rows_per_s()).unwrap_or(Duration::from_secs(1));
    let mut ticker = teleop_live::clock::Ticker::new(period.max(Duration::from_millis(1)));
    let mut logged: BTreeMap<u32, Time> = BTreeMap::new();
    let mut arms_known = BTreeSet::new();
    let mut loop_times_logged = 0;
    while ticker.tick_unless_cancelled(&mut cancel).await {
        let now_s = LiveClock::since(start).as_secs_f64();
        // The loop times since the last pass: taken, or (for the loop
        // report) read past those already logged.
        let Ok((records, arms, loop_times_us)) = shared.lock().map(|mut g| {
            let new_times = if keep_loop_times {
                let fresh = g.loop_times_us.get(loop_times_logged..).unwrap_or_default().to_vec();
                loop_times_logged = g.loop_times_us.len();
                fresh
            } else {
                std::mem::take(&mut g.loop_times_us)
            };
            (g.records.clone(), g.arms_m.clone(), new_times)
        }) else {
            bail!("the ground node's state is poisoned");
        };
        for (id, arm_m) in arms {
            if arms_known.insert(id) {
                log.set_arm_m(id, arm_m);
            }
        }
        for (id, record) in &records {
            if logged.get(id) != Some(&record.now_ground) {
                log.on_ground_record(record.now_ground.as_secs_f64(), *id, record);
                logged.insert(*id, record.now_ground);
            }
        }
        if let Some(&worst_us) = loop_times_us.iter().max() {
            log.on_ground_loop_us(now_s, worst_us);
        }
        for sample in stats_sub.drain() {
            if let Ok(decoded) = teleop_protocol::decode(&sample.payload().to_bytes(), None) {
                if let Message::LinkStats(stats) = decoded.envelope.message {
                    log.on_netsim_stats(now_s, &stats);
                }
            }
        }
    }
    log.finish()
}

/// `teleop router`: zenoh's own router, for setups across machines (nodes
/// in client mode reach each other only through it).
pub fn router(args: RouterArgs) -> Result<ExitCode> {
    let listen = if args.listen.is_empty() { vec!["tcp/0.0.0.0:7447".to_string()] } else { args.listen };
    let session_args = SessionArgs {
        mode: Some(SessionMode::Router),
        listen,
        zenoh_config: args.zenoh_config,
        ..SessionArgs::default()
    };
    teleop_live::runtime()?.block_on(async move {
        let config = session_args.to_config();
        let _session = open_session_with(&config).await?;
        println!("zenoh router listening on {:?}; Ctrl-C to stop", config.listen);
        tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
        Ok(ExitCode::SUCCESS)
    })
}
