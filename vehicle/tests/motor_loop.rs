//! The motor loop through its public API: jitter buffer, applied-command
//! feedback, modes, failsafe, hand-back, actuation reporting and the backend
//! trait.

use nalgebra::Vector3;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use std::collections::HashMap;
use teleop_protocol::{
    Capabilities, Command, CommandMode, EarlierCommand, Ping, State, Time, VehicleMode, EARLIER_COMMANDS,
};
use teleop_vehicle::frames::{euler_zyx_from_world_from_body, GRAVITY_M_S2};
use teleop_vehicle::{
    ActuationConfig, ActuationKind, ActuationReport, BackendInfo, IdleHold, InitialStateConfig,
    ParamOverrides, PlantBackend, PlantInput, Preset, RigidBodyState, SensorConfig, VehicleConfig,
    VehicleCore, Wrench,
};

const MASS: f64 = 0.468; // thesis-ch5 preset

/// The ground these tests command from (the control lease's holder).
const GROUND: u64 = 1;

/// A vehicle armed at start (these tests fly from t = 0, as a scenario
/// that places it in the air does); arming itself is tested on its own.
fn armed() -> VehicleConfig {
    VehicleConfig { armed_at_start: true, ..Default::default() }
}

fn ms(t: i64) -> Time {
    Time::from_millis(t)
}

fn cmd(seq: u64, apply_at: Time, thrust_n: f64) -> Command {
    Command {
        seq,
        issue_time_ground: Time::ZERO,
        ground_id: GROUND,
        apply_at_vehicle: apply_at,
        thrust_n,
        torque_body_nm: [0.0; 3],
        mode: CommandMode::Fly,
        earlier: Default::default(),
    }
}

fn airborne(z: f64) -> VehicleConfig {
    VehicleConfig {
        initial: InitialStateConfig { position_m: [0.0, 0.0, z], ..Default::default() },
        armed_at_start: true,
        ..Default::default()
    }
}

fn hover() -> f64 {
    MASS * GRAVITY_M_S2
}

/// The accounting invariant of `VehicleCounters`: every received command is
/// settled exactly once or still in the buffer.
fn assert_accounted(core: &VehicleCore) {
    let s = core.stats();
    let settled = s.cmd_applied
        + s.cmd_superseded
        + s.cmd_late_dropped
        + s.cmd_duplicate
        + s.cmd_stale
        + s.cmd_invalid
        + s.cmd_disarmed
        + s.cmd_not_in_control;
    assert_eq!(settled, s.cmd_settled());
    let in_buffer = core.pending_commands() as u64 + u64::from(core.held_command_seq().is_some());
    assert_eq!(in_buffer, core.commands_in_buffer());
    assert_eq!(settled + in_buffer, s.cmd_received, "{s:?}");
}

/// Ticks every millisecond from `from` to `to` (inclusive), collecting states.
fn run(core: &mut VehicleCore, from_ms: i64, to_ms: i64) -> Vec<State> {
    (from_ms..=to_ms).flat_map(|t| core.tick(ms(t))).collect()
}

#[test]
fn idle_hovers_and_samples_at_the_state_rate() {
    let mut core = VehicleCore::new_simulated(7, &airborne(2.0), 1).unwrap();
    assert_eq!(core.info().id, 7);
    assert_eq!(core.info().state_rate_hz, 200.0);
    let states = run(&mut core, 0, 1000);
    // 0, 5, ..., 1000 ms: 201 samples at 200 Hz, stamped on the step grid.
    assert_eq!(states.len(), 201);
    for (k, s) in states.iter().enumerate() {
        assert_eq!(s.seq, k as u64 + 1);
        assert_eq!(s.sample_time_vehicle, ms(5 * k as i64));
        assert_eq!((s.mode, s.acting_cmd_seq), (VehicleMode::Idle, 0));
    }
    // Idle applies m g exactly: the plant does not move (rounding only).
    let truth = core.truth().unwrap();
    assert!((truth.position_m - Vector3::new(0.0, 0.0, 2.0)).norm() < 1e-9);
    assert_eq!(core.applied_wrench().thrust_n, hover());
    // A single tick over a long span returns every sample in it.
    assert_eq!(core.tick(ms(1100)).len(), 20);
}

#[test]
fn early_commands_wait_for_their_apply_time() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(100), 6.0));
    let states = run(&mut core, 1, 99);
    assert!(states.iter().all(|s| s.mode == VehicleMode::Idle && s.acting_cmd_seq == 0));
    assert_eq!(core.applied_wrench().thrust_n, hover());
    assert_eq!(core.pending_commands(), 1);
    let states = run(&mut core, 100, 100);
    assert_eq!((states[0].mode, states[0].acting_cmd_seq), (VehicleMode::Remote, 1));
    // The step starting at 100 ms carries the command.
    core.tick(ms(101));
    assert_eq!(core.applied_wrench().thrust_n, 6.0);
    let s = core.stats();
    assert_eq!((s.cmd_received, s.cmd_applied, s.cmd_late), (1, 1, 0));
}

#[test]
fn late_commands_act_at_the_next_step_and_are_counted() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    run(&mut core, 0, 50);
    core.on_command(ms(50), &cmd(1, ms(20), 5.0));
    core.tick(ms(51));
    assert_eq!(core.applied_wrench().thrust_n, 5.0);
    assert_eq!(core.mode(), VehicleMode::Remote);
    assert_eq!(core.stats().cmd_late, 1);
    // It acts since the grid step after its arrival, not since its apply time.
    assert_eq!(core.acting_since_vehicle(), ms(50));
}

#[test]
fn duplicates_reordered_and_missing_commands_are_told_apart() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(10), 5.0));
    core.on_command(ms(1), &cmd(1, ms(10), 5.0)); // duplicate of the newest
    core.on_command(ms(2), &cmd(3, ms(30), 5.5)); // 2 is missing so far
    core.on_command(ms(3), &cmd(2, ms(20), 9.0)); // reordered: kept, fills the gap
    core.on_command(ms(4), &cmd(1, ms(10), 5.0)); // duplicate of an older one
    core.on_command(ms(5), &cmd(7, ms(40), 6.0)); // 4..6 missing
    let s = core.stats();
    assert_eq!((s.cmd_received, s.cmd_duplicate, s.cmd_reordered, s.cmd_missing), (6, 2, 1, 3));
    assert_eq!(core.pending_commands(), 4);
    // The reordered command acts at its apply time: thrust goes 5 -> 9 -> 5.5 -> 6.
    let mut thrusts = Vec::new();
    for t in 1..=45 {
        core.tick(ms(t));
        thrusts.push(core.applied_wrench().thrust_n);
    }
    assert_eq!((thrusts[10], thrusts[20], thrusts[30], thrusts[40]), (5.0, 9.0, 5.5, 6.0));
    // Between apply times the previous command keeps acting (zero-order hold).
    assert_eq!((thrusts[15], thrusts[25]), (5.0, 9.0));
    assert_eq!(core.stats().cmd_applied, 4);
    // Non-finite and far-future commands are refused.
    core.on_command(ms(45), &cmd(8, ms(50), f64::NAN));
    core.on_command(ms(45), &cmd(9, ms(45) + Time::from_secs_f64(10.0), 1.0));
    let s = core.stats();
    assert_eq!(s.cmd_invalid, 2);
    assert_eq!((s.cmd_superseded, s.cmd_late, s.cmd_late_dropped, s.cmd_stale), (0, 0, 0, 0));
    assert_accounted(&core);
}

