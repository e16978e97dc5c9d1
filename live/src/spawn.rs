//! `teleop run SCENARIO --spawn` (issue 7): the live run with every node in
//! its own process. This executable is started as `teleop netsim` (the
//! scenario's `[netsim]`, hub ports picked at run time), one `teleop vehicle`
//! per fleet member and `teleop ground`, all with the scenario file, the
//! same `--set` overrides and a fresh key in a temporary directory. The
//! children hold their run clocks until this process writes one UNIX start
//! time to their stdin, so they start together; every child (the relay
//! too) stops when its stdin closes, which the kernel does when this
//! process ends however it ends, so no child outlives the run.
//!
//! Scoring needs no shared memory: the vehicles publish their truth and
//! the ground a record of every control tick (src/live/telemetry.rs) on
//! local topics, which this process reads through two sessions, one on each
//! hub (a single session on both networks would let gossip join them and
//! bypass the relay). Wall-clock times become run time with t = 0 at the
//! ground's clock start; the recorders are the in-process run's.

use crate::auth::{random_key, LinkAuth, GROUND_LINK_ID};
use crate::error::{Context, LiveError, Result};
use crate::relay::netsim_config_to_toml;
use crate::session::{
    free_loopback_port, loopback_endpoint, open_session_with, SessionConfig, EPHEMERAL_LOOPBACK,
};
use crate::telemetry::{tick_record, truth_state, truth_wrench, unix_time_of};
use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};
use teleop_protocol::keys::{self, Topic};
use teleop_protocol::KeyRing;
use teleop_protocol::{GroundRecord, LinkStats, Message, StatsSource, Time, Truth};
use teleop_scenarios::metrics::DelayPercentiles;
use teleop_scenarios::pipeline::{RunScorer, TruthSample, VehicleFinal};
use teleop_scenarios::recorder::LinkReport;
use teleop_scenarios::scenario::{derive_seed, STREAM_RELAY};
use teleop_scenarios::trace::{RunObserver, VehicleView};
use teleop_scenarios::{RunOutput, Scenario};

/// How long the processes may take to start and find each other.
const DISCOVERY_TIMEOUT: Duration = Duration::from_secs(30);
/// Rate of the vehicles' truth telemetry: the in-process run samples the
/// truth every 1 ms too.
const TRUTH_RATE_HZ: f64 = 1000.0;
/// The start time is this far ahead when written, so every child has read
/// it before it comes.
const START_LEAD: Duration = Duration::from_millis(200);
/// The ground flies this long past the run's end, so scoring ends first.
const GROUND_OVERRUN_S: f64 = 1.0;
/// Period of the scoring loop.
const SAMPLE_PERIOD: Duration = Duration::from_millis(1);
/// How often the children are checked for an early exit.
const CHILD_CHECK_PERIOD: Time = Time::from_millis(100);
/// Lines of a failed child's stderr shown in the error.
const STDERR_TAIL_LINES: usize = 15;
/// How long children get to stop once their stdin closes before they are killed.
const STOP_GRACE: Duration = Duration::from_secs(2);
/// Most telemetry samples taken per loop from one subscription.
const MAX_SAMPLES_PER_LOOP: usize = 4096;

/// What `--spawn` passes on to its children besides the loaded scenario.
#[derive(Debug, Clone)]
pub struct SpawnOptions {
    /// The scenario file, as given to `teleop run`.
    pub scenario_path: PathBuf,
    /// The `--set` overrides, as given (the children load the file the same way).
    pub set: Vec<String>,
    pub trace: bool,
    /// Unsigned packets (no authentication).
    pub insecure: bool,
}

