//! The multi-process fleet (issue 15 item 3): the ground, the netsim relay
//! and one fleet simulator (`teleop vehicle --id 1-N`: N vehicle nodes on
//! one session, each with its own key and liveliness token) as three
//! processes of this executable, started as `teleop run --spawn` starts its
//! children (`crate::spawn`). Nothing is scored and no telemetry flows:
//! each node writes what it counted when it stops (the ground its loop's
//! processing times, `teleop ground --loop-report`; the simulator its
//! vehicles' counters, `teleop vehicle --report`), and the CPU time each
//! process used over the run is read from `/proc`.

use crate::auth::random_key;
use crate::error::{Context, LiveError, Result};
use crate::relay::netsim_config_to_toml;
use crate::session::{
    free_loopback_port, loopback_endpoint, open_session_with, SessionConfig, EPHEMERAL_LOOPBACK,
};
use crate::spawn::{count_vehicles_alive, this_executable, Children, RunDir, StdinUse};
use crate::telemetry::unix_time_of;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};
use teleop_protocol::keys::{self, Topic};
use teleop_protocol::{GroundCounters, KeyRing, Time, VehicleCounters};
use teleop_scenarios::Scenario;

/// How long the processes may take to start and find each other.
const DISCOVERY_TIMEOUT: Duration = Duration::from_secs(60);
/// The start time is this far ahead when written.
const START_LEAD: Duration = Duration::from_millis(300);
/// How long the ground may take to stop after its duration.
const GROUND_STOP_TIMEOUT: Duration = Duration::from_secs(10);

/// What one vehicle of `teleop vehicle --report` counted.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct VehicleReport {
    pub id: u32,
    pub counters: VehicleCounters,
    /// Packets its authentication refused.
    pub rejected: u64,
}

/// What `teleop ground --loop-report` writes.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GroundLoopReport {
    /// Loop iterations that ran the station.
    pub iterations: u64,
    /// Their processing time's percentiles and maximum, us.
    pub p50_us: u32,
    pub p99_us: u32,
    pub max_us: u32,
    /// What the station counted, by vehicle id.
    pub vehicles: BTreeMap<u32, GroundCounters>,
    /// Whether the ground process batched its link traffic
    /// ([`crate::relay::link_batching`]).
    #[serde(default)]
    pub link_batching: bool,
}

impl GroundLoopReport {
    /// The report of `loop_us` (one entry per iteration) and `vehicles`.
    pub fn new(mut loop_us: Vec<u32>, vehicles: BTreeMap<u32, GroundCounters>) -> GroundLoopReport {
        loop_us.sort_unstable();
        let at = |p: f64| match loop_us.len() {
            0 => 0,
            n => loop_us[((n - 1) as f64 * p).round() as usize],
        };
        GroundLoopReport {
            iterations: loop_us.len() as u64,
            p50_us: at(0.5),
            p99_us: at(0.99),
            max_us: loop_us.last().copied().unwrap_or(0),
            vehicles,
            link_batching: crate::relay::link_batching(),
        }
    }
}

/// CPU one process used over the run.
#[derive(Debug, Clone)]
pub struct ProcessCpu {
    /// `netsim`, `fleet` or `ground`.
    pub name: String,
    /// User plus system time over the run, s.
    pub cpu_s: f64,
}

/// One multi-process fleet run.
#[derive(Debug, Clone)]
pub struct FleetProcessRun {
    pub vehicles: u32,
    /// Wall time between the start and the ground's end, s.
    pub run_s: f64,
    pub ground: GroundLoopReport,
    pub fleet: Vec<VehicleReport>,
    pub cpu: Vec<ProcessCpu>,
}

impl FleetProcessRun {
    /// Commands the vehicles acted on at their apply time, of those whose
    /// fate they decided (acted, superseded or dropped as late); `None`
    /// before any.
    pub fn on_time_fraction(&self) -> Option<f64> {
        let (mut on_time, mut decided) = (0u64, 0u64);
        for v in &self.fleet {
            let c = &v.counters;
            on_time += c.cmd_applied.saturating_sub(c.cmd_late);
            decided += c.cmd_applied + c.cmd_superseded + c.cmd_late_dropped;
        }
        (decided > 0).then(|| on_time as f64 / decided as f64)
    }