#[test]
fn several_commands_due_in_one_step_use_the_latest_apply_time() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(10), 5.0));
    core.on_command(ms(0), &cmd(2, ms(10), 5.5));
    core.tick(ms(12));
    // Same apply time: the higher sequence wins.
    assert_eq!(core.applied_wrench().thrust_n, 5.5);
    assert_eq!(core.stats().cmd_superseded, 1);
    core.on_command(ms(12), &cmd(3, ms(15) + Time::from_micros(200), 6.5));
    core.on_command(ms(12), &cmd(4, ms(15) + Time::from_micros(700), 6.0));
    core.tick(ms(20));
    // Due in the same 1 ms step (from 16 ms): the later apply time wins.
    assert_eq!(core.applied_wrench().thrust_n, 6.0);
    assert_eq!(core.acting_cmd_seq(), 4);
    // Apply time orders, not sequence: a newer command due before an older
    // one acts first, then the older one at its own apply time.
    core.on_command(ms(20), &cmd(6, ms(30), 7.0));
    core.on_command(ms(20), &cmd(5, ms(40), 8.0));
    core.tick(ms(35));
    assert_eq!(core.applied_wrench().thrust_n, 7.0);
    core.tick(ms(45));
    assert_eq!(core.applied_wrench().thrust_n, 8.0);
    let s = core.stats();
    assert_eq!((s.cmd_superseded, s.cmd_applied), (2, 4));
    assert_accounted(&core);
}

#[test]
fn reordered_arrivals_before_their_apply_times_all_act_in_apply_time_order() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    // Five commands 10 ms apart, arriving shuffled within 5 ms.
    for (t, seq) in [(0, 3), (1, 1), (2, 5), (3, 2), (4, 4)] {
        core.on_command(ms(t), &cmd(seq, ms(10 * seq as i64), seq as f64));
        core.tick(ms(t));
    }
    let s = core.stats();
    // 1, 2 and 4 arrived behind a higher sequence; no gap is left.
    assert_eq!((s.cmd_reordered, s.cmd_missing, core.pending_commands()), (3, 0, 5));
    let mut acted = Vec::new();
    for t in 5..=60 {
        core.tick(ms(t));
        let seq = core.acting_cmd_seq();
        if seq != 0 && acted.last() != Some(&seq) {
            acted.push(seq);
            assert_eq!(core.acting_since_vehicle(), ms(10 * seq as i64));
        }
    }
    assert_eq!(acted, [1, 2, 3, 4, 5]);
    let s = core.stats();
    assert_eq!((s.cmd_applied, s.cmd_superseded, s.cmd_late, s.cmd_late_dropped), (5, 0, 0, 0));
    assert_accounted(&core);
}

#[test]
fn duplicates_are_dropped_whether_the_original_waits_acts_or_acted() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(10), 5.0));
    core.on_command(ms(0), &cmd(2, ms(20), 6.0));
    core.on_command(ms(1), &cmd(2, ms(20), 6.0)); // original waiting
    run(&mut core, 1, 12);
    core.on_command(ms(12), &cmd(1, ms(10), 5.0)); // original acting
    run(&mut core, 13, 25);
    core.on_command(ms(25), &cmd(1, ms(10), 5.0)); // original acted
    core.on_command(ms(25), &cmd(2, ms(20), 6.0)); // original acting
    run(&mut core, 26, 30);
    let s = core.stats();
    assert_eq!((s.cmd_received, s.cmd_duplicate, s.cmd_applied), (6, 4, 2));
    assert_eq!((s.cmd_reordered, s.cmd_late, s.cmd_late_dropped), (0, 0, 0));
    // A duplicate is not an arrival: the feedback still names an original
    // (the slowest since the last sample, here the first: same arrival,
    // earlier apply... both issued at 0, arrived at 0: the first wins ties).
    assert_eq!(core.last_arrived_cmd(), Some((1, ms(0))));
    assert_eq!(core.acting_cmd_seq(), 2);
    assert_accounted(&core);
}

#[test]
fn a_late_command_acts_when_nothing_later_acts_and_is_dropped_otherwise() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    run(&mut core, 0, 10);
    core.on_command(ms(10), &cmd(1, ms(30), 5.0));
    run(&mut core, 11, 40);
    core.on_command(ms(40), &cmd(3, ms(60), 7.0));
    run(&mut core, 41, 50);
    // Late (apply 45 < 50), but only command 1 (apply 30) acts and command 3
    // is not due yet: it acts from the next step.
    core.on_command(ms(50), &cmd(2, ms(45), 6.0));
    core.tick(ms(51));
    assert_eq!((core.applied_wrench().thrust_n, core.acting_cmd_seq()), (6.0, 2));
    assert_eq!(core.acting_since_vehicle(), ms(50));
    run(&mut core, 52, 61);
    assert_eq!(core.applied_wrench().thrust_n, 7.0);
    // Late behind command 3 (apply 60), which acts: dropped.
    core.on_command(ms(61), &cmd(4, ms(55), 8.0));
    run(&mut core, 62, 100);
    assert_eq!((core.applied_wrench().thrust_n, core.acting_cmd_seq()), (7.0, 3));
    // Two late ones in one burst: the second is ordered before the first,
    // already due, so it is dropped at once.
    core.on_command(ms(100), &cmd(6, ms(98), 9.5));
    core.on_command(ms(100), &cmd(5, ms(97), 9.0));
    core.tick(ms(101));
    assert_eq!(core.applied_wrench().thrust_n, 9.5);
    let s = core.stats();
    assert_eq!((s.cmd_applied, s.cmd_late, s.cmd_late_dropped, s.cmd_superseded), (4, 2, 2, 0));
    // Arrival order 1, 3, 2, 4, 6, 5: two behind a higher sequence, no gap left.
    assert_eq!((s.cmd_reordered, s.cmd_missing), (2, 0));
    assert_accounted(&core);
}

