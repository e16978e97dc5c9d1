//! The chapter-3 flight plan end to end through the MAVLink path:
//! ground -> netsim -> motor loop -> Pixhawk backend -> PX4 emulator ->
//! plant, in lockstep on the in-memory link (`scenarios/ch3-flight-pixhawk.toml`).

use std::path::Path;
use teleop_scenarios::{run_lockstep, Override, RunOptions, Scenario, VehicleMetrics};

fn fly(sets: &[&str]) -> VehicleMetrics {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ch3-flight-pixhawk.toml");
    let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    let scenario = Scenario::load(&path, &overrides).unwrap();
    let out = run_lockstep(
        &scenario,
        RunOptions { plant: teleop_pixhawk::lockstep_plant, ..RunOptions::default() },
        &mut |_| {},
    )
    .unwrap();
    assert!(out.metrics.stable, "{sets:?}: diverged or failed safe: {:?}", out.metrics);
    assert!((out.metrics.duration_s - 110.0).abs() < 1e-6);
    out.metrics.vehicles[0].clone()
}

#[test]
fn ch3_flight_plan_through_the_px4_emulator_tracks_like_the_simulated_plant() {
    let emu = fly(&[]);
    // The same flight with the motor loop driving the simulated plant directly.
    let sim = fly(&["vehicle.plant=sim"]);
    println!("px4-emu: RMS {:?} m, max {:.3} m", emu.rms_position_m, emu.max_position_error_m);
    println!("sim:     RMS {:?} m, max {:.3} m", sim.rms_position_m, sim.max_position_error_m);
    assert_eq!(emu.failsafe_events, 0);
    // Table 3.3's soft gains (K_v = 0.09) leave the simulated plant itself
    // about 0.2 m RMS behind in y and 0.15 m in z; the thesis reports no
    // figure for this flight. The MAVLink path may add only what it brings:
    // the ~1.3 s entry sequence (heartbeat, 1.2 s of setpoints, offboard,
    // arm) spent on the ground while the reference climbs at 0.5 m/s
    // (0.65 m behind, recovered within a few seconds), f32 wire values and
    // the normalisation. Bound: 0.1 m more RMS per axis, 0.3 m more peak.
    for axis in 0..3 {
        assert!(
            emu.rms_position_m[axis] <= sim.rms_position_m[axis] + 0.1,
            "axis {axis}: px4-emu {} m vs sim {} m",
            emu.rms_position_m[axis],
            sim.rms_position_m[axis]
        );
    }
    assert!(emu.max_position_error_m <= sim.max_position_error_m + 0.3);
    // And absolutely: the circle of radius 2 m is flown within 0.3 m RMS per axis.
    assert!(emu.rms_position_m.iter().all(|r| *r < 0.3), "{:?}", emu.rms_position_m);
    // The commands reached the autopilot and none were late beyond the start.
    assert!(emu.packets.cmd_applied > 27_000);
}

#[test]
fn ch3_flight_plan_on_the_attitude_target_path_tracks_too() {
    // PX4 v1.14+: thrust and body rates; the emulator's rate loop (gain
    // 1/h = 20 1/s, matched to the backend's horizon h = 0.05 s) closes the
    // inner loop, so the commanded torque is reproduced from a fresh rate
    // measurement; the result should match the actuator-controls path.
    let att = fly(&["vehicle.pixhawk.command_path=attitude-target"]);
    let act = fly(&[]);
    println!("attitude-target: RMS {:?} m, max {:.3} m", att.rms_position_m, att.max_position_error_m);
    for axis in 0..3 {
        // 0.05 m: the two paths differ only in how the torque is carried.
        assert!((att.rms_position_m[axis] - act.rms_position_m[axis]).abs() < 0.05, "axis {axis}");
    }
    assert_eq!(att.failsafe_events, 0);
}

/// The lockstep runtime builds without MAVLink, so its default plant factory
/// has only the simulated plant: a `px4-emu` scenario run without this
/// crate's factory is refused, saying where the plant is, not run on the
/// simulated plant in its place.
#[test]
fn the_default_plant_factory_refuses_px4_emu_and_names_the_pixhawk_crate() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ch3-flight-pixhawk.toml");
    let scenario = Scenario::load(&path, &[]).unwrap();
    let error = run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).unwrap_err().to_string();
    assert!(error.contains("plant") && error.contains("teleop_pixhawk::lockstep_plant"), "{error}");
}
