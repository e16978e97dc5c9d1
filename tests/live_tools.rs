//! `teleop list` and `teleop echo` against a live run (issue 17): a relay,
//! vehicle 3 and a ground, spawned on loopback ports picked at run time.
//! `list` on the ground network names the vehicle (mirrored by the relay),
//! the ground and the relay; on the vehicle network, the vehicle and the
//! relay only. `echo` decodes the vehicle's states, verifies them with the
//! fleet key, and refuses every one with another fleet's key. And `teleop
//! bench lockstep`'s table (issue 15), which needs no network.

mod support;

use std::process::Command;
use std::time::Duration;
use support::*;

fn teleop_json(dir: &std::path::Path, args: &[&str]) -> Vec<serde_json::Value> {
    let out = Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(dir).output().unwrap();
    assert!(out.status.success(), "teleop {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

#[test]
fn list_names_who_is_alive_and_echo_decodes_and_verifies_what_flies() {
    let _serial = exclusive();
    let dir = workdir("tools");
    let relay = spawn_relay(&dir, "20ms", "0ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = Node::spawn(
        "vehicle",
        &vehicle_args(
            "3",
            "k.key",
            vehicle_ep,
            &["--set", "vehicle.initial.position_m=[0.0,0.0,1.0]", "--set", "vehicle.armed_at_start=true"],
        ),
        &dir,
    );
    let _ground = Node::spawn(
        "ground",
        &hover_ground_args(ground_ep, "k.key", &["--set", "ground.reference.position_m=[0.0,0.0,1.0]"]),
        &dir,
    );
    std::thread::sleep(Duration::from_secs(2));

    let session =
        |ep: &'static str| -> Vec<&'static str> { vec!["--connect", ep, "--listen", "tcp/127.0.0.1:0"] };
    let ground_ep: &'static str = Box::leak(ground_ep.to_string().into_boxed_str());
    let vehicle_ep: &'static str = Box::leak(vehicle_ep.to_string().into_boxed_str());
    let list = |ep| {
        let mut args = vec!["list", "--json", "--wait", "1.5s"];
        args.extend(session(ep));
        teleop_json(&dir, &args).remove(0)
    };
    let on_ground = list(ground_ep);
    assert_eq!(on_ground["vehicles"], serde_json::json!([3]), "{on_ground}");
    assert_eq!(on_ground["grounds"].as_array().map(Vec::len), Some(1), "{on_ground}");
    assert_eq!(on_ground["relays"], serde_json::json!(["netsim"]), "{on_ground}");
    let on_vehicle = list(vehicle_ep);
    assert_eq!(on_vehicle["vehicles"], serde_json::json!([3]), "{on_vehicle}");
    assert_eq!(on_vehicle["grounds"], serde_json::json!([]), "ground tokens do not cross: {on_vehicle}");
    assert_eq!(on_vehicle["relays"], serde_json::json!(["netsim"]), "{on_vehicle}");

    // The vehicle's states, verified with the fleet key.
    let mut args =
        vec!["echo", "teleop/v/3/state", "--json", "--count", "20", "--duration", "10s", "--key", "k.key"];
    args.extend(session(vehicle_ep));
    let states = teleop_json(&dir, &args);
    assert_eq!(states.len(), 20, "{states:?}");
    for s in &states {
        assert_eq!(
            (s["kind"].as_str(), s["vehicle_id"].as_u64(), s["verified"].as_bool()),
            (Some("State"), Some(3), Some(true)),
            "{s}"
        );
        let z = s["message"]["position_m"][2].as_f64().unwrap();
        assert!((z - 1.0).abs() < 0.5, "a hovering vehicle near 1 m: {s}");
    }
    let seqs: Vec<u64> = states.iter().map(|s| s["message"]["seq"].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[1] > w[0]), "in order on one link: {seqs:?}");

    // With another fleet's key every one is refused, and says why.
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["keygen", "other.key"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(out.status.success());
    let mut args = vec![
        "echo",
        "teleop/v/3/state",
        "--json",
        "--count",
        "10",
        "--duration",
        "10s",
        "--key",
        "other.key",
    ];
    args.extend(session(vehicle_ep));
    let refused = teleop_json(&dir, &args);
    assert_eq!(refused.len(), 10);
    for r in &refused {
        assert_eq!(r["verified"].as_bool(), Some(false), "{r}");
        assert!(r["error"].as_str().is_some_and(|e| !e.is_empty()), "{r}");
    }
}

#[test]
fn bench_lockstep_times_a_scenario_and_a_formation_and_says_where_the_time_goes() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["bench", "lockstep", "--repeat", "1", "--scenario", "scenarios/ch5-regulation.toml"])
        .args(["--fleet", "3,16", "--fleet-duration", "0.5"])
        .current_dir(root)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}{}", String::from_utf8_lossy(&out.stderr));
    for (case, simulated) in [("ch5-regulation", "15.0"), ("formation of 3", "0.5")] {
        let row =
            stdout.lines().find(|l| l.starts_with(case)).unwrap_or_else(|| panic!("no {case} row: {stdout}"));
        let cols: Vec<&str> = row[20..].split_whitespace().collect();
        assert_eq!(cols[0], simulated, "{row}");
        let factor: f64 = cols[2].parse().unwrap();
        assert!(factor > 0.0, "{row}");
        // The stage shares add up to 100 % within their rounding (6 x 0.5).
        let shares: f64 = row
            .split(", ")
            .filter_map(|p| p.trim_end_matches(" %").rsplit(' ').next()?.parse::<f64>().ok())
            .sum();
        assert!(
            row.contains("ground (predictor + controller + station)") && (shares - 100.0).abs() <= 3.0,
            "{shares}: {row}"
        );
    }
    // 16 vehicles split in two on a machine with two cores or more: the
    // split run is timed too, with its factor against the one-thread run's.
    if std::thread::available_parallelism().map_or(1, |n| n.get()) >= 2 {
        let row = stdout
            .lines()
            .skip_while(|l| !l.starts_with("formation of 16"))
            .nth(1)
            .filter(|l| l.starts_with("  on 2 threads"))
            .unwrap_or_else(|| panic!("no threaded row after the 16: {stdout}"));
        let cols: Vec<&str> = row[20..].split_whitespace().collect();
        assert_eq!(cols[0], "0.5", "{row}");
        let ratio: f64 = cols[4].parse().unwrap();
        assert!(ratio > 0.0 && row.ends_with("times the one-thread run's factor"), "{row}");
    }
    // Bad input: a clear error, no table.
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["bench", "lockstep", "--scenario", "no/such.toml"])
        .current_dir(root)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("no/such.toml"));
}