#[test]
fn state_packets_report_the_acting_command_and_the_last_arrival() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    let feedback =
        |s: &State| (s.acting_cmd_seq, s.acting_since_vehicle, s.arrival_cmd_seq, s.arrival_vehicle);
    let mut states = core.tick(ms(0));
    core.on_command(ms(2), &cmd(1, ms(10), hover()));
    states.extend(run(&mut core, 1, 20));
    let got: Vec<_> = states.iter().map(feedback).collect();
    assert_eq!(
        got,
        [
            (0, Time::ZERO, 0, Time::ZERO),
            (0, Time::ZERO, 1, ms(2)),
            (1, ms(10), 1, ms(2)),
            (1, ms(10), 1, ms(2)),
            (1, ms(10), 1, ms(2)),
        ]
    );
    // The newest arrival by arrival time, whatever its sequence; duplicates
    // and invalid commands are not arrivals.
    core.on_command(ms(21), &cmd(3, ms(40), hover()));
    core.on_command(ms(22), &cmd(2, ms(30), hover()));
    core.on_command(ms(23), &cmd(3, ms(40), hover()));
    core.on_command(ms(24), &cmd(9, ms(40), f64::NAN));
    let s = run(&mut core, 21, 25);
    assert_eq!(feedback(&s[0]), (1, ms(10), 2, ms(22)));
    let s = run(&mut core, 26, 47);
    assert_eq!(feedback(&s[0]), (2, ms(30), 2, ms(22)));
    assert_eq!(feedback(&s[2]), (3, ms(40), 2, ms(22)));
    // A late command acts from the step after it arrived.
    core.on_command(ms(47), &cmd(4, ms(45), hover()));
    let s = run(&mut core, 48, 50);
    assert_eq!(feedback(&s[0]), (4, ms(47), 4, ms(47)));
    // The failsafe acts on its own: no acting command, no "since".
    let s = run(&mut core, 51, 600);
    let last = s.last().unwrap();
    assert_eq!((last.mode, feedback(last)), (VehicleMode::Failsafe, (0, Time::ZERO, 4, ms(47))));
}

#[test]
fn a_command_numbered_before_a_disarm_never_rearms_the_motors() {
    let mut core = VehicleCore::new_simulated(1, &airborne(10.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(0), hover()));
    core.on_command(ms(0), &cmd(3, ms(200), hover()));
    run(&mut core, 1, 100);
    let mut disarm = cmd(4, ms(100), 0.0);
    disarm.mode = CommandMode::Disarm;
    core.on_command(ms(100), &disarm);
    // Command 2 was issued before the disarm and overtaken by it: although
    // its apply time is still ahead, it must not fly the vehicle again.
    core.on_command(ms(120), &cmd(2, ms(150), hover()));
    run(&mut core, 101, 300);
    assert_eq!((core.mode(), core.acting_cmd_seq()), (VehicleMode::Disarmed, 4));
    assert_eq!(core.acting_since_vehicle(), ms(100));
    // Command 3 (waiting) was superseded by the disarm; command 2 arrived
    // to a disarmed vehicle and was refused as such.
    let s = core.stats();
    assert_eq!((s.cmd_applied, s.cmd_superseded, s.cmd_disarmed), (2, 1, 1));
    assert_accounted(&core);
    // After an Arm, a command numbered after it flies.
    let mut arm = cmd(5, ms(300), 0.0);
    arm.mode = CommandMode::Arm;
    core.on_command(ms(300), &arm);
    core.on_command(ms(300), &cmd(6, ms(310), hover()));
    run(&mut core, 301, 311);
    assert_eq!((core.mode(), core.acting_cmd_seq()), (VehicleMode::Remote, 6));
}

/// Flies hover commands at 100 Hz with a 50 ms lead from `from` to `to` ms.
fn stream(core: &mut VehicleCore, seq: &mut u64, from_ms: i64, to_ms: i64, states: &mut Vec<State>) {
    for t in from_ms..=to_ms {
        if t % 10 == 0 {
            *seq += 1;
            core.on_command(ms(t), &cmd(*seq, ms(t + 50), hover()));
        }
        states.extend(core.tick(ms(t)));
    }
}

/// Streams a command every 10 ms (as [`stream`]) from `from_ms` to `to_ms`
/// and returns the first tick at which the vehicle is back in Remote.
fn stream_until_remote(core: &mut VehicleCore, seq: &mut u64, from_ms: i64, to_ms: i64) -> Option<i64> {
    let mut back = None;
    for t in from_ms..=to_ms {
        if t % 10 == 0 {
            *seq += 1;
            core.on_command(ms(t), &cmd(*seq, ms(t + 50), hover()));
        }
        core.tick(ms(t));
        if back.is_none() && core.mode() == VehicleMode::Remote {
            back = Some(t);
        }
    }
    back
}

#[test]
fn lost_link_enters_failsafe_descends_lands_and_disarms() {
    let mut config = airborne(3.0);
    config.ground_plane = true;
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    let (mut seq, mut states) = (0, Vec::new());
    stream(&mut core, &mut seq, 0, 1000, &mut states);
    assert_eq!(core.mode(), VehicleMode::Remote);
    // The last command arrived at 1000 ms: failsafe after 0.5 s without one.
    let mut entered = None;
    for t in 1001..=1600 {
        core.tick(ms(t));
        if entered.is_none() && core.mode() == VehicleMode::Failsafe {
            entered = Some(t);
        }
    }
    // Entry on the first 1 ms step strictly after 1000 + 500 ms.
    assert_eq!(entered, Some(1501));
    assert_eq!(core.stats().failsafe_events, 1);
    // Descent at 0.5 m/s, level: 2.5 s (five time constants of the 2/s
    // vertical loop) after entry the speed is within e^-5 = 0.7 % (bound 2 %).
    let mut vz_at_4000 = 0.0;
    let mut touchdown = None;
    for t in 1601..=10_000 {
        let s = core.tick(ms(t));
        if t == 4000 {
            let truth = core.truth().unwrap();
            vz_at_4000 = truth.velocity_m_s.z;
            let euler = euler_zyx_from_world_from_body(&truth.world_from_body);
            assert!(euler.x.abs() < 1e-6 && euler.y.abs() < 1e-6);
        }
        if touchdown.is_none() && core.mode() == VehicleMode::Disarmed {
            touchdown = Some(t);
        }
        states.extend(s);
    }
    assert!((vz_at_4000 + 0.5).abs() < 0.01, "{vz_at_4000}");
    // From 3 m with a first-order speed loop: z(s) = 3 - 0.5 (s - (1 - e^-2s)/2)
    // reaches 0 at s = 6.5 s after entry, i.e. near 8.0 s; the 5 ms sensing
    // period and rounding allow +-50 ms.
    let touchdown = touchdown.expect("touched down");
    assert!((7950..8050).contains(&touchdown), "{touchdown}");
    assert_eq!(core.stats().touchdowns, 1);
    // Resting on the ground, motors off; every packet reported the mode.
    let truth = core.truth().unwrap();
    assert_eq!((truth.position_m.z, truth.velocity_m_s.z), (0.0, 0.0));
    assert_eq!(core.applied_wrench().thrust_n, 0.0);
    assert!(states.iter().any(|s| s.mode == VehicleMode::Failsafe && s.acting_cmd_seq == 0));
    assert_eq!(states.last().unwrap().mode, VehicleMode::Disarmed);
}

