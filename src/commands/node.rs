//! The live nodes as their own processes (issue 7): `teleop vehicle`,
//! `teleop ground` and `teleop router`. Each runs until Ctrl-C (or, for the
//! ground, `--duration`), then prints what it counted.

use super::parse_overrides;
use crate::live::auth::{AuthArgs, GROUND_LINK_ID};
use crate::live::clock::LiveClock;
use crate::live::ground_node::GroundNode;
use crate::live::session::{open_session_with, NodeRole, SessionArgs, SessionMode};
use crate::live::vehicle_node::VehicleNode;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;
use teleop_scenarios::scenario::{derive_seed, FleetMember, STREAM_VEHICLE};
use teleop_scenarios::Scenario;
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
    /// Vehicle id (its keys are teleop/v/<id>/...).
    #[arg(long)]
    pub id: u32,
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

fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the tokio runtime")
}

/// `teleop vehicle`: one simulated vehicle node.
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
    let member = scenario
        .members()
        .into_iter()
        .find(|m| m.id == args.id)
        .unwrap_or(FleetMember { id: args.id, offset_m: [0.0; 3] });
    let node = VehicleNode {
        id: args.id,
        config: scenario.vehicle_config(&member),
        seed: derive_seed(scenario.seed, args.id, STREAM_VEHICLE),
        key,
    };
    let session_config = args.session.to_config().or_role_default(NodeRole::Vehicle);
    runtime()?.block_on(async move {
        let session = open_session_with(&session_config).await?;
        let (cancel_tx, cancel) = watch::channel(false);
        let task = tokio::spawn(node.run(session, LiveClock::starting_now(), None, cancel));
        tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
        let _ = cancel_tx.send(true);
        let last = task.await.context("the vehicle node panicked")??;
        let s = last.stats;
        println!(
            "vehicle {}: commands received {} applied {} late {} rejected {}; failsafe events {}",
            args.id,
            s.cmd_received,
            s.cmd_applied,
            s.cmd_late,
            last.rejected.total(),
            s.failsafe_events
        );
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
    let node = GroundNode { config, key, link_id: args.link_id, references, known: Vec::new() };
    let session_config = args.session.to_config().or_role_default(NodeRole::Ground);
    let duration = args.duration;
    runtime()?.block_on(async move {
        let session = open_session_with(&session_config).await?;
        let (cancel_tx, cancel) = watch::channel(false);
        let task = tokio::spawn(node.run(session, LiveClock::starting_now(), None, cancel));
        match duration {
            Some(seconds) => tokio::select! {
                _ = tokio::time::sleep(Duration::from_secs_f64(seconds.max(0.0))) => {}
                signal = tokio::signal::ctrl_c() => signal.context("waiting for Ctrl-C")?,
            },
            None => tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?,
        }
        let _ = cancel_tx.send(true);
        let last = task.await.context("the ground node panicked")??;
        for (id, s) in &last.stats {
            println!(
                "vehicle {id}: states received {} commands sent {} pongs {}",
                s.states_received, s.commands_sent, s.pongs_received
            );
        }
        println!("packets refused: {}", last.rejected.total());
        Ok(ExitCode::SUCCESS)
    })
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
    runtime()?.block_on(async move {
        let config = session_args.to_config();
        let _session = open_session_with(&config).await?;
        println!("zenoh router listening on {:?}; Ctrl-C to stop", config.listen);
        tokio::signal::ctrl_c().await.context("waiting for Ctrl-C")?;
        Ok(ExitCode::SUCCESS)
    })
}
