//! End to end with spawned `teleop` processes on loopback (issue 7): a
//! vehicle reaches and holds its target through 100 ms each way with
//! jitter; killing the ground puts it in failsafe; a restarted ground takes
//! it back; a second ground with the wrong key cannot move it. The nodes'
//! control loops run at real-time priority, and at normal priority, with a
//! warning, where the system refuses it.

mod support;

use std::time::Duration;
use support::*;
use teleop_protocol::VehicleMode;

const TARGET: [f64; 3] = [1.0, 0.0, 1.5];

fn ground_args<'a>(ground_ep: &'a str, key: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = hover_ground_args(
        ground_ep,
        key,
        &[
            "--set",
            "ground.forward_delay_nominal_s=0.105",
            "--set",
            "ground.backward_delay_nominal_s=0.105",
            "--set",
            "ground.reference.position_m=[1.0,0.0,1.5]",
            // Re-arms the vehicle should a failsafe have landed it.
            "--arm",
        ],
    );
    args.extend_from_slice(extra);
    args
}

#[test]
fn a_vehicle_holds_its_target_through_the_delayed_link_and_survives_a_ground_crash() {
    let _serial = exclusive();
    let dir = workdir("hold");
    let relay = spawn_relay(&dir, "100ms", "5ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let _vehicle = Node::spawn(
        "vehicle",
        &vehicle_args(
            "3",
            "k.key",
            vehicle_ep,
            &[
                "--set",
                "vehicle.initial.position_m=[0.0,0.0,1.0]",
                // In the air at start: armed at t = 0 (arming is tested on its own).
                "--set",
                "vehicle.armed_at_start=true",
                "--set",
                "vehicle.ground_plane=true",
            ],
        ),
        &dir,
    );
    let monitor = Monitor::connect(vehicle_ep);
    let ground = Node::spawn("ground", &ground_args(ground_ep, "k.key", &[]), &dir);

    // Reaches the target and holds it: 2 s on end within 5 cm (lockstep
    // runs of this set-up settle inside 2 cm; 5 cm leaves room for the
    // jitter of a loaded 2-core machine).
    let settled = monitor.wait_settled(3, TARGET, 0.05, Duration::from_secs(2), Duration::from_secs(30));
    assert!(
        settled.is_some(),
        "the vehicle never held within 5 cm of the target ({}); logs in {}",
        monitor.describe_latest(3),
        dir.display()
    );
    std::thread::sleep(Duration::from_secs(1));
    let held = monitor.drain();
    assert!(!held.is_empty());
    let worst = held.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.05, "drifted {worst} m from the target while holding");
    assert!(held.iter().all(|(_, s)| s.mode == VehicleMode::Remote));

    // A second station with the wrong key cannot move it: its commands are
    // refused, and the vehicle keeps holding.
    let intruder_dir = workdir("intruder");
    let intruder_key = intruder_dir.join("k.key");
    let intruder = Node::spawn(
        "intruder",
        &ground_args(
            ground_ep,
            intruder_key.to_str().unwrap(),
            &["--link-id", "9", "--set", "ground.reference.position_m=[-3.0,0.0,1.0]"],
        ),
        &dir,
    );
    std::thread::sleep(Duration::from_secs(3));
    let during = monitor.drain();
    let worst = during.iter().map(|(_, s)| distance(s.position_m, TARGET)).fold(0.0, f64::max);
    assert!(worst < 0.05, "the wrong-key station moved the vehicle {worst} m");
    intruder.kill();

    // Killing the ground puts the vehicle in failsafe (0.5 s timeout) ...
    ground.kill();
    let failsafe = monitor.wait_for(3, Duration::from_secs(3), |s| s.mode == VehicleMode::Failsafe);
    assert!(failsafe.is_some(), "no failsafe after the ground died");
    // ... and a restarted ground takes it back: once the dead ground's
    // lease lapsed, after the hand-back hold-off (or, if the failsafe
    // landed it meanwhile, by arming it again).
    let _ground = Node::spawn("ground2", &ground_args(ground_ep, "k.key", &[]), &dir);
    let back = monitor.wait_for(3, Duration::from_secs(15), |s| s.mode == VehicleMode::Remote);
    assert!(
        back.is_some(),
        "the restarted ground did not take the vehicle back ({}); logs in {}",
        monitor.describe_latest(3),
        dir.display()
    );
}