#[test]
fn control_returns_only_after_the_handback_holdoff() {
    let mut core = VehicleCore::new_simulated(1, &airborne(5.0), 1).unwrap();
    let (mut seq, mut states) = (0, Vec::new());
    stream(&mut core, &mut seq, 0, 500, &mut states);
    run(&mut core, 501, 1200);
    assert_eq!(core.mode(), VehicleMode::Failsafe);
    // Fresh commands from 1300 ms on; a stray one 150 ms before (more than
    // the 100 ms allowed gap) does not start the streak.
    seq += 1;
    core.on_command(ms(1150), &cmd(seq, ms(1200), hover()));
    run(&mut core, 1201, 1299);
    assert_eq!(core.mode(), VehicleMode::Failsafe);
    let back = stream_until_remote(&mut core, &mut seq, 1300, 2500);
    // Streak from 1300 ms; hold-off 0.5 s: back at 1800 ms exactly (a due
    // command that arrived within the streak exists from 1350 ms on).
    assert_eq!(back, Some(1800));
    assert_eq!(core.stats().failsafe_events, 1);
    assert_accounted(&core);
    assert_eq!(core.applied_wrench().thrust_n, hover());
}

#[test]
fn a_gap_longer_than_the_allowed_restarts_the_holdoff() {
    let mut core = VehicleCore::new_simulated(1, &airborne(5.0), 1).unwrap();
    let (mut seq, mut states) = (0, Vec::new());
    stream(&mut core, &mut seq, 0, 200, &mut states);
    run(&mut core, 201, 800);
    assert_eq!(core.mode(), VehicleMode::Failsafe);
    // Commands from 800 to 1100, a 200 ms gap, then again from 1300 ms.
    stream(&mut core, &mut seq, 801, 1100, &mut states);
    run(&mut core, 1101, 1299);
    assert_eq!(core.mode(), VehicleMode::Failsafe);
    let back = stream_until_remote(&mut core, &mut seq, 1300, 2000);
    assert_eq!(back, Some(1800));
}

#[test]
fn disarm_command_stops_the_motors_at_once_and_only_an_arm_restarts_them() {
    let config = VehicleConfig {
        actuation: ActuationConfig { kind: ActuationKind::Motors, ..Default::default() },
        ..airborne(10.0)
    };
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(0), hover()));
    run(&mut core, 1, 100);
    assert!(core.motor_speeds_rad_s().iter().all(|w| *w > 500.0));
    let mut disarm = cmd(2, ms(500), 0.0);
    disarm.mode = CommandMode::Disarm;
    core.on_command(ms(100), &disarm);
    assert_eq!(core.mode(), VehicleMode::Disarmed);
    run(&mut core, 101, 400);
    // 300 ms is 15 motor time constants: the rotors have stopped.
    assert!(core.motor_speeds_rad_s().iter().all(|w| *w < 1e-3), "{:?}", core.motor_speeds_rad_s());
    // No failsafe while disarmed on command, even without commands.
    run(&mut core, 401, 1500);
    assert_eq!((core.mode(), core.stats().failsafe_events), (VehicleMode::Disarmed, 0));
    // A Fly command does not restart the motors: refused, counted.
    core.on_command(ms(1500), &cmd(3, ms(1510), hover()));
    run(&mut core, 1501, 1600);
    assert_eq!(core.mode(), VehicleMode::Disarmed);
    assert!(core.motor_speeds_rad_s().iter().all(|w| *w < 1e-3));
    assert_eq!(core.stats().cmd_disarmed, 1);
    // An Arm does; the next Fly flies.
    let mut arm = cmd(4, ms(1600), 0.0);
    arm.mode = CommandMode::Arm;
    core.on_command(ms(1600), &arm);
    assert_eq!((core.mode(), core.stats().arms), (VehicleMode::Idle, 1));
    core.on_command(ms(1600), &cmd(5, ms(1610), hover()));
    run(&mut core, 1601, 1611);
    assert_eq!(core.mode(), VehicleMode::Remote);
    assert_accounted(&core);
}

#[test]
fn motor_saturation_is_timed_and_its_shortfall_recorded() {
    let config = VehicleConfig {
        actuation: ActuationConfig { kind: ActuationKind::Motors, ..Default::default() },
        ..airborne(10.0)
    };
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    core.tick(ms(0));
    // 15 N: beyond the motors' 9.2 N, within the envelope's 4 m g = 18.4 N.
    core.on_command(ms(0), &cmd(1, ms(0), 15.0));
    core.on_command(ms(0), &cmd(2, ms(200), hover()));
    run(&mut core, 1, 400);
    let s = core.stats();
    let max_thrust = 4.0 * 2.98e-6 * 880.0_f64.powi(2);
    // 200 steps of 1 ms saturated (rounding of the accumulated sum only).
    assert!((s.saturation_time_s - 0.2).abs() < 1e-9, "{}", s.saturation_time_s);
    assert!((s.saturation_max_thrust_shortfall_n - (15.0 - max_thrust)).abs() < 1e-9);
    assert_eq!(s.cmd_clamped, 0);
    assert_eq!(s.saturation_max_torque_shortfall_nm, 0.0);
    // 200 ms (ten motor time constants) after the hover command the thrust
    // error is below e^-10 of the 4.6 N step, times 2 for the squared speeds.
    assert!((core.applied_wrench().thrust_n - hover()).abs() < 5e-4);
    let w = core.motor_speeds_rad_s();
    assert!(w.iter().all(|x| (x - w[0]).abs() < 1e-9));
}

#[test]
fn same_seed_same_run_and_pings_are_answered() {
    let mut config = airborne(3.0);
    config.sensor =
        SensorConfig { position_noise_m: [0.01; 3], omega_noise_rad_s: [0.001; 3], ..Default::default() };
    config.disturbance.force = teleop_vehicle::DisturbanceProfile::GaussMarkov {
        mean: [0.0; 3],
        sigma: [0.1; 3],
        time_constant_s: 0.5,
    };
    let go = |seed| {
        let mut core = VehicleCore::new_simulated(1, &config, seed).unwrap();
        run(&mut core, 0, 300)
    };
    assert_eq!(go(5), go(5));
    assert_ne!(go(5), go(6));
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    let pong = core.on_ping(ms(42), &Ping { seq: 9, sent_ground: ms(40) });
    assert_eq!(
        (pong.seq, pong.sent_ground, pong.received_vehicle, pong.sent_vehicle),
        (9, ms(40), ms(42), ms(42))
    );
}

/// A backend that integrates nothing and reports a fixed state, as a
/// MAVLink autopilot would report its own estimate: the motor loop runs
/// unchanged on it.
struct RecordingBackend {
    inputs: Vec<PlantInput>,
    state: RigidBodyState,
}

impl PlantBackend for RecordingBackend {
    fn step(&mut self, _dt_s: f64, input: &PlantInput) -> ActuationReport {
        self.inputs.push(*input);
        ActuationReport::default()
    }
    fn sample(&mut self) -> RigidBodyState {
        self.state
    }
    fn truth(&self) -> Option<RigidBodyState> {
        None
    }
    fn info(&self) -> BackendInfo {
        BackendInfo {
            nominal: VehicleConfig::default().nominal(),
            capabilities: teleop_protocol::Capabilities(teleop_protocol::Capabilities::MAVLINK),
        }
    }
    fn motor_speeds_rad_s(&self) -> [f64; 4] {
        [0.0; 4]
    }
    fn applied_wrench(&self) -> Wrench {
        match self.inputs.last() {
            Some(PlantInput::Wrench(w)) => *w,
            _ => Wrench::default(),
        }
    }
}

