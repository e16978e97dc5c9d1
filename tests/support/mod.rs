//! Helpers for the end-to-end tests: `teleop` processes on loopback ports
//! chosen at run time, killed when dropped, and a monitor session that
//! watches the vehicles' state on the vehicle network.
#![allow(dead_code)]

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use teleop_protocol::keys::{self, Topic};
use teleop_protocol::{decode, Message, State};

/// A `teleop` child process, killed on drop.
pub struct Node {
    pub name: String,
    child: Child,
}

impl Node {
    pub fn spawn(name: &str, args: &[&str], dir: &Path) -> Node {
        Node::spawn_command(name, Command::new(env!("CARGO_BIN_EXE_teleop")), args, dir)
    }

    /// [`Node::spawn`] in the Linux network namespace `netns` (`ip netns
    /// exec`, which execs the node: the child is the node itself).
    pub fn spawn_in(netns: &str, name: &str, args: &[&str], dir: &Path) -> Node {
        let mut command = Command::new("ip");
        command.args(["netns", "exec", netns, env!("CARGO_BIN_EXE_teleop")]);
        Node::spawn_command(name, command, args, dir)
    }

    /// [`Node::spawn`] under a program that execs it (`prefix`, e.g.
    /// `setpriv` with its options): the child is the node itself.
    pub fn spawn_under(prefix: &[&str], name: &str, args: &[&str], dir: &Path) -> Node {
        let mut command = Command::new(prefix[0]);
        command.args(&prefix[1..]).arg(env!("CARGO_BIN_EXE_teleop"));
        Node::spawn_command(name, command, args, dir)
    }

    /// A shell command line (`sh -c`, which execs its last command: the
    /// child is the node itself), with a leading `teleop` meaning this
    /// build's binary.
    pub fn spawn_shell(name: &str, line: &str, dir: &Path) -> Node {
        let line = line
            .trim_start()
            .strip_prefix("teleop ")
            .map_or(line.to_string(), |rest| format!("exec '{}' {rest}", env!("CARGO_BIN_EXE_teleop")));
        let mut command = Command::new("sh");
        command.args(["-c", &line]);
        Node::spawn_command(name, command, &[], dir)
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    fn spawn_command(name: &str, mut command: Command, args: &[&str], dir: &Path) -> Node {
        let log = std::fs::File::create(dir.join(format!("{name}.log"))).expect("log file");
        let child = command
            .args(args)
            .current_dir(dir)
            .env("RUST_LOG", "info,teleop_live::ground_node=debug")
            .stdout(Stdio::from(log.try_clone().expect("log file")))
            .stderr(Stdio::from(log))
            .spawn()
            .expect("teleop starts");
        Node { name: name.to_string(), child }
    }

    /// Its exit status, if it has exited.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Stops the process as Ctrl-C would (SIGINT: it prints its summary and
    /// exits) and waits up to `timeout` for it; killed if it has not.
    pub fn interrupt(mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill").args(["-INT", &self.child.id().to_string()]).status();
        self.wait_exit(timeout)
    }

    /// Waits up to `timeout` for the process to exit by itself.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some(status) = self.exited() {
                return Some(status);
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        None
    }

    /// Kills the process at once (SIGKILL: a crash, not a clean stop).
    pub fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A `teleop netsim` relay between a ground-side and a vehicle-side network
/// on fresh loopback ports, given half a second to listen.
pub struct Relay {
    pub node: Node,
    pub ground_ep: String,
    pub vehicle_ep: String,
}

pub fn spawn_relay(dir: &Path, delay: &str, jitter: &str) -> Relay {
    let (ground_ep, vehicle_ep) = (endpoint(free_port()), endpoint(free_port()));
    let node = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--delay",
            delay,
            "--jitter",
            jitter,
            "--ground-listen",
            &ground_ep,
            "--vehicle-listen",
            &vehicle_ep,
        ],
        dir,
    );
    std::thread::sleep(Duration::from_millis(500));
    Relay { node, ground_ep, vehicle_ep }
}