    /// Commands the vehicles received of those the ground sent.
    pub fn received_fraction(&self) -> Option<f64> {
        let sent: u64 = self.ground.vehicles.values().map(|g| g.commands_sent).sum();
        let received: u64 = self.fleet.iter().map(|v| v.counters.cmd_received).sum();
        (sent > 0).then(|| received as f64 / sent as f64)
    }

    /// Commands sent per vehicle per second of the run.
    pub fn command_rate_hz(&self) -> f64 {
        let sent: u64 = self.ground.vehicles.values().map(|g| g.commands_sent).sum();
        sent as f64 / f64::from(self.vehicles.max(1)) / self.run_s.max(1e-9)
    }
}

/// User plus system CPU time of process `pid` so far, s (`/proc/<pid>/stat`
/// fields 14 and 15, in clock ticks).
fn cpu_seconds(pid: u32) -> Result<f64> {
    let path = format!("/proc/{pid}/stat");
    let text = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
    // The command name (field 2) is in parentheses and may hold spaces.
    let after_name = text.rsplit_once(')').map(|(_, rest)| rest).unwrap_or_default();
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let ticks = |i: usize| fields.get(i).and_then(|f| f.parse::<u64>().ok());
    // After the name, field 3 is at index 0: utime (14) at 11, stime (15) at 12.
    let (Some(user), Some(system)) = (ticks(11), ticks(12)) else {
        return Err(LiveError::refused(format!("{path}: no CPU times in `{}`", text.trim())));
    };
    // SAFETY: sysconf has no preconditions.
    let per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    let per_s = if per_s > 0 { per_s as f64 } else { 100.0 };
    Ok((user + system) as f64 / per_s)
}