#[test]
fn the_motor_loop_runs_on_a_non_simulated_backend() {
    let backend = RecordingBackend {
        inputs: Vec::new(),
        state: RigidBodyState { position_m: Vector3::new(0.0, 0.0, 4.0), ..Default::default() },
    };
    let mut core = VehicleCore::new(3, &armed(), Box::new(backend)).unwrap();
    assert!(core.info().capabilities.has(teleop_protocol::Capabilities::MAVLINK));
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(5), 3.0));
    let states = run(&mut core, 1, 20);
    assert_eq!(core.truth(), None);
    assert_eq!(core.applied_wrench().thrust_n, 3.0);
    assert!(states.iter().all(|s| s.position_m == [0.0, 0.0, 4.0]));
    let bad = VehicleConfig { step_hz: 0.0, ..Default::default() };
    assert!(VehicleCore::new_simulated(1, &bad, 1).is_err());
}

#[test]
fn failsafe_also_lands_through_the_motors_from_a_tilted_start() {
    let mut config = VehicleConfig {
        actuation: ActuationConfig {
            kind: ActuationKind::Motors,
            rotor_inertia_kg_m2: 3e-5,
            ..Default::default()
        },
        ground_plane: true,
        ..airborne(2.0)
    };
    config.initial.euler_zyx_rad = [0.3, -0.2, 1.0];
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    // One command that acts at once, then silence.
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(0), hover()));
    let mut touchdown = None;
    for t in 1..=10_000 {
        core.tick(ms(t));
        if t == 1500 {
            // One second of failsafe: level within 0.01 rad, heading held
            // (the PD's 6 rad/s bandwidth settles in well under a second).
            let e = euler_zyx_from_world_from_body(&core.truth().unwrap().world_from_body);
            assert!(e.x.abs() < 0.01 && e.y.abs() < 0.01, "{e}");
            assert!((e.z - 1.0).abs() < 0.05, "{e}");
        }
        if touchdown.is_none() && core.mode() == VehicleMode::Disarmed {
            touchdown = Some(t);
        }
    }
    assert!(touchdown.is_some());
    assert_eq!((core.stats().failsafe_events, core.stats().touchdowns), (1, 1));
    assert_eq!(core.truth().unwrap().position_m.z, 0.0);
}

#[test]
fn a_restarted_ground_numbering_from_one_takes_the_vehicle_back() {
    let mut core = VehicleCore::new_simulated(1, &airborne(5.0), 1).unwrap();
    let (mut seq, mut states) = (0, Vec::new());
    // The first ground streams 500 commands (seq 1..=500), then dies.
    stream(&mut core, &mut seq, 0, 4990, &mut states);
    assert_eq!((seq, core.mode()), (500, VehicleMode::Remote));
    run(&mut core, 4991, 5600);
    assert_eq!(core.mode(), VehicleMode::Failsafe);
    // A new ground starts its own numbering at 1: after the hold-off
    // (0.5 s of the new stream) the vehicle follows it.
    let mut new_seq = 0;
    let back = stream_until_remote(&mut core, &mut new_seq, 5600, 6500);
    assert_eq!(back, Some(6100), "hand-back 0.5 s after the new stream began");
    let s = core.stats();
    assert_eq!((s.cmd_duplicate, s.cmd_stale), (0, 0), "the new stream's commands were not refused as old");
    assert_accounted(&core);
    // Within a live stream, an old number is still refused (a repeat).
    let duplicates = core.stats().cmd_duplicate;
    core.on_command(ms(6500), &cmd(3, ms(6550), hover()));
    assert_eq!(core.stats().cmd_duplicate, duplicates + 1);
}

/// A backend that does nothing, for the long command-stream tests: the
/// motor loop's own cost only.
struct StillBackend;

impl PlantBackend for StillBackend {
    fn step(&mut self, _dt_s: f64, _input: &PlantInput) -> ActuationReport {
        ActuationReport::default()
    }
    fn sample(&mut self) -> RigidBodyState {
        RigidBodyState { position_m: Vector3::new(0.0, 0.0, 4.0), ..Default::default() }
    }
    fn truth(&self) -> Option<RigidBodyState> {
        None
    }
    fn info(&self) -> BackendInfo {
        BackendInfo {
            nominal: VehicleConfig::default().nominal(),
            capabilities: teleop_protocol::Capabilities(teleop_protocol::Capabilities::MAVLINK),
        }
    }
    fn motor_speeds_rad_s(&self) -> [f64; 4] {
        [0.0; 4]
    }
    fn applied_wrench(&self) -> Wrench {
        Wrench::default()
    }
}

fn still_core() -> VehicleCore {
    VehicleCore::new(1, &armed(), Box::new(StillBackend)).unwrap()
}

/// A ground streaming at 250 Hz through a bad link: jittered delays (many
/// late, much reordering), loss, duplicates, invalid and stale packets, a
/// disarm now and then, outages long enough for the failsafe and a new
/// stream, and a restarted numbering. After every tick each received
/// command is settled once or still buffered, and within a stream the
/// acting command's apply time never goes backwards.
#[test]
fn every_received_command_is_accounted_for_under_random_arrivals() {
    const END_MS: i64 = 9_000;
    let mut totals = teleop_vehicle::VehicleCounters::default();
    for seed in 0..4u64 {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut core = still_core();
        let mut in_flight: Vec<(Time, Command)> = Vec::new();
        // (stream, seq) -> apply time, to check the acting order.
        let mut applies: HashMap<(u32, u64), Time> = HashMap::new();
        let (mut stream, mut seq) = (0u32, 0u64);
        let mut last_acting: Option<(u32, Time)> = None;
        let mut last_seen = 0u64;
        let mut rearm = false;
        for t in 0..=END_MS {
            let outage = (2_000..2_700).contains(&t) || (6_000..6_800).contains(&t);
            if t == 6_400 {
                // The ground restarts during the second outage.
                (stream, seq) = (stream + 1, 0);
            }
            if t % 4 == 0 && !outage {
                seq += 1;
                let mut c = cmd(seq, ms(t + 40), hover());
                if std::mem::take(&mut rearm) {
                    // The ground arms again right after each disarm.
                    c.mode = CommandMode::Arm;
                } else if rng.random_bool(0.003) {
                    c.mode = CommandMode::Disarm;
                    rearm = true;
                }
                if rng.random_bool(0.01) {
                    c.thrust_n = f64::NAN;
                }
                applies.insert((stream, seq), c.apply_at_vehicle);
                if !rng.random_bool(0.05) {
                    let delay_us = 20_000 + (rng.random::<f64>().powi(3) * 60_000.0) as i64;
                    in_flight.push((ms(t) + Time::from_micros(delay_us), c));
                    if rng.random_bool(0.05) {
                        let again = rng.random_range(0..30_000);
                        in_flight.push((ms(t) + Time::from_micros(delay_us + again), c));
                    }
                }
                if rng.random_bool(0.01) && seq > 1100 {
                    in_flight.push((ms(t) + Time::from_micros(25_000), cmd(seq - 1100, ms(t), hover())));
                }
            }
            // Deliver what has arrived by t, in arrival order.
            in_flight.sort_by_key(|(at, _)| std::cmp::Reverse(*at));
            while in_flight.last().is_some_and(|(at, _)| *at <= ms(t)) {
                let (at, c) = in_flight.pop().unwrap();
                core.on_command(at, &c);
            }
            core.tick(ms(t));
            assert_accounted(&core);
            let acting = core.acting_cmd_seq();
            if acting != 0 && acting != last_seen && core.mode() == VehicleMode::Remote {
                let apply = applies[&(stream, acting)];
                if let Some((s, prev)) = last_acting {
                    if s == stream {
                        assert!(apply >= prev, "seed {seed} t {t}: {acting} applies {apply:?} < {prev:?}");
                    }
                }
                last_acting = Some((stream, apply));
            }
            last_seen = acting;
        }
        let s = core.stats();
        totals.cmd_received += s.cmd_received;
        totals.cmd_late += s.cmd_late;
        totals.cmd_late_dropped += s.cmd_late_dropped;
        totals.cmd_duplicate += s.cmd_duplicate;
        totals.cmd_reordered += s.cmd_reordered;
        totals.cmd_stale += s.cmd_stale;
        totals.cmd_invalid += s.cmd_invalid;
        totals.cmd_missing += s.cmd_missing;
        totals.cmd_superseded += s.cmd_superseded;
        totals.failsafe_events += s.failsafe_events;
        totals.cmd_disarmed += s.cmd_disarmed;
        totals.arms += s.arms;
    }
    // Every path was taken.
    let t = totals;
    for (name, n) in [
        ("late", t.cmd_late),
        ("late_dropped", t.cmd_late_dropped),
        ("duplicate", t.cmd_duplicate),
        ("reordered", t.cmd_reordered),
        ("stale", t.cmd_stale),
        ("invalid", t.cmd_invalid),
        ("missing", t.cmd_missing),
        ("superseded", t.cmd_superseded),
        ("failsafe", t.failsafe_events),
        ("arms", t.arms),
    ] {
        assert!(n > 0, "no {name} in {t:?}");
    }
}