#[test]
fn one_ground_flies_four_vehicles_in_separate_processes() {
    let _serial = exclusive();
    let dir = workdir("fleet");
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/formation-4.toml");
    let (gp, vp) = (free_port(), free_port());
    let (ground_ep, vehicle_ep) = (endpoint(gp), endpoint(vp));
    let _netsim = Node::spawn(
        "netsim",
        &[
            "netsim",
            "--config",
            &format!("{}/netsim-only.toml", dir.display()),
            "--ground-listen",
            &ground_ep,
            "--vehicle-listen",
            &vehicle_ep,
        ],
        &{
            // The scenario's two links as the relay's own file.
            std::fs::write(
                dir.join("netsim-only.toml"),
                "[forward]\ndelay_s = 0.1\njitter_s = 0.005\n[backward]\ndelay_s = 0.1\njitter_s = 0.005\n",
            )
            .unwrap();
            dir.clone()
        },
    );
    std::thread::sleep(Duration::from_millis(500));
    let ids = ["1", "2", "3", "4"];
    let _vehicles: Vec<Node> = ids
        .iter()
        .map(|id| {
            Node::spawn(
                &format!("vehicle{id}"),
                &[
                    "vehicle",
                    "--id",
                    id,
                    "--scenario",
                    scenario,
                    "--key",
                    "k.key",
                    "--connect",
                    &vehicle_ep,
                    "--listen",
                    "tcp/127.0.0.1:0",
                ],
                &dir,
            )
        })
        .collect();
    let monitor = Monitor::connect(&vehicle_ep);
    let _ground = Node::spawn(
        "ground",
        &[
            "ground",
            "--scenario",
            scenario,
            "--key",
            "k.key",
            "--connect",
            &ground_ep,
            "--listen",
            "tcp/127.0.0.1:0",
        ],
        &dir,
    );
    // Each climbs to its corner of the square at 2 m and holds it (5 cm,
    // as above); targets are the shared reference plus the fleet offsets.
    let targets = [[1.0, 1.0, 2.0], [-1.0, 1.0, 2.0], [-1.0, -1.0, 2.0], [1.0, -1.0, 2.0]];
    for (i, target) in targets.iter().enumerate() {
        let id = i as u32 + 1;
        let settled =
            monitor.wait_settled(id, *target, 0.05, Duration::from_secs(1), Duration::from_secs(30));
        assert!(settled.is_some(), "vehicle {id} never held its corner; logs in {}", dir.display());
    }
}

#[test]
fn nodes_in_client_mode_reach_each_other_through_the_router_only() {
    let _serial = exclusive();
    let dir = workdir("router");
    let router_ep = endpoint(free_port());
    let _router = Node::spawn("router", &["router", "--listen", &router_ep], &dir);
    std::thread::sleep(Duration::from_millis(500));
    let _vehicle = Node::spawn(
        "vehicle",
        &[
            "vehicle",
            "--id",
            "5",
            "--key",
            "k.key",
            "--mode",
            "client",
            "--connect",
            &router_ep,
            "--set",
            "vehicle.initial.position_m=[0.0,0.0,1.0]",
            // In the air at start: armed at t = 0 (arming is tested on its own).
            "--set",
            "vehicle.armed_at_start=true",
            "--set",
            "vehicle.ground_plane=true",
        ],
        &dir,
    );
    let monitor = Monitor::connect(&router_ep);
    let _ground = Node::spawn(
        "ground",
        &[
            "ground",
            "--key",
            "k.key",
            "--mode",
            "client",
            "--connect",
            &router_ep,
            "--set",
            "ground.reference.kind=\"hover\"",
            "--set",
            "ground.reference.position_m=[1.0,0.0,1.5]",
        ],
        &dir,
    );
    let settled = monitor.wait_settled(5, TARGET, 0.05, Duration::from_secs(1), Duration::from_secs(30));
    assert!(
        settled.is_some(),
        "the vehicle never held its target through the router ({}); logs in {}",
        monitor.describe_latest(5),
        dir.display()
    );
}

/// `(scheduling policy, real-time priority)` of each thread of process
/// `pid`, from /proc (policy 1 is SCHED_FIFO).
fn thread_policies(pid: u32) -> Vec<(u32, u32)> {
    let mut out = Vec::new();
    for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap().flatten() {
        let Ok(stat) = std::fs::read_to_string(task.path().join("stat")) else { continue };
        // Fields after the command name (which may hold spaces), from field 3.
        let Some((_, rest)) = stat.rsplit_once(')') else { continue };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let (Some(rt_priority), Some(policy)) = (fields.get(37), fields.get(38)) else { continue };
        out.push((policy.parse().unwrap(), rt_priority.parse().unwrap()));
    }
    out
}

