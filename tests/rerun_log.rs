//! The Rerun log (issue 7): `teleop run --rerun save=PATH` in both runtimes,
//! and `teleop ground --rerun`, read back with Rerun's own reader, the
//! `rerun` CLI of the `rerun-sdk` Python package pinned to the SDK's version
//! (0.36.3, from the tests' own environment: teleop-testkit). Without it these tests fail, they do not
//! skip.

mod support;

use std::path::Path;
use std::process::Command;
use support::{endpoint, free_port, has, read, read_back, rows, workdir, Entities, Node};

/// Rows per second asked of the log in these tests.
const RATE_HZ: f64 = 20.0;

/// A one-second lockstep run: cut long before it could settle, so it is
/// not expected to (exit 0, not 3).
const CUT_RUN: [&str; 4] = ["--set", "duration_s=1", "--set", "metrics.expect_settled=false"];

fn run_scenario(dir: &Path, rrd: &Path, extra: &[&str]) {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .current_dir(dir)
        .args(["run", scenario, "--quiet", "--set", "duration_s=3", "--set", "metrics.expect_settled=false"])
        .args(["--rerun", &format!("save={}", rrd.display()), "--rerun-rate", &RATE_HZ.to_string()])
        .args(extra)
        .output()
        .unwrap();
    assert!(out.status.success(), "teleop run failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// What both runtimes log for the ch5 regulation's one vehicle.
fn assert_run_entities(entities: &Entities) {
    for kind in ["true", "measured", "predicted", "reference"] {
        let pose = format!("/world/v1/{kind}");
        assert!(has(entities, &pose, "Transform3D"), "{pose} transform missing: {entities:#?}");
        assert!(has(entities, &pose, "LineStrips3D"), "{pose} shape missing");
        let path = format!("/world/v1/paths/{kind}");
        assert!(has(entities, &path, "LineStrips3D"), "{path} missing");
    }
    for plot in [
        "position_error_m/x",
        "position_error_m/norm",
        "prediction_error_m",
        "measurement_age_s",
        "thrust_n/applied",
        "torque_nm/applied_x",
        "torque_nm/applied_z",
        "motor_rad_s/1",
        "motor_rad_s/4",
    ] {
        let path = format!("/plots/v1/{plot}");
        assert!(has(entities, &path, "Scalars"), "{path} missing");
        // Named and coloured (issue 17): its style logged with it.
        assert!(has(entities, &path, "SeriesLines:names"), "{path} has no series name");
    }
    assert!(has(entities, "/events/v1", "TextLog"), "mode events missing");
}

/// The viewer's layout (issue 17) in `rrd`: a viewport, the 3D world and
/// the events, four time series for each of `vehicles` and three for the
/// links, named in words (from `rerun rrd print -vvv`'s tables).
fn assert_blueprint(rrd: &Path, entities: &Entities, vehicles: &[u32]) {
    assert!(has(entities, "/viewport", "ViewportBlueprint:root_container"), "no blueprint: {entities:#?}");
    assert!(has(entities, "/time_panel", "TimePanelBlueprint:timeline"));
    let views = entities.iter().filter(|(path, (columns, _))| {
        path.starts_with("/view/") && columns.iter().any(|c| c == "ViewBlueprint:class_identifier")
    });
    assert_eq!(views.count(), 2 + 4 * vehicles.len() + 3, "views in the blueprint");
    let print =
        teleop_testkit::python_module("rerun").args(["rrd", "print", "-vvv"]).arg(rrd).output().unwrap();
    let text = String::from_utf8_lossy(&print.stdout);
    let mut names =
        vec!["world: true (white), measured (orange), predicted (blue), reference (green)".to_string()];
    for id in vehicles {
        for plot in [
            "position error (m)",
            "prediction error (m)",
            "measurement age and playout delay (s)",
            "thrust (N)",
        ] {
            names.push(format!("vehicle {id}: {plot}"));
        }
    }
    names.extend(["link delay (s)", "link packets", "ground loop time (us)"].map(String::from));
    for name in names {
        assert!(text.contains(&name), "no view named `{name}` in the blueprint");
    }
}

#[test]
fn lockstep_run_saves_a_readable_rrd_with_every_entity_at_the_asked_rate() {
    let dir = workdir("rerun-lockstep");
    let rrd = dir.join("lockstep.rrd");
    run_scenario(&dir, &rrd, &["--lockstep"]);
    let entities = read_back(&rrd);
    assert_run_entities(&entities);
    assert_blueprint(&rrd, &entities, &[1]);
    // Netsim statistics per vehicle (each vehicle has its own delay lines).
    assert!(has(&entities, "/links/forward/v1/delay_s/p50", "Scalars"));
    assert!(has(&entities, "/links/backward/v1/packets/out", "Scalars"));
    // Decimation: 3 s at 20 rows/s from t = 0 is 61 rows in virtual time
    // (exact: the plant grid of 1 ms divides the period).
    assert_eq!(rows(&entities, "/plots/v1/thrust_n/applied"), 61);
}

#[test]
fn live_run_saves_a_readable_rrd_with_every_entity_at_the_asked_rate() {
    let dir = workdir("rerun-live");
    let rrd = dir.join("live.rrd");
    run_scenario(&dir, &rrd, &["--insecure"]);
    let entities = read_back(&rrd);
    assert_run_entities(&entities);
    // Live: the relay's statistics, every vehicle together.
    assert!(has(&entities, "/links/forward/delay_s/p50", "Scalars"));
    assert!(has(&entities, "/links/backward/packets/out", "Scalars"));
    // Decimation on the wall clock: 60 periods in 3 s; the sampling loop may
    // skip a late 1 ms tick, so allow 55-62 rows.
    let thrust_rows = rows(&entities, "/plots/v1/thrust_n/applied");
    assert!((55..=62).contains(&thrust_rows), "{thrust_rows} rows at 20 Hz over 3 s");
}

#[test]
fn default_run_saves_out_scenario_rrd() {
    let dir = workdir("rerun-default");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .current_dir(&dir)
        .args(["run", scenario, "--lockstep"])
        .args(CUT_RUN)
        .output()
        .unwrap();
    assert!(out.status.success(), "teleop run failed: {}", String::from_utf8_lossy(&out.stderr));
    let rrd = dir.join("out/ch5-regulation.rrd");
    assert!(String::from_utf8_lossy(&out.stderr).contains("out/ch5-regulation.rrd"), "the path is reported");
    assert!(has(&read_back(&rrd), "/world/v1/true", "Transform3D"));
}

#[test]
fn bad_rerun_targets_are_refused_before_the_run() {
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    for (flag, value, expected) in [
        ("--rerun", "file=x.rrd", "expected spawn, save=PATH, connect=URL or off"),
        ("--rerun-rate", "0", "--rerun-rate must be a positive number"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
            .args(["run", scenario, "--lockstep", "--quiet", flag, value])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{flag} {value} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(expected), "{flag} {value}: {stderr}");
    }
}

/// `teleop ground --rerun`: the ground has no truth; it logs what it
/// received, what it predicted, its reference, its commands and the relay's
/// statistics.
#[test]
fn ground_node_logs_its_view_to_an_rrd() {
    let dir = workdir("rerun-ground");
    let ground_port = free_port();
    let vehicle_port = free_port();
    let _netsim = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--ground-listen",
            &endpoint(ground_port),
            "--vehicle-listen",
            &endpoint(vehicle_port),
            "--delay",
            "20ms",
            "--stats-interval",
            "500ms",
        ],
        &dir,
    );
    let _vehicle = Node::spawn(
        "vehicle",
        &[
            "vehicle",
            "--id",
            "1",
            "--key",
            "k.key",
            "--connect",
            &endpoint(vehicle_port),
            "--listen",
            "tcp/127.0.0.1:0",
        ],
        &dir,
    );
    let ground = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .current_dir(&dir)
        .args([
            "ground",
            "--key",
            "k.key",
            "--connect",
            &endpoint(ground_port),
            "--listen",
            "tcp/127.0.0.1:0",
        ])
        .args(["--duration", "4"])
        .args(["--rerun", "save=ground.rrd", "--rerun-rate", &RATE_HZ.to_string()])
        .output()
        .unwrap();
    assert!(ground.status.success(), "teleop ground failed: {}", String::from_utf8_lossy(&ground.stderr));
    let entities = read_back(&dir.join("ground.rrd"));
    for kind in ["measured", "predicted", "reference"] {
        assert!(has(&entities, &format!("/world/v1/{kind}"), "Transform3D"), "{kind}: {entities:#?}");
    }
    assert!(!entities.contains_key("/world/v1/true"), "the ground has no truth to log");
    // Laid out for the vehicle it found (the blueprint sent on discovery).
    assert_blueprint(&dir.join("ground.rrd"), &entities, &[1]);
    assert!(has(&entities, "/plots/v1/measurement_age_s", "Scalars"));
    assert!(has(&entities, "/plots/v1/thrust_n/commanded", "Scalars"));
    assert!(has(&entities, "/links/forward/delay_s/p50", "Scalars"));
    assert!(has(&entities, "/plots/ground/loop_us", "Scalars"));
}