/// Arrival schedules for the playout property: `n` commands with apply
/// times `STEP..4 STEP` apart (off the grid), arriving in any order, each
/// before its apply time (up to 30 ms before the earliest still to come).
fn shuffled_arrivals() -> impl Strategy<Value = (Vec<i64>, Vec<usize>, Vec<i64>)> {
    (1usize..40).prop_flat_map(|n| {
        (
            prop::collection::vec(1_000_000i64..=4_000_000, n),
            Just((0..n).collect::<Vec<_>>()).prop_shuffle(),
            prop::collection::vec(0i64..=30_000_000, n),
        )
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Whatever order they arrive in, commands that all arrive before their
    /// apply times act exactly in order, each for at least one step.
    #[test]
    fn any_arrival_order_before_the_apply_times_plays_the_commands_in_order(
        (gaps_ns, order, slack_ns) in shuffled_arrivals()
    ) {
        let n = gaps_ns.len();
        let mut apply = Vec::with_capacity(n);
        let mut at = Time::from_millis(50);
        for g in &gaps_ns {
            at += Time(*g);
            apply.push(at);
        }
        // The k-th arrival comes up to its slack before the earliest apply
        // time still to arrive, never before the previous arrival.
        let mut arrivals: Vec<(Time, usize)> = Vec::with_capacity(n);
        let mut prev = Time::ZERO;
        for k in 0..n {
            let earliest = order[k..].iter().map(|&i| apply[i]).min().unwrap();
            let arrival = (earliest - Time(slack_ns[k])).max(prev);
            prev = arrival;
            arrivals.push((arrival, order[k]));
        }
        let mut core = still_core();
        let mut acted = Vec::new();
        let mut next = 0;
        let end_ms = apply[n - 1].as_nanos() / 1_000_000 + 2;
        for t in 0..=end_ms {
            while next < n && arrivals[next].0 <= ms(t) {
                let (arrival, i) = arrivals[next];
                core.on_command(arrival, &cmd(i as u64 + 1, apply[i], 1.0 + i as f64));
                next += 1;
            }
            core.tick(ms(t));
            let seq = core.acting_cmd_seq();
            if seq != 0 && acted.last() != Some(&seq) {
                acted.push(seq);
            }
        }
        prop_assert_eq!(acted, (1..=n as u64).collect::<Vec<_>>());
        let s = core.stats();
        prop_assert_eq!((s.cmd_applied, s.cmd_superseded, s.cmd_late, s.cmd_late_dropped), (n as u64, 0, 0, 0));
        prop_assert_eq!((s.cmd_missing, core.commands_in_buffer()), (0, 0));
    }
}

#[test]
fn a_lost_command_is_recovered_from_the_next_ones_repeats_and_acts_on_time() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(10), 5.0));
    // Command 2 (apply 20 ms) is lost; command 3 repeats it and command 1.
    let mut third = cmd(3, ms(30), 7.0);
    third.earlier[0] =
        EarlierCommand { seq: 2, apply_at_vehicle: ms(20), thrust_n: 6.0, torque_body_nm: [0.0; 3] };
    third.earlier[1] =
        EarlierCommand { seq: 1, apply_at_vehicle: ms(10), thrust_n: 5.0, torque_body_nm: [0.0; 3] };
    core.on_command(ms(2), &third);
    let mut acting = Vec::new();
    for t in 1..=35 {
        core.tick(ms(t));
        if acting.last() != Some(&core.acting_cmd_seq()) {
            acting.push(core.acting_cmd_seq());
        }
        if t == 25 {
            assert_eq!(core.acting_since_vehicle(), ms(20), "the recovered command acted at its apply time");
        }
    }
    assert_eq!(acting, [0, 1, 2, 3]);
    // The lost packet turns up after all: a duplicate.
    core.on_command(ms(36), &cmd(2, ms(20), 6.0));
    let s = core.stats();
    assert_eq!((s.cmd_received, s.cmd_recovered, s.cmd_duplicate, s.cmd_applied), (4, 1, 1, 3));
    assert_eq!(s.cmd_missing, 0, "the gap was filled");
    assert_accounted(&core);
}