#[test]
fn control_loops_run_at_real_time_priority_and_a_node_refused_it_still_flies_at_normal_priority() {
    let _serial = exclusive();
    let dir = workdir("priority");
    let relay = spawn_relay(&dir, "20ms", "5ms");
    let (ground_ep, vehicle_ep) = (relay.ground_ep.as_str(), relay.vehicle_ep.as_str());
    let vehicle = Node::spawn(
        "vehicle",
        &vehicle_args(
            "3",
            "k.key",
            vehicle_ep,
            &["--set", "vehicle.initial.position_m=[0.0,0.0,1.0]", "--set", "vehicle.armed_at_start=true"],
        ),
        &dir,
    );
    let monitor = Monitor::connect(vehicle_ep);
    // The ground without CAP_SYS_NICE (and the default rtprio limit of 0):
    // the system refuses it real-time scheduling.
    let ground = Node::spawn_under(
        &["setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice"],
        "ground",
        &ground_args(ground_ep, "k.key", &[]),
        &dir,
    );
    let remote = monitor.wait_for(3, Duration::from_secs(20), |s| s.mode == VehicleMode::Remote);
    assert!(
        remote.is_some(),
        "the ground never flew the vehicle ({}); logs in {}",
        monitor.describe_latest(3),
        dir.display()
    );

    // The vehicle's loop thread (and its ticker's) at FIFO priority 10, the
    // default; every thread of the refused ground at normal priority.
    let fifo =
        |pid: u32| thread_policies(pid).into_iter().filter(|&(policy, _)| policy == 1).collect::<Vec<_>>();
    let vehicle_fifo = fifo(vehicle.pid());
    assert!(vehicle_fifo.len() >= 2, "the vehicle's threads: {:?}", thread_policies(vehicle.pid()));
    assert!(vehicle_fifo.iter().all(|&(_, priority)| priority == 10), "{vehicle_fifo:?}");
    assert_eq!(fifo(ground.pid()), Vec::new(), "the refused ground has real-time threads");
    // Not every thread: zenoh's own stay at normal priority.
    assert!(thread_policies(vehicle.pid()).iter().any(|&(policy, _)| policy == 0));

    assert!(ground.interrupt(Duration::from_secs(10)).is_some(), "the ground did not stop");
    let ground_log = plain_log(&dir.join("ground.log"));
    assert!(
        ground_log.contains("control loop left at normal priority"),
        "no warning from the refused ground: {ground_log}"
    );
    let vehicle_log = plain_log(&dir.join("vehicle.log"));
    assert!(vehicle_log.contains("control loop scheduled"), "{vehicle_log}");
}

/// The shell commands of the README's "Running the nodes separately" (its
/// `sh` block after "By hand:"), one per command, continuation lines joined.
fn readme_by_hand_commands() -> Vec<String> {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let section = readme.split("## Running the nodes separately").nth(1).expect("the README has the section");
    let block = section.split("By hand:").nth(1).expect("a by-hand recipe");
    let block = block.split("```sh").nth(1).and_then(|b| b.split("```").next()).expect("an sh block");
    let mut commands = Vec::new();
    let mut current = String::new();
    for line in block.lines() {
        let line = line.trim_end();
        if let Some(head) = line.strip_suffix('\\') {
            current.push_str(head);
            current.push(' ');
            continue;
        }
        current.push_str(line);
        if !current.trim().is_empty() {
            commands.push(current.trim().to_string());
        }
        current.clear();
    }
    commands
}

/// Issue 17: the README's by-hand commands work as written, on the
/// default ports: the keys, the relay, a vehicle disarmed on the ground and
/// a ground that arms it and flies it to its reference [1, 0, 1.5].
#[test]
fn the_readmes_by_hand_commands_fly_the_vehicle_to_its_reference() {
    let _serial = exclusive();
    let dir = workdir("readme");
    let commands = readme_by_hand_commands();
    let names: Vec<&str> = commands.iter().map(|c| c.split_whitespace().nth(1).unwrap_or("")).collect();
    assert_eq!(names, ["keygen", "keygen", "netsim", "vehicle", "ground"], "{commands:#?}");
    let mut nodes = Vec::new();
    for (command, name) in commands.iter().zip(&names) {
        if *name == "keygen" {
            // `workdir` made a k.key; the README's own names are new here.
            let mut node = Node::spawn_shell("keygen", command, &dir);
            let status = node.wait_exit(Duration::from_secs(10)).expect("keygen finished");
            assert!(status.success(), "{command}: {}", plain_log(&dir.join("keygen.log")));
        } else {
            nodes.push(Node::spawn_shell(name, command, &dir));
            std::thread::sleep(Duration::from_millis(500));
        }
    }
    let monitor = Monitor::connect("tcp/127.0.0.1:7451");
    let target = [1.0, 0.0, 1.5];
    let settled = monitor.wait_settled(1, target, 0.05, Duration::from_secs(2), Duration::from_secs(45));
    assert!(
        settled.is_some(),
        "the README's vehicle never held its reference ({}); logs in {}",
        monitor.describe_latest(1),
        dir.display()
    );
    for node in nodes.iter_mut() {
        assert!(node.exited().is_none(), "{} exited; logs in {}", node.name, dir.display());
    }
    let vehicle_log = plain_log(&dir.join("vehicle.log"));
    // It started disarmed on its ground plane and the ground armed it.
    assert!(vehicle_log.contains("from=None to=Disarmed"), "{vehicle_log}");
    assert!(vehicle_log.contains("motor_loop: armed"), "{vehicle_log}");
}