/// `--rerun connect=URL`: the run streams to a running Rerun server (here
/// `rerun --port P --save FILE`, which writes what it receives).
#[test]
fn connect_streams_to_a_running_viewer() {
    use std::os::unix::process::CommandExt;
    let dir = workdir("rerun-connect");
    let port = free_port();
    let received = dir.join("received.rrd");
    // Its own process group: `python -m rerun` runs the CLI as a child,
    // and both must go at the end.
    let server = teleop_testkit::python_module("rerun")
        .args(["--port", &port.to_string(), "--save", received.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .process_group(0)
        .spawn()
        .expect("the `rerun` CLI of the test environment runs");
    struct Group(std::process::Child);
    impl Drop for Group {
        fn drop(&mut self) {
            let _ = Command::new("kill").args(["-s", "KILL", "--", &format!("-{}", self.0.id())]).status();
            let _ = self.0.wait();
        }
    }
    let _server = Group(server);
    let listening = (0..200).any(|_| {
        std::thread::sleep(std::time::Duration::from_millis(50));
        std::net::TcpStream::connect(("127.0.0.1", port)).is_ok()
    });
    assert!(listening, "the Rerun server never listened on {port}");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .current_dir(&dir)
        .args(["run", scenario, "--quiet", "--lockstep"])
        .args(CUT_RUN)
        .args(["--rerun", &format!("connect=rerun+http://127.0.0.1:{port}/proxy")])
        .output()
        .unwrap();
    assert!(out.status.success(), "teleop run failed: {}", String::from_utf8_lossy(&out.stderr));
    // The run flushed before exiting; the server writes as data arrives:
    // allow it up to 10 s to have written the last entities.
    let mut entities = Entities::new();
    for _ in 0..20 {
        entities = read(&received, false);
        if has(&entities, "/plots/v1/position_error_m/norm", "Scalars") {
            break;
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    assert!(has(&entities, "/world/v1/true", "Transform3D"), "{entities:#?}");
    assert!(has(&entities, "/world/v1/predicted", "Transform3D"));
    assert!(has(&entities, "/plots/v1/position_error_m/norm", "Scalars"));
}

#[test]
fn a_viewer_that_never_answers_loses_the_log_not_the_run() {
    // A port that accepts connections and never answers (held by this
    // test, so no other test can take it): the run completes, its table and
    // JSON are written, the wait for the log is bounded, and the lost log is
    // reported (exit status 1).
    let dir = workdir("rerun-connect-nothing");
    let silent = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = silent.local_addr().unwrap().port();
    let json = dir.join("m.json");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/ch5-regulation.toml");
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .current_dir(&dir)
        .args(["run", scenario, "--quiet", "--lockstep"])
        .args(CUT_RUN)
        .args(["--json", json.to_str().unwrap()])
        .args(["--rerun", &format!("connect=rerun+http://127.0.0.1:{port}/proxy")])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("scenario ch5-regulation (lockstep runtime, 1.00 s): stable"), "{stdout}");
    assert!(json.exists(), "the metrics JSON is written before the log is flushed");
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    // The flush times out, or (when the sink said it was flushed) closing
    // it does: either way the lost log is reported, and the command ends.
    assert!(
        stderr.contains("error: flushing the Rerun log") || stderr.contains("error: closing the Rerun log"),
        "{stderr}"
    );
    drop(silent);
}

/// Issue 17: the predicted pose is the estimate of the pose at the
/// command's apply time, and is logged at that time, so where the
/// prediction is right it lies on the true pose. From the pi/4 start, with
/// 0.1 s each way, the true pose moves up to about 1 m/s in the first
/// seconds: logged at its issue time instead, the prediction would run a
/// playout delay (0.1 s) ahead of the true pose, up to 0.1 m. The true
/// pose is interpolated between its rows at each predicted row's time; the
/// median gap allows 1 cm (the prediction error itself is millimetres).
#[test]
fn the_predicted_pose_is_logged_at_its_apply_time_where_it_meets_the_true_pose() {
    let dir = workdir("rerun-apply-time");
    let rrd = dir.join("run.rrd");
    run_scenario(&dir, &rrd, &["--lockstep"]);
    let truth = support::translations(&rrd, "/world/v1/true");
    let predicted = support::translations(&rrd, "/world/v1/predicted");
    assert!(
        truth.len() > 40 && predicted.len() > 40,
        "{} true, {} predicted rows",
        truth.len(),
        predicted.len()
    );
    let true_at = |t: f64| -> Option<[f64; 3]> {
        let i = truth.partition_point(|(s, _)| *s <= t);
        let ((t0, a), (t1, b)) = (truth.get(i.checked_sub(1)?)?, truth.get(i)?);
        let f = (t - t0) / (t1 - t0);
        Some([0, 1, 2].map(|k| a[k] + f * (b[k] - a[k])))
    };
    let gap = |shift_s: f64| -> f64 {
        let mut gaps: Vec<f64> = predicted
            .iter()
            .filter(|(t, _)| (0.3..2.5).contains(t))
            .filter_map(|(t, p)| true_at(t - shift_s).map(|q| support::distance(*p, q)))
            .collect();
        assert!(gaps.len() > 20, "{} comparable rows", gaps.len());
        gaps.sort_by(f64::total_cmp);
        gaps[gaps.len() / 2]
    };
    let at_apply_time = gap(0.0);
    let at_issue_time = gap(0.1);
    println!("median gap to the true pose: {at_apply_time:.4} m at the apply time, {at_issue_time:.4} m a playout delay earlier");
    assert!(at_apply_time < 0.01, "predicted vs true at the same time: median {at_apply_time} m");
    // And the test can tell: a playout delay off is far worse here.
    assert!(at_issue_time > 3.0 * at_apply_time, "{at_issue_time} m against {at_apply_time} m");
}