/// Forward error correction's reach: a burst of exactly
/// `EARLIER_COMMANDS` lost commands is filled from the next command's
/// repeats (every command acts on time, none missing); one more lost and
/// the oldest of the burst is gone (counted missing), the rest recovered.
#[test]
fn a_burst_of_as_many_lost_commands_as_the_repeats_is_recovered_and_one_more_is_counted_missing() {
    for burst in [EARLIER_COMMANDS, EARLIER_COMMANDS + 1] {
        let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
        core.tick(ms(0));
        // Command k acts at 10 k ms; 1 arrives, 2..=burst+1 are lost, and
        // burst+2 arrives at 5 ms carrying its repeats.
        core.on_command(ms(0), &cmd(1, ms(10), 5.0));
        let last = burst as u64 + 2;
        let mut carrier = cmd(last, ms(10 * last as i64), 6.0);
        for (slot, seq) in carrier.earlier.iter_mut().zip((1..last).rev()) {
            *slot = EarlierCommand {
                seq,
                apply_at_vehicle: ms(10 * seq as i64),
                thrust_n: 6.0,
                torque_body_nm: [0.0; 3],
            };
        }
        core.on_command(ms(5), &carrier);
        let mut acted = Vec::new();
        for t in 1..=10 * last as i64 + 5 {
            core.tick(ms(t));
            let seq = core.acting_cmd_seq();
            if seq != 0 && acted.last() != Some(&seq) {
                assert_eq!(core.acting_since_vehicle(), ms(10 * seq as i64), "command {seq} on time");
                acted.push(seq);
            }
        }
        let s = core.stats();
        let lost_for_good = (burst - EARLIER_COMMANDS) as u64;
        let expected: Vec<u64> = (1..=last).filter(|&q| q == 1 || q > 1 + lost_for_good).collect();
        assert_eq!(acted, expected, "burst of {burst}");
        assert_eq!(
            (s.cmd_recovered, s.cmd_missing),
            (EARLIER_COMMANDS as u64, lost_for_good),
            "burst of {burst}"
        );
        assert_accounted(&core);
    }
}

#[test]
fn repeats_of_commands_already_received_or_not_earlier_change_nothing() {
    let mut core = VehicleCore::new_simulated(1, &airborne(2.0), 1).unwrap();
    core.tick(ms(0));
    core.on_command(ms(0), &cmd(1, ms(10), 5.0));
    let mut second = cmd(2, ms(20), 6.0);
    second.earlier[0] =
        EarlierCommand { seq: 1, apply_at_vehicle: ms(10), thrust_n: 5.0, torque_body_nm: [0.0; 3] };
    // A "repeat" numbered after its carrier is not one: ignored.
    second.earlier[1] =
        EarlierCommand { seq: 9, apply_at_vehicle: ms(90), thrust_n: 1.0, torque_body_nm: [0.0; 3] };
    core.on_command(ms(1), &second);
    let s = core.stats();
    assert_eq!((s.cmd_received, s.cmd_recovered, s.cmd_duplicate), (2, 0, 0));
    assert_accounted(&core);
}

fn with_mode(mut c: Command, mode: CommandMode) -> Command {
    c.mode = mode;
    c
}

fn from_ground(mut c: Command, ground_id: u64) -> Command {
    c.ground_id = ground_id;
    c
}

/// Issue 13: with no ground, a vehicle never arms and its motors never
/// spin, however long it waits; Fly commands alone (no Arm) change nothing.
#[test]
fn a_vehicle_without_an_arm_never_spins_its_motors() {
    let config = VehicleConfig {
        actuation: ActuationConfig { kind: ActuationKind::Motors, ..Default::default() },
        ground_plane: true,
        ..Default::default()
    };
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    for t in 0..=60_000 {
        // Half-way through, a ground streams Fly commands but never arms.
        if t >= 30_000 && t % 4 == 0 {
            core.on_command(ms(t), &cmd(t as u64, ms(t + 20), 2.0 * hover()));
        }
        for s in core.tick(ms(t)) {
            assert_eq!((s.mode, s.motor_speeds_rad_s), (VehicleMode::Disarmed, [0.0; 4]), "t = {t} ms");
        }
    }
    assert_eq!(core.truth().unwrap().position_m.z, 0.0, "resting on the ground plane");
    let s = core.stats();
    assert_eq!((s.arms, s.cmd_applied), (0, 0));
    assert_eq!(s.cmd_disarmed, s.cmd_received);
}

/// Armed at start but no ground ever commands: the idle timeout lands it
/// (it does not hover forever); armed by a ground that then goes silent:
/// the normal timeout does.
#[test]
fn an_armed_vehicle_with_no_commands_lands_after_the_idle_timeout() {
    let mut core = VehicleCore::new_simulated(1, &airborne(1.0), 1).unwrap();
    let mut failsafe_at = None;
    for t in 0..=20_000 {
        core.tick(ms(t));
        if failsafe_at.is_none() && core.mode() == VehicleMode::Failsafe {
            failsafe_at = Some(t);
        }
    }
    // Idle timeout 10 s: failsafe on the first step strictly after it.
    assert_eq!(failsafe_at, Some(10_001));
    assert_eq!(core.mode(), VehicleMode::Disarmed, "landed (1 m at 0.5 m/s) and disarmed");
    assert_eq!(core.stats().touchdowns, 1);
}

/// One ground holds the lease; another's commands are refused (counted)
/// until the lease lapses or it takes over explicitly.
#[test]
fn the_control_lease_refuses_a_second_ground_until_it_lapses_or_is_taken_over() {
    let mut core = VehicleCore::new_simulated(1, &airborne(10.0), 1).unwrap();
    core.tick(ms(0));
    let mut seq = 0;
    let mut send = |core: &mut VehicleCore, t: i64, ground: u64, mode: CommandMode| {
        seq += 1;
        core.on_command(ms(t), &with_mode(from_ground(cmd(seq, ms(t + 10), hover()), ground), mode));
    };
    for t in (0..1000).step_by(10) {
        send(&mut core, t, GROUND, CommandMode::Fly);
        // The second ground (same key: the tag is not the question here) is refused.
        send(&mut core, t, 2, CommandMode::Fly);
        core.tick(ms(t + 5));
    }
    assert_eq!(core.lease_holder(ms(1000)), Some(GROUND));
    assert_eq!(core.stats().cmd_not_in_control, 100);
    // Its Disarm and Arm too: only the holder disarms.
    send(&mut core, 1000, 2, CommandMode::Disarm);
    assert_eq!(core.mode(), VehicleMode::Remote);
    assert_eq!(core.stats().cmd_not_in_control, 101);
    // An explicit takeover moves the lease at once; now the first ground is refused.
    send(&mut core, 1010, 2, CommandMode::Takeover);
    assert_eq!((core.lease_holder(ms(1010)), core.stats().lease_takeovers), (Some(2), 1));
    send(&mut core, 1020, GROUND, CommandMode::Fly);
    assert_eq!(core.stats().cmd_not_in_control, 102);
    // The new holder's stream flies (its own numbering would be fine too).
    for t in (1020..1400).step_by(10) {
        send(&mut core, t, 2, CommandMode::Fly);
        core.tick(ms(t + 5));
    }
    assert_eq!(core.mode(), VehicleMode::Remote);
    // Silent for longer than the lease (2 s): any ground may take it.
    run(&mut core, 1400, 3500);
    assert_eq!(core.lease_holder(ms(3500)), None);
    send(&mut core, 3500, GROUND, CommandMode::Fly);
    assert_eq!(core.lease_holder(ms(3500)), Some(GROUND));
    assert_accounted(&core);
    // Every state reports the holder.
    let states = run(&mut core, 3501, 3510);
    assert!(states.iter().all(|s| s.lease_ground_id == GROUND));
}

