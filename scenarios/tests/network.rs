//! Flying through a real network (issue 12) in the lockstep runtime: jitter
//! (normal and pareto-normal), reordering, bursty loss; every packet
//! accounted for. The figures asserted are the "done when" bounds.

use std::path::{Path, PathBuf};
use teleop_scenarios::metrics::VehicleMetrics;
use teleop_scenarios::{
    run_lockstep, run_lockstep_timed, Override, RunOptions, RunOutput, Scenario, Stage, StageLaps,
};

fn file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(name)
}

fn run(name: &str, sets: &[&str]) -> RunOutput {
    let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    let scenario = Scenario::load(&file(name), &overrides).unwrap();
    run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).unwrap()
}

/// Both links' delay and ordering.
fn link(delay_s: f64, ordering: &str) -> Vec<String> {
    vec![
        format!("netsim.forward.delay_s={delay_s}"),
        format!("netsim.backward.delay_s={delay_s}"),
        format!("netsim.forward.ordering={ordering}"),
        format!("netsim.backward.ordering={ordering}"),
    ]
}

fn sets(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

/// Every command sent is lost in the network, still in flight, or received;
/// every command received is settled (acted or dropped for a named reason)
/// or still waiting. `in_flight` is what the runtime left on the link.
fn assert_every_command_accounted(v: &VehicleMetrics) {
    let d = &v.drops;
    let p = &v.packets;
    let decided = p.cmd_applied
        + d.cmd_superseded
        + d.cmd_late_dropped
        + d.cmd_duplicate
        + d.cmd_stale
        + d.cmd_invalid
        + d.cmd_disarmed
        + d.cmd_not_in_control;
    // Received = arrived packets + recovered; waiting = received - decided:
    // at most the commands of one playout delay (a few hundred here).
    let arrived = p.cmd_sent - d.cmd_lost;
    let received = arrived + d.cmd_recovered;
    assert!(decided <= received, "{decided} decided of {received} received");
    assert!(received - decided < 600, "{} still waiting at the end", received - decided);
}

#[test]
fn timed_waypoints_through_jitter_and_bursty_loss_settle_with_commands_on_time() {
    // 30 ms normal jitter and 1 % Gilbert-Elliott loss each way (the file's
    // own link), 0.25 s and 1.0 s each way, packets overtaking. Bounds: the
    // issue's (RMS per axis 0.05 m at 0.25 s, 0.1 m at 1.0 s; 99 % of the
    // commands that reach the vehicle on time).
    for (delay_s, rms_bound_m) in [(0.25, 0.05), (1.0, 0.1)] {
        let out = run("waypoints-jitter.toml", &sets(&link(delay_s, "overtake")));
        let m = &out.metrics;
        let v = &m.vehicles[0];
        assert!(m.settled, "{delay_s} s: {}", m.table());
        assert!(v.rms_position_m.iter().all(|r| *r <= rms_bound_m), "{delay_s} s: {}", m.table());
        let on_time = v.cmd_on_time_fraction.expect("commands arrived");
        assert!(on_time >= 0.99, "{delay_s} s: {on_time} on time\n{}", m.table());
        // The loss really happened, and the repeats recovered most of it.
        assert!(v.drops.cmd_lost > 100, "{delay_s} s: {}", m.table());
        assert!(v.drops.cmd_recovered > v.drops.cmd_lost / 2, "{delay_s} s: {}", m.table());
        assert!(v.drops.cmd_reordered > 1000, "jitter reorders packets: {}", m.table());
        // The playout delay rose above the nominal to cover the jitter.
        let playout = v.playout_delay.expect("commands were issued");
        let forward = v.forward_delay.expect("forward delays measured");
        assert!(playout.final_s >= forward.p99_s, "playout {playout:?} below the measured p99 {forward:?}");
        assert_every_command_accounted(v);
    }
}

/// Issue 12's transient at long delays: with four repeats per command, a
/// Gilbert-Elliott burst of seven lost commands that held a torque pulse
/// left the vehicle flying only the correction of that pulse, and the
/// ground learnt of it a round trip later. These two runs (1.0 s each way)
/// went 2.3 m off (seed 12, 50 ms jitter) and diverged (seed 8, 30 ms
/// jitter); with twelve repeats both must hold the 0.1 m RMS.
#[test]
fn long_loss_bursts_at_one_second_each_way_are_recovered_by_the_repeats() {
    for (seed, jitter_s) in [(8, 0.03), (12, 0.05)] {
        let mut overrides = link(1.0, "overtake");
        overrides.push(format!("seed={seed}"));
        overrides.push(format!("netsim.forward.jitter_s={jitter_s}"));
        overrides.push(format!("netsim.backward.jitter_s={jitter_s}"));
        let out = run("waypoints-jitter.toml", &sets(&overrides));
        let (m, v) = (&out.metrics, &out.metrics.vehicles[0]);
        assert!(m.settled, "seed {seed}: {}", m.table());
        assert!(v.rms_position_m.iter().all(|r| *r <= 0.1), "seed {seed}: {}", m.table());
        assert!(v.drops.cmd_lost > 200, "the bursts happened: {}", m.table());
        assert_every_command_accounted(v);
    }
}

#[test]
fn fifo_links_fly_the_waypoints_too() {
    // Without overtaking, a slow packet holds back those behind it: delays
    // come in correlated runs. Settled at 0.25, 0.5 and 1.0 s each way with
    // the bounds (the ping/pong exchanges give the playout delay its
    // first samples before any command flies).
    for (delay_s, rms_bound_m) in [(0.25, 0.05), (0.5, 0.05), (1.0, 0.1)] {
        let out = run("waypoints-jitter.toml", &sets(&link(delay_s, "fifo")));
        let m = &out.metrics;
        let v = &m.vehicles[0];
        assert!(m.settled, "{delay_s} s fifo: {}", m.table());
        assert!(v.rms_position_m.iter().all(|r| *r <= rms_bound_m), "{delay_s} s fifo: {}", m.table());
        assert!(v.cmd_on_time_fraction.expect("arrived") >= 0.99, "{}", m.table());
        assert_eq!(
            v.drops.cmd_reordered, v.drops.cmd_recovered,
            "fifo: only recovered commands arrive early"
        );
        assert_every_command_accounted(v);
    }
}

#[test]
fn ch5_regulation_through_normal_and_pareto_normal_jitter() {
    // 20 ms jitter each way, normal and pareto-normal, table 5.1's gains:
    // at least 99 % of the commands act and every axis settles within 10 s.
    // (The pareto-normal tail takes the delays to about 0.18 s each way,
    // where the thesis's small-angle model diverged; issue 18.)
    let jitter = |dist: &str| {
        vec![
            "netsim.forward.jitter_s=0.02".to_string(),
            "netsim.backward.jitter_s=0.02".to_string(),
            format!("netsim.forward.distribution={dist}"),
            format!("netsim.backward.distribution={dist}"),
        ]
    };
    for dist in ["normal", "pareto-normal"] {
        let s = jitter(dist);
        let out = run("ch5-regulation.toml", &sets(&s));
        let m = &out.metrics;
        let v = &m.vehicles[0];
        assert!(m.settled, "{dist}: {}", m.table());
        let worst = v.settling_time_s.iter().map(|t| t.expect("settles")).fold(0.0, f64::max);
        assert!(worst < 10.0, "{dist}: settles at {worst} s\n{}", m.table());
        // Of the commands that could act: those issued in the final
        // playout delay (at 1 kHz) are due after the 15 s horizon ends.
        let playout_final_s = v.playout_delay.as_ref().map_or(0.0, |p| p.final_s);
        let due_after_end = (playout_final_s * 1000.0).ceil() as u64;
        let could_act = v.packets.cmd_sent - v.drops.cmd_lost - due_after_end;
        let acted = v.packets.cmd_applied as f64 / could_act as f64;
        assert!(acted >= 0.99, "{dist}: {acted} of the commands acted\n{}", m.table());
        assert!(v.drops.state_reordered > 1000, "states overtake each other: {}", m.table());
        assert_every_command_accounted(v);
    }
}

#[test]
fn a_run_that_ends_off_its_reference_is_stable_but_not_settled() {
    // Cut ch5-regulation at 1 s: bounded, nowhere near the target.
    let out = run("ch5-regulation.toml", &["duration_s=1"]);
    let m = &out.metrics;
    assert!(m.stable && !m.settled, "{}", m.table());
    assert_eq!(m.verdict(), "stable, not settled");
    assert!(m.table().contains("stable, not settled"));
    assert!(!m.vehicles[0].settled && m.vehicles[0].settle_time_s.is_none());
}

#[test]
fn a_disarmed_vehicle_is_armed_and_takes_off_through_jitter_loss_and_reordering() {
    // The file's link (0.25 s, 30 ms jitter, 1 % bursty loss each way), both
    // orderings, normal and pareto-normal jitter: the ground's Arm (repeated
    // until the vehicle reports armed) gets through, the vehicle climbs from
    // the ground to 1.5 m and settles; Fly commands that beat the Arm are
    // refused and counted, never silently lost.
    for ordering in ["overtake", "fifo"] {
        for dist in ["normal", "pareto-normal"] {
            let s = [
                format!("netsim.forward.ordering={ordering}"),
                format!("netsim.backward.ordering={ordering}"),
                format!("netsim.forward.distribution={dist}"),
                format!("netsim.backward.distribution={dist}"),
            ];
            let out = run("takeoff-jitter.toml", &sets(&s));
            let m = &out.metrics;
            let v = &m.vehicles[0];
            assert!(m.settled, "{ordering} {dist}: {}", m.table());
            assert_eq!(v.failsafe_events, 0, "{ordering} {dist}: {}", m.table());
            assert_eq!(v.drops.cmd_not_in_control, 0, "{}", m.table());
            assert!(v.drops.cmd_lost > 10, "the loss really happened: {}", m.table());
            // It started on the ground: the whole climb is the initial error.
            assert!((v.max_position_error_m - 1.5).abs() < 1e-6, "{}", m.table());
            assert!(v.cmd_on_time_fraction.expect("arrived") >= 0.99, "{}", m.table());
            assert!(m.table().contains(&format!("disarmed {}", v.drops.cmd_disarmed)), "{}", m.table());
            assert_every_command_accounted(v);
        }
    }
}

/// The chapter-5 certificate's policy when the measured delays outgrow
/// fixed gains (SPEC section 3): the playout delay is capped at the
/// certified bound, and the run says so at once in its metrics, table and
/// trace (the Rerun event is the trace row's, `src/viz.rs`). Table 5.1's
/// gains (k = 4 1/s) are certified for a round trip below
/// 0.95 pi / 8 = 0.373 s; at 0.16 s each way with 20 ms jitter (nominal
/// playout 0.18 s, accepted at the start) the measured forward delays ask
/// for about 0.22 s of playout, more than 0.373 - 0.16.
#[test]
fn fixed_ch5_gains_cap_the_playout_delay_and_every_report_shows_it() {
    let overrides = [
        "netsim.forward.delay_s=0.16",
        "netsim.backward.delay_s=0.16",
        "netsim.forward.jitter_s=0.02",
        "netsim.backward.jitter_s=0.02",
    ];
    let overrides: Vec<Override> = overrides.iter().map(|s| s.parse().unwrap()).collect();
    let scenario = Scenario::load(&file("ch5-regulation.toml"), &overrides).unwrap();
    let options = RunOptions { trace: true, ..RunOptions::default() };
    let out = run_lockstep(&scenario, options, &mut |_| {}).unwrap();
    let (m, v) = (&out.metrics, &out.metrics.vehicles[0]);
    let playout = v.playout_delay.expect("commands were issued");
    assert!(playout.cap_events >= 1, "{playout:?}\n{}", m.table());
    // The cap holds: the playout never exceeds the bound (1 ms: the apply
    // times' step grid), whatever the delays asked for.
    let bound_s = 0.95 * std::f64::consts::PI / 8.0 - 0.16;
    assert!(playout.max_s <= bound_s + 1e-3, "{playout:?} above {bound_s}");
    assert!(m.table().contains(&format!("capped at the certified bound {} times", playout.cap_events)));
    let rows = &out.trace.as_ref().expect("traced").rows;
    let capped_rows = rows.iter().filter(|r| r.playout_capped.is_some_and(|(c, _)| c)).count();
    assert!(capped_rows > 0, "no trace row shows the cap");
    let last_entries = rows.iter().filter_map(|r| r.playout_capped).map(|(_, n)| n).max();
    assert_eq!(last_entries, Some(playout.cap_events), "the trace counts every entry");
}

/// Counts the laps of each stage.
struct LapCounter([u64; Stage::ALL.len()]);

impl StageLaps for LapCounter {
    fn lap(&mut self, stage: Stage) {
        self.0[stage as usize] += 1;
    }
}

#[test]
fn a_run_timed_by_stage_is_the_same_run_and_laps_every_stage() {
    // Through jitter, so packets are reordered and every path of the loop runs.
    let scenario =
        Scenario::load(&file("formation-4.toml"), &["duration_s=2".parse::<Override>().unwrap()]).unwrap();
    let plain = run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).unwrap();
    let mut laps = LapCounter([0; Stage::ALL.len()]);
    let timed = run_lockstep_timed(&scenario, RunOptions::default(), &mut laps).unwrap();
    assert_eq!(plain.metrics, timed.metrics);
    for stage in Stage::ALL {
        assert!(laps.0[stage as usize] > 0, "{} never lapped: {:?}", stage.name(), laps.0);
    }
    // The ground ticks at 500 Hz for 4 vehicles and the loop passes each
    // plant step: at least 2,000 loop laps over 2 s.
    assert!(laps.0[Stage::Loop as usize] >= 2000, "{:?}", laps.0);
}

