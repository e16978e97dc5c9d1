//! `teleop run --spawn` end to end (issue 7): the scenario with every node
//! in its own process, scored from their telemetry, agrees with the
//! lockstep run; a child that dies fails the run; no process is left
//! behind, even when the orchestrator itself is killed.

mod support;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const SCENARIO: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
/// Long enough to settle (about 4.5 s) with a margin; the whole 15 s adds
/// nothing to the comparison.
const DURATION: &str = "duration_s=6.0";

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("teleop-spawn-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A scenario name no other process uses: every child's command line
/// carries it (as a `--set`), so leftovers can be found in /proc.
fn marker(name: &str) -> String {
    format!("spawn-test-{name}-{}", std::process::id())
}

fn teleop_run(extra: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_teleop")).arg("run").arg(SCENARIO).args(extra).output().unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// Processes whose command line contains `marker` (Linux /proc).
fn processes_with(marker: &str) -> Vec<(u32, String)> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        let Ok(raw) = std::fs::read(entry.path().join("cmdline")) else { continue };
        let cmdline = String::from_utf8_lossy(&raw).replace('\0', " ");
        if cmdline.contains(marker) {
            found.push((pid, cmdline));
        }
    }
    found
}

#[test]
fn a_spawned_run_agrees_with_lockstep_and_writes_its_trace() {
    let _serial = support::exclusive();
    let dir = scratch("agree");
    let name = marker("agree");
    let name_set = format!("name=\"{name}\"");
    let (spawn_json, trace) = (dir.join("spawn.json"), dir.join("trace.csv"));
    let rrd = dir.join("spawn.rrd");
    let rrd_target = format!("save={}", rrd.display());
    let spawned = teleop_run(&[
        "--spawn",
        "--quiet",
        "--rerun",
        &rrd_target,
        "--json",
        spawn_json.to_str().unwrap(),
        "--trace",
        trace.to_str().unwrap(),
        "--set",
        DURATION,
        "--set",
        &name_set,
        support::AGREEMENT_SETTINGS[0],
        support::AGREEMENT_SETTINGS[1],
    ]);
    assert!(
        spawned.status.success(),
        "teleop run --spawn failed: {}",
        String::from_utf8_lossy(&spawned.stderr)
    );
    assert_eq!(processes_with(&name), vec![], "children left behind");
    let lockstep_json = dir.join("lockstep.json");
    let lockstep = teleop_run(&[
        "--lockstep",
        "--quiet",
        "--rerun",
        "off",
        "--json",
        lockstep_json.to_str().unwrap(),
        "--set",
        DURATION,
        support::AGREEMENT_SETTINGS[0],
        support::AGREEMENT_SETTINGS[1],
    ]);
    assert!(lockstep.status.success(), "lockstep: {}", String::from_utf8_lossy(&lockstep.stderr));

    let (spawned, lockstep) = (json(&spawn_json), json(&lockstep_json));
    assert_eq!(spawned["runtime"], "live-spawn");
    support::assert_runs_agree(&lockstep, &spawned);
    let b = &spawned["vehicles"][0];
    // Every node's counters reached the observer: commands and states flowed.
    let packets = &b["packets"];
    let sent = packets["cmd_sent"].as_u64().unwrap();
    assert!(sent > 1000, "{sent} commands in 6 s at a 1 kHz control rate");
    assert!(packets["cmd_applied"].as_u64().unwrap() * 10 > sent * 8, "{packets}");
    assert!(packets["state_received"].as_u64().unwrap() > 1000, "{packets}");
    // The ground process's delay percentiles reach the spawned run's
    // metrics through its records (issue 12), and agree with lockstep's
    // within 10 ms (the same nominal link; the live one adds the transport).
    for direction in ["forward_delay", "backward_delay"] {
        let (d, l) = (&b[direction], &lockstep["vehicles"][0][direction]);
        assert!(d["samples"].as_u64().unwrap_or(0) > 100, "{direction}: {d}");
        let (p50, lockstep_p50) = (d["p50_s"].as_f64().unwrap(), l["p50_s"].as_f64().unwrap());
        assert!((p50 - lockstep_p50).abs() < 0.010, "{direction}: spawned {d}, lockstep {l}");
        assert!(d["p99_5_s"].as_f64().unwrap() >= p50 && d["max_s"].as_f64().unwrap() >= p50, "{d}");
    }
    assert_eq!(b["playout_delay"]["cap_events"], 0, "{}", b["playout_delay"]);

    let csv = std::fs::read_to_string(&trace).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let (t_col, id_col, pred_col) = (
        header.iter().position(|h| *h == "t_s").unwrap(),
        header.iter().position(|h| *h == "id").unwrap(),
        header.iter().position(|h| *h == "pred_x_m").unwrap(),
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.len() > 100, "only {} trace rows over 6 s", rows.len());
    assert!(rows.iter().all(|r| r[id_col] == "1"), "rows of vehicle 1 only");
    let last_t: f64 = rows.last().unwrap()[t_col].parse().unwrap();
    assert!(last_t > 5.0, "the trace ends at {last_t} s of 6");
    assert!(rows.iter().any(|r| !r[pred_col].is_empty()), "the ground's predictions reach the trace");
    // The Rerun log of a spawned run: the truth and the ground's view, from
    // the nodes' telemetry.
    let entities = support::read_back(&rrd);
    for kind in ["true", "measured", "predicted", "reference"] {
        let pose = format!("/world/v1/{kind}");
        assert!(support::has(&entities, &pose, "Transform3D"), "{pose}: {entities:#?}");
    }
    assert!(support::has(&entities, "/plots/v1/prediction_error_m", "Scalars"));
    assert!(support::has(&entities, "/plots/v1/playout_capped", "Scalars"));
    assert!(support::has(&entities, "/links/forward/delay_s/p50", "Scalars"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_child_that_dies_fails_the_run_and_nothing_is_left_behind() {
    let _serial = support::exclusive();
    let name = marker("kill");
    let name_set = format!("name=\"{name}\"");
    let mut run = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args([
            "run",
            SCENARIO,
            "--spawn",
            "--quiet",
            "--rerun",
            "off",
            "--set",
            "duration_s=60",
            "--set",
            &name_set,
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait for the vehicle process, give the run a moment, then kill it.
    let deadline = Instant::now() + Duration::from_secs(30);
    let vehicle = loop {
        let found = processes_with(&name).into_iter().find(|(_, cmd)| cmd.contains(" vehicle --id 1 "));
        if let Some((pid, _)) = found {
            break pid;
        }
        assert!(Instant::now() < deadline, "no vehicle process appeared");
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_secs(2));
    let killed = Command::new("kill").args(["-KILL", &vehicle.to_string()]).status().unwrap();
    assert!(killed.success());

    let deadline = Instant::now() + Duration::from_secs(20);
    let status = loop {
        if let Some(status) = run.try_wait().unwrap() {
            break status;
        }
        if Instant::now() > deadline {
            let _ = run.kill();
            panic!("the run did not end after its vehicle died");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut stderr = String::new();
    std::io::Read::read_to_string(run.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "the run succeeded without its vehicle: {stderr}");
    assert!(stderr.contains("vehicle-1 exited early"), "the error names the child: {stderr}");
    assert!(stderr.contains("SIGKILL") || stderr.contains("signal"), "and how it ended: {stderr}");
    assert_eq!(processes_with(&name), vec![], "children left behind");
}

/// The pids of `parent`'s live children (Linux /proc; zombies count as gone).
fn live_children_of(parent: u32) -> Vec<u32> {
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else { continue };
        if let Some((state, ppid)) = state_and_parent(pid) {
            if ppid == parent && state != 'Z' {
                found.push(pid);
            }
        }
    }
    found
}

/// A process's state letter and parent pid, from /proc/PID/stat (the fields
/// after the parenthesised command name); `None` once it is gone.
fn state_and_parent(pid: u32) -> Option<(char, u32)> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    let mut fields = stat[stat.rfind(')')? + 1..].split_whitespace();
    let state = fields.next()?.chars().next()?;
    Some((state, fields.next()?.parse().ok()?))
}

#[test]
fn killing_the_orchestrator_stops_every_child() {
    let _serial = support::exclusive();
    let mut run = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["run", SCENARIO, "--spawn", "--quiet", "--rerun", "off", "--set", "duration_s=60"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The relay, one vehicle and the ground.
    let deadline = Instant::now() + Duration::from_secs(30);
    let children = loop {
        let children = live_children_of(run.id());
        if children.len() == 3 {
            break children;
        }
        assert!(Instant::now() < deadline, "children after 30 s: {children:?}");
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_secs(1));
    // SIGKILL: the orchestrator runs no clean-up of its own.
    run.kill().unwrap();
    run.wait().unwrap();

    // Each child sees its stdin close and stops; the relay and the ground
    // close their zenoh sessions (2 s timeout each), so 10 s is ample.
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let alive: Vec<u32> = children
            .iter()
            .copied()
            .filter(|&pid| state_and_parent(pid).is_some_and(|(s, _)| s != 'Z'))
            .collect();
        if alive.is_empty() {
            break;
        }
        if Instant::now() > deadline {
            for pid in &alive {
                let _ = Command::new("kill").args(["-KILL", &pid.to_string()]).status();
            }
            panic!("children outlived their orchestrator: {alive:?}");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}