/// Commands beyond the envelope are clamped and counted; leaving the
/// geofence starts a failsafe landing that the ground's commands cannot
/// cancel.
#[test]
fn the_envelope_clamps_commands_and_a_fence_exit_lands_the_vehicle() {
    let mut config = airborne(2.0);
    config.ground_plane = true;
    config.envelope.max_torque_body_nm = Some([0.01, 0.01, 0.01]);
    config.envelope.geofence.radius_m = 3.0;
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    core.tick(ms(0));
    let mut huge = cmd(1, ms(0), 1e6);
    huge.torque_body_nm = [1.0, -1.0, 0.005];
    core.on_command(ms(0), &huge);
    core.tick(ms(1));
    assert_eq!(core.stats().cmd_clamped, 1);
    let wrench = core.applied_wrench();
    assert_eq!(wrench.thrust_n, 4.0 * MASS * 9.81, "4 m g");
    assert_eq!(wrench.torque_body_nm, Vector3::new(0.01, -0.01, 0.005));
    // Fly out of the 3 m fence: tilt forward with commands that keep coming.
    let mut seq = 1;
    let mut exit_at = None;
    for t in 2..=60_000 {
        if t % 4 == 0 {
            seq += 1;
            let mut c = cmd(seq, ms(t + 10), 1.05 * hover());
            // A small pitch torque for the first 0.3 s, then level thrust: drifts in +x.
            c.torque_body_nm = if t < 300 { [0.0, 2e-4, 0.0] } else { [0.0; 3] };
            core.on_command(ms(t), &c);
        }
        core.tick(ms(t));
        if exit_at.is_none() && core.stats().envelope_exits > 0 {
            exit_at = Some(t);
        }
    }
    let exit_at = exit_at.expect("left the 3 m fence");
    assert_eq!(core.stats().envelope_exits, 1);
    // Commands kept arriving, yet it landed and disarmed: no hand-back.
    assert_eq!(core.mode(), VehicleMode::Disarmed, "exit at {exit_at} ms");
    assert_eq!(core.stats().touchdowns, 1);
    assert_eq!(core.truth().unwrap().position_m.z, 0.0);
}

/// Tilting past the envelope's limit starts the failsafe landing too:
/// level again, down, disarmed, whatever the ground keeps commanding; a
/// tilt inside the limit changes nothing.
#[test]
fn tilting_past_the_envelope_limit_lands_the_vehicle() {
    let mut config = airborne(5.0);
    config.ground_plane = true;
    config.envelope.max_tilt_rad = Some(0.3);
    let mut core = VehicleCore::new_simulated(1, &config, 1).unwrap();
    core.tick(ms(0));
    let mut seq = 0;
    let mut max_tilt_in_remote: f64 = 0.0;
    let mut exit_tilt = None;
    for t in 1..=30_000 {
        if t % 4 == 0 {
            seq += 1;
            // Roll torque pulses on I_x = 4.1e-3 kg m^2: a gentle one (10 rad/s^2
            // for 0.1 s, then back: about 0.1 rad, held) from 0.5 s, a hard one
            // (10 rad/s^2 from 3 s) that passes 0.3 rad about 0.2 s later.
            let torque = match t {
                500..=600 => 4.1e-2,
                601..=700 => -4.1e-2,
                3000..=3400 => 4.1e-2,
                _ => 0.0,
            };
            let mut c = cmd(seq, ms(t + 10), hover());
            c.torque_body_nm = [torque, 0.0, 0.0];
            core.on_command(ms(t), &c);
        }
        core.tick(ms(t));
        let r = core.truth().unwrap().world_from_body;
        let tilt = r[(2, 2)].clamp(-1.0, 1.0).acos();
        if core.mode() == VehicleMode::Remote {
            max_tilt_in_remote = max_tilt_in_remote.max(tilt);
        }
        if exit_tilt.is_none() && core.stats().envelope_exits > 0 {
            exit_tilt = Some((t, tilt));
        }
    }
    let (t_exit, tilt_exit) = exit_tilt.expect("tilted past 0.3 rad");
    assert!(t_exit >= 3000, "the gentle pulse stayed inside the limit (exit at {t_exit} ms)");
    // Sensed on the 1 ms step it crossed: at most a step's rotation past the limit.
    assert!((0.3..0.33).contains(&tilt_exit), "exit at {tilt_exit} rad");
    assert!(max_tilt_in_remote < 0.33, "{max_tilt_in_remote}");
    assert_eq!(core.stats().envelope_exits, 1);
    assert_eq!(core.mode(), VehicleMode::Disarmed);
    assert_eq!(core.truth().unwrap().position_m.z, 0.0);
}

/// Tilt from level, rad.
fn tilt_rad(s: &RigidBodyState) -> f64 {
    s.world_from_body[(2, 2)].clamp(-1.0, 1.0).acos()
}

#[test]
fn a_cg_offset_turns_an_open_loop_idle_over_and_the_level_hold_keeps_it_upright() {
    // Chapter 4's vehicle (1 kg, I_x 0.006 kg m^2) with its 2 cm CG offset,
    // armed in the air and waiting 0.3 s for a first command, as through
    // 0.25 s of forward delay: gravity about the CG torques it by
    // m g r_G = 0.2 N m.
    let vehicle = |idle_hold| VehicleConfig {
        preset: Preset::F4501kg,
        params: ParamOverrides { r_g_body_m: Some([0.02, 0.02, 0.01]), ..Default::default() },
        idle_hold,
        ..airborne(2.0)
    };
    let tilt_after = |idle_hold| {
        let mut core = VehicleCore::new_simulated(1, &vehicle(idle_hold), 1).unwrap();
        run(&mut core, 0, 300);
        assert!(run(&mut core, 301, 301).iter().all(|s| s.mode == VehicleMode::Idle));
        (tilt_rad(&core.truth().unwrap()), core.info().capabilities)
    };
    let (open_loop, open_caps) = tilt_after(IdleHold::HoverWrench);
    let (held, held_caps) = tilt_after(IdleHold::HoldLevel);
    // The failure: zero torque lets it turn past 1 rad in 0.3 s.
    assert!(open_loop > 1.0, "open-loop idle tilt {open_loop} rad");
    // The hold: near its steady tilt m g |r_G x e3| / (I w^2), 0.009 rad
    // at 60 rad/s (0.015 allows the overshoot of the 0.9 damping and the
    // unequal axes).
    assert!(held < 0.015, "held idle tilt {held} rad");
    // The vehicle tells the ground which law it flies.
    assert!(held_caps.has(Capabilities::IDLE_HOLDS_LEVEL));
    assert!(!open_caps.has(Capabilities::IDLE_HOLDS_LEVEL));
}

#[test]
fn the_level_hold_is_refused_for_a_vehicle_not_armed_at_start() {
    let config = VehicleConfig { idle_hold: IdleHold::HoldLevel, ..Default::default() };
    let err = config.validate().unwrap_err().to_string();
    assert!(err.contains("idle_hold") && err.contains("armed_at_start"), "{err}");
    assert!(VehicleConfig { armed_at_start: true, ..config }.validate().is_ok());
}