#[test]
fn bench_fleet_writes_its_table_as_csv_and_refuses_an_unwritable_path_before_running() {
    let _serial = exclusive();
    let dir = workdir("bench-fleet");
    // By default three processes (ground, relay, fleet simulator); the same
    // with link traffic batched (the flag goes to every child); then every
    // node in one.
    let processes = "vehicles,p50_us,p99_us,p99_over_deadline,rate_hz,on_time,received,\
                     ground_cpu_ms_per_s_per_vehicle,relay_cpu_ms_per_s_per_vehicle,\
                     fleet_cpu_ms_per_s_per_vehicle,met";
    let cases: [(&[&str], &str, usize); 3] = [
        (&[], processes, 11),
        (&["--link-batching"], processes, 11),
        (&["--in-process"], "vehicles,p50_us,p99_us,p99_over_deadline,rate_hz,met", 6),
    ];
    for (extra, header, columns) in cases {
        let csv = dir.join("fleet.csv");
        let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
            .args(["bench", "fleet", "--max", "2", "--duration", "1", "--csv"])
            .arg(&csv)
            .args(extra)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{extra:?}: {stdout}{}", String::from_utf8_lossy(&out.stderr));
        let batched = extra.contains(&"--link-batching");
        assert_eq!(stdout.contains("link traffic batched"), batched, "{extra:?}: {stdout}");
        let text = std::fs::read_to_string(&csv).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(header), "{extra:?}");
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert!(!rows.is_empty(), "{text}");
        for (row, vehicles) in rows.iter().zip(["1", "2"]) {
            assert_eq!(row.len(), columns, "{row:?}");
            assert_eq!(row[0], vehicles);
            // The same figures as the printed table's row.
            let printed = stdout
                .lines()
                .find(|l| l.split_whitespace().next() == Some(vehicles))
                .unwrap_or_else(|| panic!("no row for {vehicles}: {stdout}"));
            let cols: Vec<&str> = printed.split_whitespace().collect();
            assert_eq!((cols[1], cols[2]), (row[1], row[2]), "{printed} against {row:?}");
            let rate: f64 = row[4].parse().unwrap();
            assert!(rate > 0.0 && rate <= 550.0, "{row:?}");
            assert!(["true", "false"].contains(&row[columns - 1]), "{row:?}");
            if columns == 11 {
                // The fleet flew: the vehicles got the commands and acted
                // on them, and every process used some CPU (a process that
                // used none did not run).
                let fraction = |i: usize| row[i].parse::<f64>().unwrap();
                assert!((0.5..=1.0).contains(&fraction(5)), "on time: {row:?}");
                assert!((0.5..=1.0).contains(&fraction(6)), "received: {row:?}");
                for i in 7..10 {
                    assert!(fraction(i) > 0.0, "CPU column {i}: {row:?}");
                }
            }
        }
    }
    // A directory that does not exist: refused at once, nothing run.
    let out = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["bench", "fleet", "--max", "1", "--csv", "/no/such/dir/fleet.csv"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/dir/fleet.csv"));
    assert!(!String::from_utf8_lossy(&out.stdout).contains("vehicles"), "ran before refusing");
}

#[test]
fn a_fleet_simulator_needs_the_fleet_key_and_refuses_bad_id_lists() {
    let dir = workdir("fleet-sim-refusals");
    let teleop = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_teleop")).args(args).current_dir(&dir).output().unwrap()
    };
    for args in [&["keygen", "teleop.key"][..], &["keygen", "--vehicle", "1", "v1.key"]] {
        let out = teleop(args);
        assert!(out.status.success(), "{args:?}: {}", String::from_utf8_lossy(&out.stderr));
    }
    // One vehicle's key cannot sign for a simulator of two (each node
    // signs with its own key, derived from the fleet key).
    let out = teleop(&["vehicle", "--id", "1-2", "--key", "v1.key"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("vehicle 1's key only") && stderr.contains("fleet key"), "{stderr}");
    // A report that cannot be written fails before the node runs.
    for args in [
        &["vehicle", "--id", "1-2", "--insecure", "--report", "/no/such/dir/fleet.json"][..],
        &["ground", "--insecure", "--loop-report", "/no/such/dir/ground.json"],
    ] {
        let out = teleop(args);
        assert!(!out.status.success(), "{args:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("/no/such/dir/"), "{args:?}: {stderr}");
    }
    for (list, why) in [("3-1", "ends before it starts"), ("1,2,1", "listed twice"), ("1,x", "`x`")] {
        let out = teleop(&["vehicle", "--id", list, "--insecure"]);
        assert!(!out.status.success(), "{list}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains(why), "{list}: {stderr}");
    }
}