/// `teleop vehicle` arguments: vehicle `id` signing with `key`, connected
/// to the relay's vehicle side, then `extra`.
pub fn vehicle_args<'a>(id: &'a str, key: &'a str, vehicle_ep: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args =
        vec!["vehicle", "--id", id, "--key", key, "--connect", vehicle_ep, "--listen", "tcp/127.0.0.1:0"];
    args.extend_from_slice(extra);
    args
}

/// `teleop ground` arguments: signing with `key`, connected to the relay's
/// ground side, flying every vehicle to a hover reference, then `extra`
/// (the reference's position among them).
pub fn hover_ground_args<'a>(ground_ep: &'a str, key: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "ground",
        "--key",
        key,
        "--connect",
        ground_ep,
        "--listen",
        "tcp/127.0.0.1:0",
        "--set",
        "ground.reference.kind=\"hover\"",
    ];
    args.extend_from_slice(extra);
    args
}

/// A loopback port free now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

pub fn endpoint(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// A scratch directory with a fresh key file `k.key`.
pub fn workdir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("teleop-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let status = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["keygen", "k.key"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(status.status.success(), "keygen: {status:?}");
    dir
}

/// Watches state packets on a network (parsed, not verified), records the
/// command packets seen there (as bytes, for replay), and publishes
/// whatever a test forges.
pub struct Monitor {
    runtime: tokio::runtime::Runtime,
    session: zenoh::Session,
    _states: zenoh::pubsub::Subscriber<()>,
    _commands: zenoh::pubsub::Subscriber<()>,
    /// States and commands are recorded by callbacks, not bounded
    /// channels: a full channel blocks the zenoh thread delivering to it,
    /// and with it every session of this process (a test's own stranger
    /// among them, which then stops reading its sockets).
    states: Sink,
    captured: Sink,
}

type Sink = std::sync::Arc<std::sync::Mutex<Vec<Vec<u8>>>>;

/// Most packets a monitor records of each kind between drains.
const MAX_CAPTURED: usize = 100_000;

/// A subscriber callback recording payloads into `sink`, up to `MAX_CAPTURED`.
fn record_into(sink: Sink) -> impl Fn(zenoh::sample::Sample) + Send + Sync + 'static {
    move |sample| {
        let mut sink = sink.lock().unwrap();
        if sink.len() < MAX_CAPTURED {
            sink.push(sample.payload().to_bytes().to_vec());
        }
    }
}

impl Monitor {
    pub fn connect(endpoint: &str) -> Monitor {
        let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
        let (states, captured) = (Sink::default(), Sink::default());
        let (session, state_sub, command_sub) = runtime.block_on(async {
            let mut config = zenoh::Config::default();
            config.insert_json5("mode", "\"peer\"").unwrap();
            config.insert_json5("connect/endpoints", &format!("[\"{endpoint}\"]")).unwrap();
            config.insert_json5("scouting/multicast/enabled", "false").unwrap();
            let session = zenoh::open(config).await.unwrap();
            let subscribe = |topic: Topic, sink: &Sink| {
                session.declare_subscriber(keys::all_vehicles_key(topic)).callback(record_into(sink.clone()))
            };
            let state_sub = subscribe(Topic::State, &states).await.unwrap();
            let command_sub = subscribe(Topic::Cmd, &captured).await.unwrap();
            (session, state_sub, command_sub)
        });
        Monitor { runtime, session, _states: state_sub, _commands: command_sub, states, captured }
    }

    /// Every command packet seen so far, as it was on the wire.
    pub fn drain_commands(&self) -> Vec<Vec<u8>> {
        std::mem::take(&mut *self.captured.lock().unwrap())
    }

    /// Publishes `bytes` on `key` (a forgery or a replay).
    pub fn put(&self, key: &str, bytes: Vec<u8>) {
        self.runtime.block_on(async { self.session.put(key, bytes).await.unwrap() });
    }

    /// Every state received so far: (vehicle id, state).
    pub fn drain(&self) -> Vec<(u32, State)> {
        std::mem::take(&mut *self.states.lock().unwrap())
            .into_iter()
            .filter_map(|bytes| {
                let envelope = decode(&bytes, None).ok()?.envelope;
                match envelope.message {
                    Message::State(state) => Some((envelope.vehicle_id, state)),
                    _ => None,
                }
            })
            .collect()
    }