/// Runs `scenario` live with every node in its own process;
/// `observer`, if given, watches it as it goes.
pub async fn run_spawned(
    scenario: &Scenario,
    options: &SpawnOptions,
    progress: &mut dyn FnMut(f64),
    observer: Option<&mut dyn RunObserver>,
) -> Result<RunOutput> {
    let exe = this_executable()?;
    let scenario_path = std::fs::canonicalize(&options.scenario_path)
        .with_context(|| format!("scenario file {}", options.scenario_path.display()))?;
    let dir = RunDir::create()?;
    // Children log warnings and errors to files, or everything to this
    // terminal when this process logs at info (-v).
    let verbose = tracing::enabled!(tracing::Level::INFO);
    let mut children = Children::new(dir.path.clone(), verbose);

    let key = if options.insecure {
        tracing::warn!("authentication is off (--insecure)");
        None
    } else {
        Some(random_key()?)
    };
    // The ground holds the fleet key, each vehicle only its own (derived).
    let key_args = |file: &str, ring: Option<KeyRing>| -> Result<Vec<String>> {
        let Some(ring) = ring else { return Ok(vec!["--insecure".into()]) };
        let path = dir.path.join(file);
        crate::key_file::write_key_file(&path, ring.to_key_file_contents().as_bytes(), false)?;
        Ok(vec!["--key".into(), path.display().to_string()])
    };
    let fleet = key.clone().map(KeyRing::Fleet);
    let ground_auth_args = key_args("teleop.key", fleet.clone())?;
    let netsim_path = dir.path.join("netsim.toml");
    std::fs::write(&netsim_path, netsim_config_to_toml(&scenario.netsim)?)
        .with_context(|| format!("writing {}", netsim_path.display()))?;
    let ground_endpoint = loopback_endpoint(free_loopback_port()?);
    let vehicle_endpoint = loopback_endpoint(free_loopback_port()?);
    let scenario_args = |extra: &[String], auth_args: &[String]| -> Vec<String> {
        let mut args = vec!["--scenario".to_string(), scenario_path.display().to_string()];
        for set in &options.set {
            args.extend(["--set".to_string(), set.clone()]);
        }
        args.extend_from_slice(extra);
        args.extend_from_slice(auth_args);
        args
    };

    children.spawn_relay(&exe, &netsim_path, scenario.seed, &ground_endpoint, &vehicle_endpoint)?;
    // The observer's two sessions, one per network.
    let vehicle_session = open_session_with(&SessionConfig::connecting(&vehicle_endpoint)).await?;
    let ground_session = open_session_with(&SessionConfig::connecting(&ground_endpoint)).await?;
    let zerr = |what: &str, e: zenoh::Error| LiveError::refused(format!("{what}: {e}"));
    let truth_sub = vehicle_session
        .declare_subscriber(keys::all_vehicles_key(Topic::Truth))
        .await
        .map_err(|e| zerr("subscribing to the vehicles' truth", e))?;
    let record_sub = ground_session
        .declare_subscriber(keys::all_vehicles_key(Topic::Record))
        .await
        .map_err(|e| zerr("subscribing to the ground's records", e))?;
    // The ground subscribes to setpoints and nothing else on the ground
    // network does (the topic is local): a match means the ground is up.
    let stats_sub = ground_session
        .declare_subscriber(keys::netsim_stats_key("*"))
        .await
        .map_err(|e| zerr("subscribing to the relay's statistics", e))?;
    let ground_probe = ground_session
        .declare_publisher(keys::all_vehicles_key(Topic::Setpoint))
        .await
        .map_err(|e| zerr("declaring the ground probe", e))?;

    let members = scenario.members();
    for member in &members {
        let id = member.id.to_string();
        let own = fleet
            .as_ref()
            .and_then(|f| f.vehicle_key(member.id))
            .map(|k| KeyRing::Vehicle { id: member.id, key: k });
        let vehicle_auth_args = key_args(&format!("vehicle-{id}.key"), own)?;
        let args = [
            vec!["vehicle".to_string(), "--id".into(), id.clone()],
            scenario_args(
                &[
                    "--telemetry-hz".into(),
                    TRUTH_RATE_HZ.to_string(),
                    "--start-from-stdin".into(),
                    "--connect".into(),
                    vehicle_endpoint.clone(),
                    "--listen".into(),
                    EPHEMERAL_LOOPBACK.into(),
                ],
                &vehicle_auth_args,
            ),
        ]
        .concat();
        children.spawn(&format!("vehicle-{id}"), &args, &exe, StdinUse::StartTimeAndStop)?;
    }
    let ground_args = [
        vec!["ground".to_string()],
        scenario_args(
            &[
                "--duration".into(),
                (scenario.duration_s + GROUND_OVERRUN_S).to_string(),
                "--link-id".into(),
                GROUND_LINK_ID.to_string(),
                "--telemetry".into(),
                "--fleet-known".into(),
                "--start-from-stdin".into(),
                "--connect".into(),
                ground_endpoint.clone(),
                "--listen".into(),
                EPHEMERAL_LOOPBACK.into(),
            ],
            &ground_auth_args,
        ),
    ]
    .concat();
    children.spawn("ground", &ground_args, &exe, StdinUse::StartTimeAndStop)?;

    // Start once every vehicle's token has crossed to the ground network
    // (the relay's paths are up both ways), this observer sees them on the
    // vehicle network, and the ground is on its network.
    let deadline = Instant::now() + DISCOVERY_TIMEOUT;
    loop {
        children.check()?;
        let crossed = count_vehicles_alive(&ground_session).await?;
        let seen = count_vehicles_alive(&vehicle_session).await?;
        let ground_up = ground_probe
            .matching_status()
            .await
            .map_err(|e| zerr("the ground probe's matching status", e))?
            .matching();
        if crossed >= members.len() && seen >= members.len() && ground_up {
            break;
        }
        if Instant::now() > deadline {
            return Err(LiveError::refused(format!(
                "the nodes did not find each other within {DISCOVERY_TIMEOUT:?}: {crossed} of {} vehicles \
                 across the relay, {seen} on the vehicle network, ground {}; logs in {}",
                members.len(),
                if ground_up { "up" } else { "not seen" },
                dir.path.display()
            )));
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let released = Instant::now();
    let start = released + START_LEAD;
    let start_unix = unix_time_of(released) + Time::from_nanos(START_LEAD.as_nanos() as i64);
    children.release(start_unix)?;
    tokio::time::sleep_until(start.into()).await;
    tracing::info!(start_unix_ns = start_unix.as_nanos(), dir = %dir.path.display(), "spawned run started");

    let mut auth = LinkAuth::new(key, GROUND_LINK_ID);
    let mut scorer = RunScorer::new(scenario, options.trace, observer);
    let mut latest: BTreeMap<u32, Latest> = BTreeMap::new();
    let mut link: (Option<LinkStats>, Option<LinkStats>) = (None, None);
    let mut ground_start_unix = start_unix;
    let end = Time::from_secs_f64(scenario.duration_s);
    let mut ticker = crate::clock::Ticker::new(SAMPLE_PERIOD);
    let mut next_progress = 0.0;
    let mut next_check = Time::ZERO;
    let mut diverged = false;
    let mut now = Time::ZERO;
    let ctrl_c = tokio::signal::ctrl_c();
    tokio::pin!(ctrl_c);
    while now < end && !diverged {
        tokio::select! {
            _ = ticker.tick() => {}
            _ = &mut ctrl_c => return Err(LiveError::refused("interrupted")),
        }
        now = Time::from_nanos(i64::try_from(start.elapsed().as_nanos()).unwrap_or(i64::MAX));
        if now >= next_check {
            children.check()?;
            next_check = now + CHILD_CHECK_PERIOD;
        }
        for sample in record_sub.drain().take(MAX_SAMPLES_PER_LOOP) {
            let Some(decoded) = auth.decode(&sample.payload().to_bytes()) else { continue };
            let Message::GroundRecord(record) = decoded.envelope.message else { continue };
            let id = decoded.envelope.vehicle_id;
            ground_start_unix = record.ground_start_unix;
            // The ground clock is the run clock: its times need no mapping.
            scorer.on_prediction(
                id,
                record.now_ground,
                record.apply_at_ground,
                record.apply_at_vehicle,
                record.predicted_position_m.into(),
            );
            latest.entry(id).or_default().on_record(record);
        }
        for sample in truth_sub.drain().take(MAX_SAMPLES_PER_LOOP) {
            let Some(decoded) = auth.decode(&sample.payload().to_bytes()) else { continue };
            let Message::Truth(truth) = decoded.envelope.message else { continue };
            let at = truth.sample_time_unix - ground_start_unix;
            latest.entry(decoded.envelope.vehicle_id).or_default().on_truth(at, truth);
        }
        for sample in stats_sub.drain() {
            // The relay does not sign its statistics (they are informative).
            let Ok(decoded) = teleop_protocol::decode(&sample.payload().to_bytes(), None) else { continue };
            match decoded.envelope.message {
                Message::LinkStats(s) if s.source == StatsSource::NetsimForward => link.0 = Some(s),
                Message::LinkStats(s) if s.source == StatsSource::NetsimBackward => link.1 = Some(s),
                _ => {}
            }
        }
        diverged |= scorer.sample(
            now,
            |id| {
                let (at, truth) = latest.get(&id)?.truth?;
                Some(TruthSample {
                    now: at,
                    truth: truth_state(&truth),
                    view: Some(VehicleView {
                        applied: truth_wrench(&truth),
                        motor_speeds_rad_s: truth.motor_speeds_rad_s,
                        mode: truth.mode,
                    }),
                })
            },
            |id| latest.get(&id)?.record.as_ref().map(tick_record),
        );
        if let (true, (Some(forward), Some(backward))) = (scorer.link_stats_due(now), &link) {
            scorer.on_link_stats(now, &[(None, *forward, *backward)]);
        }
        let fraction = now.as_secs_f64() / scenario.duration_s;
        if fraction >= next_progress {
            progress(fraction.min(1.0));
            next_progress += 0.01;
        }
    }
    progress(1.0);

    // Final counts: the last telemetry of each node.
    let forward_delay =
        Time::from_secs_f64(scenario.ground.forward_delay_nominal_s + scenario.live_transport_margin_s);
    // Every vehicle must have reported its truth: a run scored without it
    // would hide the whole vehicle.
    for member in &members {
        if latest.get(&member.id).is_none_or(|v| v.truth.is_none()) {
            return Err(LiveError::refused(format!(
                "no truth telemetry from vehicle {} during the run; logs in {}",
                member.id,
                dir.path.display()
            )));
        }
    }
    let output = scorer.finish("live-spawn", scenario, now.min(end).as_secs_f64(), |id| {
        let vehicle = latest.remove(&id).unwrap_or_default();
        let Some((truth_at, truth)) = vehicle.truth else {
            return VehicleFinal::counted_by_the_nodes(Default::default(), LinkReport::default());
        };
        // Commands sent within one nominal forward delay of the vehicle's
        // last sample may still be on the link: not lost. (The relay's
        // statistics, which the in-process runtime reads at the end, reach
        // this process only once a second.)
        let cmd_in_flight =
            vehicle.sent_ground.iter().filter(|&&sent| sent + forward_delay > truth_at).count() as u64;
        // States and refusals in flight are not known across processes.
        // The delay percentiles are the ground's last record's (refreshed
        // at most every 100 ms).
        let link = LinkReport {
            ground: vehicle.record.map(|r| r.counters).unwrap_or_default(),
            cmd_in_flight,
            cmd_rejected: truth.counters.rejected,
            state_rejected: vehicle.record.map_or(0, |r| r.counters.rejected),
            forward_delay: vehicle.record.and_then(|r| DelayPercentiles::from_summary(&r.forward_delay)),
            backward_delay: vehicle.record.and_then(|r| DelayPercentiles::from_summary(&r.backward_delay)),
            ..LinkReport::default()
        };
        VehicleFinal::counted_by_the_nodes(truth.counters, link)
    });
    drop(children);
    dir.remove();
    Ok(output)
}

/// One vehicle's newest telemetry.
#[derive(Debug, Default)]
struct Latest {
    /// Run time and contents of the newest truth.
    truth: Option<(Time, Truth)>,
    record: Option<GroundRecord>,
    /// Send times (ground clock) of the recent commands, for the in-flight count.
    sent_ground: VecDeque<Time>,
}

impl Latest {
    /// Send times older than this are dropped (far beyond any link delay).
    const SENT_MEMORY: Time = Time::from_millis(5_000);

    fn on_truth(&mut self, at: Time, truth: Truth) {
        if self.truth.is_none_or(|(last, _)| at >= last) {
            self.truth = Some((at, truth));
        }
    }

    fn on_record(&mut self, record: GroundRecord) {
        self.sent_ground.push_back(record.now_ground);
        while self.sent_ground.front().is_some_and(|&t| t + Self::SENT_MEMORY < record.now_ground) {
            self.sent_ground.pop_front();
        }
        if self.record.is_none_or(|last| record.command_seq >= last.command_seq) {
            self.record = Some(record);
        }
    }
}

/// The file to start the children from. On Linux `/proc/self/exe`, which
/// execs the very binary this process runs even if its file has been
/// replaced since (a rebuild during a run), so the children always match.
pub(crate) fn this_executable() -> Result<PathBuf> {
    let proc_self = Path::new("/proc/self/exe");
    if proc_self.exists() {
        return Ok(proc_self.to_path_buf());
    }
    std::env::current_exe().context("finding this executable")
}

/// How many vehicle liveliness tokens `session` sees.
pub(crate) async fn count_vehicles_alive(session: &zenoh::Session) -> Result<usize> {
    let replies =
        session.liveliness().get(keys::all_vehicles_alive_key()).await.context("liveliness query")?;
    let mut seen = 0;
    while let Ok(reply) = replies.recv_async().await {
        seen += reply.result().is_ok() as usize;
    }
    Ok(seen)
}

/// The run's scratch directory (key file, link file, children's logs):
/// removed after a successful run, kept after a failure for its logs.
pub(crate) struct RunDir {
    pub(crate) path: PathBuf,
}

impl RunDir {
    pub(crate) fn create() -> Result<RunDir> {
        let nanos = unix_time_of(Instant::now()).as_nanos();
        let path = std::env::temp_dir().join(format!("teleop-spawn-{}-{nanos}", std::process::id()));
        std::fs::create_dir_all(&path).with_context(|| format!("creating {}", path.display()))?;
        Ok(RunDir { path })
    }

    pub(crate) fn remove(self) {
        if let Err(error) = std::fs::remove_dir_all(&self.path) {
            tracing::warn!(%error, dir = %self.path.display(), "could not remove the run directory");
        }
    }
}

/// What a child reads on its stdin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StdinUse {
    /// Its run clock's start time, then it stops when stdin closes.
    StartTimeAndStop,
    /// Nothing: it only stops when stdin closes.
    StopOnly,
}

struct Spawned {
    name: String,
    child: Child,
    stdin_use: StdinUse,
    /// Open while the child should run.
    stdin: Option<ChildStdin>,
    /// Where its stderr goes (`None`: inherited).
    log: Option<PathBuf>,
}

/// The run's child processes: stopped (stdin closed, then killed) and
/// waited for when dropped, on every exit path.
pub(crate) struct Children {
    list: Vec<Spawned>,
    dir: PathBuf,
    verbose: bool,
}

impl Children {
    /// No children yet; their logs go to files in `dir`, or to this
    /// terminal when `verbose`.
    pub(crate) fn new(dir: PathBuf, verbose: bool) -> Children {
        Children { list: Vec::new(), dir, verbose }
    }

    /// Starts `exe args` with a piped stdin, used as `stdin_use` says.
    pub(crate) fn spawn(
        &mut self,
        name: &str,
        args: &[String],
        exe: &Path,
        stdin_use: StdinUse,
    ) -> Result<()> {
        let mut command = Command::new(exe);
        if self.verbose {
            command.arg("-v");
        }
        // The transport's batching is the deployment's: children follow this process.
        if crate::relay::link_batching() {
            command.arg("--link-batching");
        }
        command.args(args).stdin(Stdio::piped());
        let log = if self.verbose {
            command.stdout(Stdio::null()).stderr(Stdio::inherit());
            None
        } else {
            let path = self.dir.join(format!("{name}.log"));
            let file =
                std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            command.stdout(Stdio::null()).stderr(Stdio::from(file));
            Some(path)
        };
        let mut child = command.spawn().with_context(|| format!("starting {name} ({})", exe.display()))?;
        tracing::info!(child = name, pid = child.id(), "started");
        let stdin = child.stdin.take();
        self.list.push(Spawned { name: name.to_string(), child, stdin_use, stdin, log });
        Ok(())
    }

    /// Fails if any child has exited, with its status and stderr's tail.
    pub(crate) fn check(&mut self) -> Result<()> {
        for spawned in &mut self.list {
            let status = spawned.child.try_wait().with_context(|| format!("waiting for {}", spawned.name))?;
            if let Some(status) = status {
                return Err(LiveError::refused(format!(
                    "{} exited early ({}){}",
                    spawned.name,
                    describe(status),
                    tail(spawned.log.as_deref())
                )));
            }
        }
        Ok(())
    }

    /// Starts the run's relay, `teleop netsim` with the link file at
    /// `netsim_path`, its seed derived from the run's, listening on the two
    /// networks' endpoints; it stops when its stdin closes.
    pub(crate) fn spawn_relay(
        &mut self,
        exe: &Path,
        netsim_path: &Path,
        run_seed: u64,
        ground_endpoint: &str,
        vehicle_endpoint: &str,
    ) -> Result<()> {
        let args = [
            "netsim".to_string(),
            "--config".into(),
            netsim_path.display().to_string(),
            "--seed".into(),
            derive_seed(run_seed, 0, STREAM_RELAY).to_string(),
            "--ground-listen".into(),
            ground_endpoint.to_string(),
            "--vehicle-listen".into(),
            vehicle_endpoint.to_string(),
            "--stop-on-stdin-close".into(),
        ];
        self.spawn("netsim", &args, exe, StdinUse::StopOnly)
    }

    /// Each child's name and process id.
    pub(crate) fn pids(&self) -> Vec<(String, u32)> {
        self.list.iter().map(|s| (s.name.clone(), s.child.id())).collect()
    }

    /// Waits up to `timeout` for `name` to exit by itself; fails if it
    /// exits with an error or does not exit.
    pub(crate) fn wait_for_exit(&mut self, name: &str, timeout: Duration) -> Result<()> {
        let deadline = Instant::now() + timeout;
        let Some(spawned) = self.list.iter_mut().find(|s| s.name == name) else {
            return Err(LiveError::refused(format!("no child named {name}")));
        };
        loop {
            if let Some(status) =
                spawned.child.try_wait().with_context(|| format!("waiting for {}", spawned.name))?
            {
                if status.success() {
                    return Ok(());
                }
                return Err(LiveError::refused(format!(
                    "{name} failed ({}){}",
                    describe(status),
                    tail(spawned.log.as_deref())
                )));
            }
            if Instant::now() > deadline {
                return Err(LiveError::refused(format!("{name} did not stop within {timeout:?}")));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Closes every child's stdin (they stop), waits for each to exit
    /// cleanly within the grace period and fails naming the first that did
    /// not (its stderr's tail); what still runs is killed on drop.
    pub(crate) fn stop_all(&mut self) -> Result<()> {
        for spawned in &mut self.list {
            spawned.stdin = None;
        }
        let names: Vec<String> = self.list.iter().map(|s| s.name.clone()).collect();
        for name in names {
            self.wait_for_exit(&name, STOP_GRACE)?;
        }
        Ok(())
    }

    /// Writes the start time to every child that waits for one.
    pub(crate) fn release(&mut self, start_unix: Time) -> Result<()> {
        for spawned in self.list.iter_mut().filter(|s| s.stdin_use == StdinUse::StartTimeAndStop) {
            if let Some(stdin) = spawned.stdin.as_mut() {
                writeln!(stdin, "{}", start_unix.as_nanos())
                    .and_then(|_| stdin.flush())
                    .with_context(|| format!("sending the start time to {}", spawned.name))?;
            }
        }
        Ok(())
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        // Closing stdin stops every child cleanly; whatever still runs
        // after the grace period is killed.
        for spawned in &mut self.list {
            spawned.stdin = None;
        }
        let deadline = Instant::now() + STOP_GRACE;
        for spawned in &mut self.list {
            while Instant::now() < deadline && matches!(spawned.child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
        }
        for spawned in &mut self.list {
            let _ = spawned.child.kill();
            let _ = spawned.child.wait();
        }
    }
}

fn describe(status: ExitStatus) -> String {
    match status.code() {
        Some(code) => format!("exit status {code}"),
        None => format!("{status}"),
    }
}

/// The last lines of a child's log, as an error suffix.
fn tail(log: Option<&Path>) -> String {
    let Some(path) = log else { return String::new() };
    let text = std::fs::read_to_string(path).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    let tail = lines[lines.len().saturating_sub(STDERR_TAIL_LINES)..].join("\n");
    if tail.is_empty() {
        format!("; its stderr ({}) is empty", path.display())
    } else {
        format!("; the end of its stderr ({}):\n{tail}", path.display())
    }
}