/// Runs `scenario` (given also as `scenario_toml`, which the children load)
/// for `duration_s` with the ground, the relay and the whole fleet in one
/// simulator, each its own process; signed unless `insecure`.
pub async fn run_fleet_processes(
    scenario: &Scenario,
    scenario_toml: &str,
    duration_s: f64,
    insecure: bool,
) -> Result<FleetProcessRun> {
    let exe = this_executable()?;
    let dir = RunDir::create()?;
    let verbose = tracing::enabled!(tracing::Level::INFO);
    let mut children = Children::new(dir.path.clone(), verbose);
    let scenario_path = dir.path.join("scenario.toml");
    std::fs::write(&scenario_path, scenario_toml)
        .with_context(|| format!("writing {}", scenario_path.display()))?;
    let netsim_path = dir.path.join("netsim.toml");
    std::fs::write(&netsim_path, netsim_config_to_toml(&scenario.netsim)?)
        .with_context(|| format!("writing {}", netsim_path.display()))?;
    // The ground and the simulator hold the fleet key; each simulated node
    // signs with its own vehicle's key, derived from it.
    let key_args = if insecure {
        vec!["--insecure".to_string()]
    } else {
        let path = dir.path.join("teleop.key");
        let ring = KeyRing::Fleet(random_key()?);
        crate::key_file::write_key_file(&path, ring.to_key_file_contents().as_bytes(), false)?;
        vec!["--key".to_string(), path.display().to_string()]
    };
    let ground_endpoint = loopback_endpoint(free_loopback_port()?);
    let vehicle_endpoint = loopback_endpoint(free_loopback_port()?);
    let path_arg = |p: &Path| p.display().to_string();
    children.spawn_relay(&exe, &netsim_path, scenario.seed, &ground_endpoint, &vehicle_endpoint)?;
    let members = scenario.members();
    let ids: Vec<String> = members.iter().map(|m| m.id.to_string()).collect();
    let fleet_report = dir.path.join("fleet.json");
    let mut fleet_args = vec![
        "vehicle".to_string(),
        "--id".into(),
        ids.join(","),
        "--scenario".into(),
        path_arg(&scenario_path),
        "--report".into(),
        path_arg(&fleet_report),
        "--start-from-stdin".into(),
        "--connect".into(),
        vehicle_endpoint.clone(),
        "--listen".into(),
        EPHEMERAL_LOOPBACK.into(),
    ];
    fleet_args.extend(key_args.iter().cloned());
    children.spawn("fleet", &fleet_args, &exe, StdinUse::StartTimeAndStop)?;
    let ground_report = dir.path.join("ground.json");
    let mut ground_args = vec![
        "ground".to_string(),
        "--scenario".into(),
        path_arg(&scenario_path),
        "--duration".into(),
        duration_s.to_string(),
        "--fleet-known".into(),
        "--loop-report".into(),
        path_arg(&ground_report),
        "--start-from-stdin".into(),
        "--connect".into(),
        ground_endpoint.clone(),
        "--listen".into(),
        EPHEMERAL_LOOPBACK.into(),
    ];
    ground_args.extend(key_args.iter().cloned());
    children.spawn("ground", &ground_args, &exe, StdinUse::StartTimeAndStop)?;

    // Up once every vehicle's token has crossed the relay and the ground
    // subscribes to its setpoints (nothing else on its network does).
    let ground_session = open_session_with(&SessionConfig::connecting(&ground_endpoint)).await?;
    let zerr = |what: &str, e: zenoh::Error| LiveError::refused(format!("{what}: {e}"));
    let ground_probe = ground_session
        .declare_publisher(keys::all_vehicles_key(Topic::Setpoint))
        .await
        .map_err(|e| zerr("declaring the ground probe", e))?;
    let deadline = Instant::now() + DISCOVERY_TIMEOUT;
    loop {
        children.check()?;
        let crossed = count_vehicles_alive(&ground_session).await?;
        let ground_up = ground_probe
            .matching_status()
            .await
            .map_err(|e| zerr("the ground probe's matching status", e))?
            .matching();
        if crossed >= members.len() && ground_up {
            break;
        }
        if Instant::now() > deadline {
            return Err(LiveError::refused(format!(
                "the processes did not find each other within {DISCOVERY_TIMEOUT:?}: {crossed} of {} \
                 vehicles across the relay, ground {}; logs in {}",
                members.len(),
                if ground_up { "up" } else { "not seen" },
                dir.path.display()
            )));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    drop(ground_probe);
    drop(ground_session);

    let released = Instant::now();
    let start = released + START_LEAD;
    children.release(unix_time_of(released) + Time::from_nanos(START_LEAD.as_nanos() as i64))?;
    tokio::time::sleep_until(start.into()).await;
    let pids = children.pids();
    let cpu_at_start: Vec<f64> = pids.iter().map(|(_, pid)| cpu_seconds(*pid)).collect::<Result<_>>()?;
    tracing::info!(vehicles = members.len(), dir = %dir.path.display(), "fleet processes started");
    let end = start + Duration::try_from_secs_f64(duration_s.max(0.0)).unwrap_or(Duration::ZERO);
    while Instant::now() < end {
        children.check()?;
        tokio::time::sleep(Duration::from_millis(100).min(end.saturating_duration_since(Instant::now())))
            .await;
    }
    // Every process, read just as the ground's duration ends (before any
    // stops and writes its report).
    let cpu_at_end: Vec<f64> = pids.iter().map(|(_, pid)| cpu_seconds(*pid)).collect::<Result<_>>()?;
    let run_s = start.elapsed().as_secs_f64();
    children.wait_for_exit("ground", GROUND_STOP_TIMEOUT)?;
    children.stop_all()?;
    let read = |path: &Path| -> Result<String> {
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))
    };
    let ground: GroundLoopReport = serde_json::from_str(&read(&ground_report)?)
        .map_err(|e| LiveError::refused(format!("{}: {e}", ground_report.display())))?;
    let fleet: Vec<VehicleReport> = serde_json::from_str(&read(&fleet_report)?)
        .map_err(|e| LiveError::refused(format!("{}: {e}", fleet_report.display())))?;
    // The children follow this process's batching (`Children::spawn`).
    if ground.link_batching != crate::relay::link_batching() {
        return Err(LiveError::refused(format!(
            "the ground process ran with link batching {}, this bench with {}",
            ground.link_batching,
            crate::relay::link_batching()
        )));
    }
    let cpu = pids
        .iter()
        .zip(cpu_at_start.iter().zip(&cpu_at_end))
        .map(|((name, _), (a, b))| ProcessCpu { name: name.clone(), cpu_s: b - a })
        .collect();
    drop(children);
    dir.remove();
    Ok(FleetProcessRun { vehicles: members.len() as u32, run_s, ground, fleet, cpu })
}
