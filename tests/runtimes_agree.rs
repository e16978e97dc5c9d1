//! Lockstep and live runs of the same scenario agree (issue 7), here with a
//! vehicle clock offset by 3.2 s and drifting 50 ppm, so the live run also
//! exercises ping/pong clock sync end to end.

mod support;

use std::process::Command;

fn run(runtime_flag: Option<&str>, json: &std::path::Path) -> serde_json::Value {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_teleop"));
    cmd.args(["run", scenario, "--quiet", "--rerun", "off", "--json", json.to_str().unwrap()]);
    cmd.args(support::AGREEMENT_SETTINGS);
    cmd.args([
        "--set",
        "vehicle.clock.offset_s=3.2",
        "--set",
        "vehicle.clock.drift_ppm=50",
        "--set",
        "ground.wait_for_clock_estimate=true",
    ]);
    if let Some(flag) = runtime_flag {
        cmd.arg(flag);
    }
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "teleop run failed: {}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

#[test]
fn lockstep_and_live_agree_on_the_metrics() {
    let _serial = support::exclusive();
    let dir = std::env::temp_dir().join(format!("teleop-agree-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let lockstep = run(Some("--lockstep"), &dir.join("lockstep.json"));
    let live = run(None, &dir.join("live.json"));
    assert_eq!(lockstep["runtime"], "lockstep");
    assert_eq!(live["runtime"], "live");
    support::assert_runs_agree(&lockstep, &live);
    // The ground's clock estimate, scored against the simulated vehicle
    // clock for every command. Lockstep: exact exchanges, so only the drift
    // not yet fitted (50 ppm over the seconds before the fit, under 1 ms).
    // Live: bounded by half the asymmetry of the fastest exchanges, a
    // fraction of a millisecond once running, but the first estimate rests
    // on exchanges made while the nodes start, seen up to 12 ms off on this
    // VM. Bound 25 ms: an offset not applied is 3200 ms off.
    let lockstep_error = lockstep["vehicles"][0]["clock_error_max_s"].as_f64().unwrap();
    assert!(lockstep_error < 1e-3, "lockstep clock estimate off by {lockstep_error} s");
    let live_error = live["vehicles"][0]["clock_error_max_s"].as_f64().unwrap();
    assert!(live_error < 0.025, "live clock estimate off by {live_error} s");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `teleop run --tls` (issue 14): the in-process live run with every
/// session over QUIC with mutual TLS and the fleet's access control (the
/// vehicle presenting its own certificate, `vehicle-1`). Its metrics agree with
/// lockstep's as the plain run's do, its log shows the QUIC listeners, and
/// the run's certificate directory is gone after it.
#[test]
fn the_in_process_live_run_over_mutual_tls_agrees_with_lockstep() {
    let _serial = support::exclusive();
    let dir = std::env::temp_dir().join(format!("teleop-agree-tls-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let run = |extra: &[&str], json: &std::path::Path| {
        let child = Command::new(env!("CARGO_BIN_EXE_teleop"))
            .args(["run", scenario, "--quiet", "--rerun", "off", "--json", json.to_str().unwrap()])
            .args(support::AGREEMENT_SETTINGS)
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let pid = child.id();
        let out = child.wait_with_output().unwrap();
        let log = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "teleop run {extra:?} failed: {log}");
        let metrics: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
        (metrics, log, pid)
    };
    let (lockstep, _, _) = run(&["--lockstep"], &dir.join("lockstep.json"));
    let (live, log, pid) = run(&["--tls"], &dir.join("live.json"));
    assert_eq!(live["runtime"], "live");
    support::assert_runs_agree(&lockstep, &live);
    assert!(log.contains("quic/127.0.0.1:"), "no QUIC listener in the run's log:\n{log}");
    assert!(!log.contains("tcp/127.0.0.1:"), "a plain TCP endpoint in a TLS run:\n{log}");
    let prefix = format!("teleop-run-certs-{pid}-");
    let left: Vec<_> = std::fs::read_dir(std::env::temp_dir())
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(left.is_empty(), "the run's certificates were left behind: {left:?}");
    std::fs::remove_dir_all(&dir).unwrap();
}