/// A fleet of `n` hovering in a line through a jittery, lossy, reordering
/// link both ways, as the lockstep bench's formation flies.
const HOVER_HALF_A_METRE_UP: &str = "[ground.reference]\nkind = \"hover\"\nposition_m = [0.0, 0.0, 1.5]\n";

fn fleet_through_a_real_network(n: u32, ground_extra: &str) -> Scenario {
    fleet_through_a_real_network_flying(n, ground_extra, HOVER_HALF_A_METRE_UP)
}

/// `reference` is the `[ground.reference]` table (and any further tables
/// before the fleet's).
fn fleet_through_a_real_network_flying(n: u32, ground_extra: &str, reference: &str) -> Scenario {
    let mut text = String::from(
        "name = \"fleet-threads\"\nduration_s = 2.0\nground_knows_initial_state = true\nseed = 5\n\
         [vehicle]\narmed_at_start = true\nstate_rate_hz = 500.0\n[vehicle.initial]\nposition_m = [0.0, 0.0, 1.0]\n\
         [netsim.forward]\ndelay_s = 0.05\njitter_s = 0.01\ndistribution = \"pareto-normal\"\nreorder = 0.02\n\
         loss = { model = \"gilbert-elliott\", p = 0.02, r = 0.3 }\n\
         [netsim.backward]\ndelay_s = 0.05\njitter_s = 0.01\ndistribution = \"normal\"\nordering = \"fifo\"\n\
         loss = { model = \"gilbert-elliott\", p = 0.02, r = 0.3 }\n\
         [ground]\ncontrol_rate_hz = 500.0\nwait_for_clock_estimate = true\n",
    );
    text.push_str(ground_extra);
    text.push_str(reference);
    for id in 1..=n {
        text.push_str(&format!("[[fleet]]\nid = {id}\noffset_m = [{}.0, 0.0, 0.0]\n", id * 2));
    }
    Scenario::from_toml_str(&text, Path::new("<fleet>"), &[]).unwrap()
}