    /// Waits up to `timeout` for a state of `id` satisfying `pred`.
    pub fn wait_for(&self, id: u32, timeout: Duration, pred: impl Fn(&State) -> bool) -> Option<State> {
        let deadline = Instant::now() + timeout;
        while Instant::now() < deadline {
            if let Some((_, s)) = self.drain().into_iter().rev().find(|(i, s)| *i == id && pred(s)) {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

impl Monitor {
    /// Vehicle `id` over the next second, for failure messages: the range
    /// of its position (an offset or an oscillation) and its last mode.
    pub fn describe_latest(&self, id: u32) -> String {
        self.drain();
        std::thread::sleep(Duration::from_secs(1));
        let states: Vec<State> = self.drain().into_iter().filter(|(i, _)| *i == id).map(|(_, s)| s).collect();
        let Some(last) = states.last() else { return format!("no state of vehicle {id} in the last second") };
        let range = |axis: usize| {
            let values = states.iter().map(|s| s.position_m[axis]);
            let (lo, hi) =
                values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
            format!("{lo:.3}..{hi:.3}")
        };
        format!(
            "vehicle {id} over the last second: x {} y {} z {} m, mode {:?}, {} states",
            range(0),
            range(1),
            range(2),
            last.mode,
            states.len()
        )
    }

    /// Waits up to `timeout` until vehicle `id` has stayed within `band_m`
    /// of `target` for `hold` of its own sample time; returns how long it took.
    pub fn wait_settled(
        &self,
        id: u32,
        target: [f64; 3],
        band_m: f64,
        hold: Duration,
        timeout: Duration,
    ) -> Option<Duration> {
        let start = Instant::now();
        let mut inside_since: Option<i64> = None;
        while start.elapsed() < timeout {
            for (_, s) in self.drain().into_iter().filter(|(i, _)| *i == id) {
                let t = s.sample_time_vehicle.as_nanos();
                if distance(s.position_m, target) > band_m {
                    inside_since = None;
                } else if let Some(since) = inside_since {
                    if t - since >= hold.as_nanos() as i64 {
                        return Some(start.elapsed());
                    }
                } else {
                    inside_since = Some(t);
                }
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }
}

pub fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

// Reading .rrd files back with Rerun's own reader: the `rerun` CLI of the
// rerun-sdk Python package (0.36.3, the SDK's version), run as
// `python -m rerun` from the tests' own environment (teleop-testkit).

/// Entity path -> (data columns, rows), from `rerun rrd print`; the rows
/// leave out a series' static style (`SeriesLines`).
pub type Entities = BTreeMap<String, (Vec<String>, u64)>;

/// `rerun rrd verify` passes, and `rerun rrd print` lists every chunk:
/// `Chunk(..) with N rows (..) - /entity - data columns: [A:b, C:d]`.
pub fn read_back(rrd: &Path) -> Entities {
    read(rrd, true)
}

/// `rerun rrd print` of `rrd`; `verify`: also `rerun rrd verify` it (a file
/// still being written by a server has no footer yet, so no verify there).
pub fn read(rrd: &Path, verify: bool) -> Entities {
    let rerun = |args: &[&str]| {
        teleop_testkit::python_module("rerun")
            .args(args)
            .output()
            .expect("the `rerun` CLI of the test environment runs")
    };
    let verified =
        if verify { rerun(&["rrd", "verify", rrd.to_str().unwrap()]) } else { rerun(&["--version"]) };
    assert!(
        verified.status.success(),
        "rerun rrd verify failed: {}{}",
        String::from_utf8_lossy(&verified.stdout),
        String::from_utf8_lossy(&verified.stderr)
    );
    let version = rerun(&["--version"]);
    let version = String::from_utf8_lossy(&version.stdout);
    assert!(version.contains("0.36.3"), "the reader must be the SDK's version 0.36.3, got {version}");
    let print = rerun(&["rrd", "print", "--continue-on-error", "true", rrd.to_str().unwrap()]);
    assert!(print.status.success(), "rerun rrd print failed: {}", String::from_utf8_lossy(&print.stderr));
    let mut entities = Entities::new();
    for line in String::from_utf8_lossy(&print.stdout).lines() {
        let Some(rest) = line.strip_prefix("Chunk(") else { continue };
        let rows: u64 = rest
            .split(" with ")
            .nth(1)
            .and_then(|r| r.split(' ').next())
            .and_then(|n| n.parse().ok())
            .unwrap_or_else(|| panic!("chunk line without a row count: {line}"));
        let mut parts = rest.split(" - ");
        let _ = parts.next();
        let path = parts.next().unwrap_or_else(|| panic!("chunk line without a path: {line}")).to_string();
        let columns = parts
            .next()
            .and_then(|c| c.strip_prefix("data columns: ["))
            .and_then(|c| c.strip_suffix(']'))
            .map(|c| {
                c.split(|ch: char| ch == ',' || ch.is_whitespace())
                    .filter(|s| !s.is_empty())
                    .map(str::to_string)
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default();
        let entry = entities.entry(path).or_default();
        // A series' static style (its name and colour) is not a data row.
        let style_only = !columns.is_empty() && columns.iter().all(|c| c.starts_with("SeriesLines:"));
        if !style_only {
            entry.1 += rows;
        }
        for column in columns {
            if !entry.0.contains(&column) {
                entry.0.push(column);
            }
        }
    }
    entities
}

/// `(run_time s, translation)` of every `Transform3D` row of `entity`
/// (e.g. `/world/v1/true`) in `rrd`, in time order, from the tables of
/// `rerun rrd print -vvv` (run times as ISO 8601 durations, `PT1.25S`).
pub fn translations(rrd: &Path, entity: &str) -> Vec<(f64, [f64; 3])> {
    let print = teleop_testkit::python_module("rerun")
        .args(["rrd", "print", "-vvv", rrd.to_str().unwrap()])
        .output()
        .expect("the `rerun` CLI of the test environment runs");
    assert!(print.status.success(), "rerun rrd print failed: {}", String::from_utf8_lossy(&print.stderr));
    let text = String::from_utf8_lossy(&print.stdout);
    let mut rows = Vec::new();
    let mut inside = false;
    let mut columns: Vec<String> = Vec::new();
    for line in text.lines() {
        if line.starts_with("Chunk(") {
            inside = line.contains(&format!(" - {entity} - "));
            columns.clear();
            continue;
        }
        if !inside {
            continue;
        }
        let cells: Vec<String> = line
            .split('┆')
            .map(|c| c.trim_matches(|ch: char| ch == '│' || ch.is_whitespace()).to_string())
            .collect();
        if cells.len() < 2 {
            continue;
        }
        if cells[0] == "RowId" {
            columns = cells;
            continue;
        }
        if !cells[0].starts_with("row_") {
            continue;
        }
        let cell = |name: &str| columns.iter().position(|c| c == name).map(|i| cells[i].as_str());
        let (Some(time), Some(translation)) = (cell("run_time"), cell("Transform3D:translation")) else {
            continue;
        };
        let Some(t_s) = iso_duration_s(time) else { continue };
        let numbers: Vec<f64> = translation
            .trim_matches(|c| c == '[' || c == ']')
            .split(',')
            .filter_map(|v| v.trim().parse().ok())
            .collect();
        if let [x, y, z] = numbers[..] {
            rows.push((t_s, [x, y, z]));
        }
    }
    rows.sort_by(|a, b| a.0.total_cmp(&b.0));
    rows
}

/// `P0D`, `PT0.034S`, `PT1M2.5S` as seconds.
fn iso_duration_s(text: &str) -> Option<f64> {
    if text == "P0D" {
        return Some(0.0);
    }
    let rest = text.strip_prefix("PT")?;
    let (minutes, rest) = match rest.split_once('M') {
        Some((m, r)) => (m.parse::<f64>().ok()?, r),
        None => (0.0, rest),
    };
    let seconds = match rest.strip_suffix('S') {
        Some(s) => s.parse::<f64>().ok()?,
        None if rest.is_empty() => 0.0,
        None => return None,
    };
    Some(minutes * 60.0 + seconds)
}

pub fn has(entities: &Entities, path: &str, archetype: &str) -> bool {
    entities.get(path).is_some_and(|(columns, _)| columns.iter().any(|c| c.starts_with(archetype)))
}

/// Rows of `archetype` data logged at `path` (static and timed together).
pub fn rows(entities: &Entities, path: &str) -> u64 {
    entities.get(path).map_or(0, |(_, rows)| *rows)
}

/// One heavy live test at a time within a test binary: each starts several
/// processes (or a whole live run) on a 2-core machine, and in parallel
/// their 1 kHz loops starve one another.
pub fn exclusive() -> std::sync::MutexGuard<'static, ()> {
    static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());
    SERIAL.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// The lockstep-vs-live comparisons run `scenarios/ch5-regulation.toml`
/// from a level start instead of its 45-degree roll, pitch and yaw: from
/// the tilted start the vehicle falls sideways until the first command
/// acts, and the recovery is so close to the edge that 4 ms of unmodelled
/// delay plus 4 ms of jitter moves lockstep's RMS by 40 % (8 ms: it
/// diverges). That measures the scenario's margin, not whether the
/// runtimes agree; from the level start the same perturbations move
/// lockstep's RMS by under 10 %.
pub const AGREEMENT_SETTINGS: [&str; 2] = ["--set", "vehicle.initial.euler_zyx_rad=[0.0,0.0,0.0]"];

/// Lockstep and live metrics (`teleop run --json`) of the same scenario
/// agree. Tolerances:
/// - RMS position error within 25 % per axis: the live loops run on a
///   VM's timers (control 600-950 Hz instead of 1 kHz, commands a few
///   ms late now and then); in 10 live runs on this 2-core VM the RMS
///   differed from lockstep by 0-18 %. A broken clock estimate or
///   prediction diverges (tens of metres), far outside it.
/// - settling time within 1.5 s: it is the last exit from the 2 cm band,
///   on the tail of a slow oscillation, which a millimetre can move by up
///   to half a period (about 1 s).
pub fn assert_runs_agree(lockstep: &serde_json::Value, live: &serde_json::Value) {
    assert_eq!(lockstep["stable"], true, "lockstep run unstable: {lockstep}");
    assert_eq!(live["stable"], true, "live run unstable: {live}");
    let (a, b) = (&lockstep["vehicles"][0], &live["vehicles"][0]);
    for axis in 0..3 {
        let (ra, rb) =
            (a["rms_position_m"][axis].as_f64().unwrap(), b["rms_position_m"][axis].as_f64().unwrap());
        assert!((ra - rb).abs() <= 0.25 * ra, "axis {axis}: rms lockstep {ra} vs live {rb}");
        let sa = a["settling_time_s"][axis].as_f64().unwrap();
        let sb = b["settling_time_s"][axis].as_f64().unwrap_or(f64::INFINITY);
        assert!((sa - sb).abs() <= 1.5, "axis {axis}: settling lockstep {sa} s vs live {sb} s");
    }
}

/// A log file's text without its terminal colour codes (`ESC [ ... m`),
/// so fields read `to=Remote`.
pub fn plain_log(path: &std::path::Path) -> String {
    let text = std::fs::read_to_string(path).unwrap();
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            for d in chars.by_ref() {
                if d == 'm' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// The ground's refusals of what no vehicle of the fleet sends: unsigned,
/// badly signed, malformed or wrong-direction packets (a stranger's would
/// be these). Replay refusals are left out: a state signed just before
/// the ground started, in flight when it did, is refused as "signed before
/// start", and that is the vehicle's own packet, not a stranger's.
pub fn strangers_refused_by_the_ground(ground_log: &str) -> u64 {
    let line = ground_log
        .lines()
        .find(|l| l.starts_with("packets refused: "))
        .unwrap_or_else(|| panic!("{ground_log}"));
    ["unsigned ", "bad signature ", "malformed ", "wrong direction "]
        .iter()
        .map(|word| {
            let rest = line.split(word).nth(1).unwrap_or_else(|| panic!("{line}"));
            rest.split_whitespace().next().unwrap().parse::<u64>().unwrap()
        })
        .sum()
}