/// Split into shards on threads of their own, a fleet flies as it flies
/// on one thread: the metrics and the trace are the same to the last bit
/// (compared through their `Debug` text, so a NaN compares equal to
/// itself), through jitter, reordering and bursty loss, with clock pings.
/// A station over its vehicle limit refuses the same vehicles threaded.
#[test]
fn a_fleet_split_across_threads_flies_as_on_one_thread() {
    use teleop_scenarios::lockstep::shard_count;
    assert_eq!(shard_count(20, 2), 2);
    assert_eq!(shard_count(24, 3), 3);
    assert_eq!(shard_count(15, 2), 1, "shards of fewer than 8 vehicles are not worth a thread");
    for (n, threads, ground_extra) in [(20, 2, ""), (24, 3, ""), (20, 2, "max_vehicles = 12\n")] {
        let scenario = fleet_through_a_real_network(n, ground_extra);
        let one = run_lockstep(&scenario, RunOptions { trace: true, ..RunOptions::default() }, &mut |_| {})
            .unwrap();
        let split = run_lockstep(
            &scenario,
            RunOptions { trace: true, threads, ..RunOptions::default() },
            &mut |_| {},
        )
        .unwrap();
        assert_eq!(one.metrics.vehicles.len(), n as usize);
        let lost: u64 = one.metrics.vehicles.iter().map(|v| v.drops.cmd_lost).sum();
        assert!(lost > 0, "the link must lose commands for the test to mean anything");
        assert_eq!(
            format!("{:?}", one.metrics),
            format!("{:?}", split.metrics),
            "{n} vehicles on {threads} threads"
        );
        assert_eq!(
            format!("{:?}", one.trace),
            format!("{:?}", split.trace),
            "{n} vehicles on {threads} threads"
        );
    }
}

/// Without a trace or an observer each shard scores its own vehicles on
/// its own thread; the shares' metrics must be one scorer's to the last
/// bit: untraced runs on 1, 2 and 3 threads against a traced run on one
/// thread, which scores every vehicle on the run's thread. Also when a
/// vehicle diverges and ends the run: the reference climbs 10 m in 0.5 s
/// from 0.8 s, and the first vehicle more than 1 m off stops every shard
/// at the same instant, or the counters of the others would differ. Link
/// noise makes that one vehicle, not all at once: vehicle 10, in the
/// second of three shards, so a worker's divergence stops the run's own.
#[test]
fn shards_that_score_themselves_give_one_scorers_metrics_and_stop_together() {
    const CLIMB_AWAY: &str = "[ground.reference]\nkind = \"waypoints\"\n\
        [[ground.reference.waypoints]]\ntime_s = 0.0\nposition_m = [0.0, 0.0, 1.0]\n\
        [[ground.reference.waypoints]]\ntime_s = 0.8\nposition_m = [0.0, 0.0, 1.0]\n\
        [[ground.reference.waypoints]]\ntime_s = 1.3\nposition_m = [0.0, 0.0, 11.0]\n\
        [metrics]\ndivergence_m = 1.0\n";
    for (reference, diverges) in [(HOVER_HALF_A_METRE_UP, false), (CLIMB_AWAY, true)] {
        let scenario = fleet_through_a_real_network_flying(24, "", reference);
        let traced =
            run_lockstep(&scenario, RunOptions { trace: true, ..RunOptions::default() }, &mut |_| {})
                .unwrap();
        assert_eq!(traced.metrics.vehicles.len(), 24);
        if diverges {
            assert!(!traced.metrics.stable, "the climb must end the run");
            let ended_s = traced.metrics.duration_s;
            assert!(ended_s > 0.8 && ended_s < 1.3, "it ends during the climb, not at {ended_s} s");
            let beyond: Vec<u32> = traced
                .metrics
                .vehicles
                .iter()
                .filter(|v| v.max_position_error_m > 1.0)
                .map(|v| v.id)
                .collect();
            assert_eq!(beyond, [10], "one vehicle diverges first");
        } else {
            assert!(traced.metrics.stable);
            assert_eq!(traced.metrics.duration_s, scenario.duration_s);
        }
        for threads in [1, 2, 3] {
            let untraced =
                run_lockstep(&scenario, RunOptions { threads, ..RunOptions::default() }, &mut |_| {})
                    .unwrap();
            assert!(untraced.trace.is_none());
            assert_eq!(
                format!("{:?}", traced.metrics),
                format!("{:?}", untraced.metrics),
                "on {threads} threads, diverging: {diverges}"
            );
        }
    }
}
