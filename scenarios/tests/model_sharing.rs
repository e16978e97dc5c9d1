//! Model mismatch and disturbances through delay (issue 18 item 3): the
//! replay predictor's residual observer estimates the force and torque its
//! model is missing from the measurements.

use std::path::Path;
use teleop_scenarios::{run_lockstep, Override, RunOptions, RunOutput, Scenario};

fn run(name: &str, sets: &[String]) -> RunOutput {
    let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    let scenario = Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(name), &overrides).unwrap();
    run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).unwrap()
}

/// Replay (with its residual observer at `rate_per_s`, 0 off), `delay_s`
/// each way with 20 ms normal jitter (none at 0).
fn through(delay_s: f64, rate_per_s: f64) -> Vec<String> {
    let mut s = vec![
        format!("ground.predictor={{kind=\"replay\",disturbance_rate_per_s={rate_per_s}}}"),
        format!("netsim.forward.delay_s={delay_s}"),
        format!("netsim.backward.delay_s={delay_s}"),
    ];
    if delay_s > 0.0 {
        for l in ["forward", "backward"] {
            s.push(format!("netsim.{l}.jitter_s=0.02"));
            s.push(format!("netsim.{l}.distribution=normal"));
        }
    }
    s
}

#[test]
fn ndob_through_delay_and_jitter_keeps_its_accuracy_only_with_the_residual_observer() {
    // ch3-ndob-I (ramp disturbance) at 0.1 s each way with 20 ms jitter.
    // With the replay's residual observer (its default 2 1/s): RMS per axis
    // within 2x the no-delay figures (measured [0.342, 0.095, 0.033]
    // against [0.344, 0.072, 0.025] m). Without it the disturbance the
    // controller cancels is missing from the prediction: about 3 m RMS.
    let base = run("ch3-ndob-I.toml", &through(0.0, 2.0));
    let base_rms = base.metrics.vehicles[0].rms_position_m;
    let shared = run("ch3-ndob-I.toml", &through(0.1, 2.0));
    assert!(shared.metrics.stable, "{}", shared.metrics.table());
    for (axis, (rms, base)) in shared.metrics.vehicles[0].rms_position_m.iter().zip(base_rms).enumerate() {
        let ratio = rms / base;
        assert!(ratio <= 2.0, "axis {axis}: {ratio} x the no-delay RMS\n{}", shared.metrics.table());
    }
    let nominal = run("ch3-ndob-I.toml", &through(0.1, 0.0));
    let worst = nominal.metrics.vehicles[0].rms_position_m.iter().copied().fold(0.0, f64::max);
    assert!(worst > 1.0, "nominal replay: {}", nominal.metrics.table());
}

#[test]
fn the_residual_observer_estimates_a_constant_disturbance_from_the_measurements() {
    // ch3-ndob-II: a constant force [0.13, 0.2, 0.26] N and torque of the
    // same components (N m) on the 4.34 kg vehicle, 0.25 s each way. With
    // the observer the prediction error RMS is 7.0 mm, without it 73 mm
    // (and the flight is off by metres). Bound: 5 times lower.
    let with = run("ch3-ndob-II.toml", &through(0.25, 2.0));
    let without = run("ch3-ndob-II.toml", &through(0.25, 0.0));
    let (w, wo) =
        (with.metrics.vehicles[0].prediction_error_rms_m, without.metrics.vehicles[0].prediction_error_rms_m);
    assert!(w * 5.0 < wo, "prediction error RMS {w} m with the observer, {wo} m without");
}

/// ch4-cg-I's replay settings through delay (issue 18): the residual
/// torque as a lever on the thrust at 10 1/s, the nominal model in the
/// replay (not the adaptive law's estimates, which follow its Lyapunov
/// function rather than the truth), and a vehicle that holds level while
/// the observer learns before the first command; the states held to a
/// constant age when `hold`.
fn ch4_through(delay_s: f64, torque_per_thrust: bool, blend_in_s: f64, hold: bool) -> Vec<String> {
    let mut s = through(delay_s, 10.0);
    s[0] = format!(
        "ground.predictor={{kind=\"replay\",disturbance_rate_per_s=10.0,torque_per_thrust={torque_per_thrust},\
         use_controller_model=false}}"
    );
    s.push("vehicle.idle_hold=\"hold_level\"".into());
    s.push(format!("ground.reference.blend_in_s={blend_in_s}"));
    s.push(format!("ground.measurement_hold.enabled={hold}"));
    s
}

#[test]
fn the_cg_lever_keeps_the_adaptive_law_flying_through_delay_and_jitter() {
    // A 2 cm CG offset on the 1 kg vehicle torques it by f x 0.02 N m, and
    // the thrust f moves a lot in the opening transient. A constant-torque
    // observer is right at the thrust it learnt at only: at 0.5 s each way
    // with 20 ms jitter and the helix eased in, the run diverges. The
    // thrust lever keeps the prediction within millimetres and the flight
    // stable from the thesis's 2 m step start through 0.25 s (with the
    // states held: without, it diverged at 2.9 s).
    let constant = run("ch4-cg-I.toml", &ch4_through(0.5, false, 3.0, false));
    assert!(!constant.metrics.stable, "{}", constant.metrics.table());
    let lever = run("ch4-cg-I.toml", &ch4_through(0.25, true, 0.0, true));
    let m = &lever.metrics;
    assert!(m.stable, "{}", m.table());
    // The prediction within 2 cm RMS, against metres when it diverges.
    assert!(m.vehicles[0].prediction_error_rms_m < 0.02, "{}", m.table());
    // And the flight tracks: under 0.75 m RMS on every axis (measured
    // [0.55, 0.32, 0.50] m).
    assert!(m.vehicles[0].rms_position_m.iter().all(|r| *r < 0.75), "{}", m.table());
}

/// One link of the jitter studies: the jitter's distribution, the
/// ordering, and Gilbert-Elliott bursty loss (p 0.01, r 0.3) or none.
type Link = (&'static str, &'static str, bool);

/// The RMS position error per axis of `out` over `base`'s.
fn rms_ratios(out: &RunOutput, base: &RunOutput) -> Vec<f64> {
    let base_rms = base.metrics.vehicles[0].rms_position_m;
    out.metrics.vehicles[0].rms_position_m.iter().zip(base_rms).map(|(rms, base)| rms / base).collect()
}

/// Flies `file` with `sets` through each of `links` and asserts what issue
/// 18 asks: stable (and settled when `settled`), RMS per axis within 2x of
/// `base`, at least 99 % of the commands that arrived on time, and the
/// bursty loss counted.
fn assert_flies_each_link(file: &str, sets: &[String], links: &[Link], base: &RunOutput, settled: bool) {
    for &(distribution, ordering, bursty) in links {
        let mut sets = sets.to_vec();
        for l in ["forward", "backward"] {
            sets.push(format!("netsim.{l}.distribution={distribution}"));
            sets.push(format!("netsim.{l}.ordering={ordering}"));
            if bursty {
                sets.push(format!("netsim.{l}.loss={{model=\"gilbert-elliott\",p=0.01,r=0.3}}"));
            }
        }
        let out = run(file, &sets);
        let (m, v) = (&out.metrics, &out.metrics.vehicles[0]);
        let name = format!("{distribution} {ordering} bursty {bursty}");
        assert!(m.stable && (m.settled || !settled), "{name}: {}", m.table());
        let r = rms_ratios(&out, base);
        assert!(r.iter().all(|r| *r <= 2.0), "{name}: {r:?} x the no-delay RMS\n{}", m.table());
        assert!(v.cmd_on_time_fraction.expect("arrived") >= 0.99, "{name}: {}", m.table());
        if bursty {
            assert!(v.drops.cmd_lost > 100, "{name}: the loss happened\n{}", m.table());
        }
    }
}

/// ch4-cg-I with the report's held-measurement settings
/// (`teleop_scenarios::report::CH4_HELD_OVERRIDES`) at `delay_s` each way,
/// the hold off when `hold` is false.
fn ch4_held_through(delay_s: f64, hold: bool) -> Vec<String> {
    use teleop_scenarios::report::{jitter_override, CH4_HELD_OVERRIDES};
    let mut s = through(delay_s, 10.0);
    s.extend(CH4_HELD_OVERRIDES.iter().map(|o| jitter_override(o, delay_s)));
    if !hold {
        s.push("ground.measurement_hold.enabled=false".into());
    }
    s
}

#[test]
fn held_measurements_fly_the_adaptive_law_through_half_a_second_as_it_flies_without_delay() {
    // ch4-cg-I (2 cm CG offset, adaptive law) at 0.5 s each way with 20 ms
    // jitter, the states held to the 0.99 quantile of their delays, the
    // eased-in helix started when the first command acts. RMS per axis
    // within issue 18's 2x of the same settings without delay (measured on
    // all eight links of normal and pareto-normal jitter, overtaking and
    // FIFO, with and without bursty loss: [0.057-0.066, 0.091-0.100,
    // 0.047-0.062] against [0.043, 0.070, 0.051] m; two of them here, as
    // each run replays a 1 s horizon in full every millisecond). Without
    // the hold the backward jitter swings the horizon by tens of
    // milliseconds from tick to tick, and the adaptive law reads the
    // prediction's jumps as motion: [0.10, 0.23, 0.15] m.
    let base = run("ch4-cg-I.toml", &ch4_held_through(0.0, true));
    let links: [Link; 2] = [("normal", "overtake", false), ("pareto-normal", "fifo", true)];
    assert_flies_each_link("ch4-cg-I.toml", &ch4_held_through(0.5, true), &links, &base, false);
    let unheld = run("ch4-cg-I.toml", &ch4_held_through(0.5, false));
    let r = rms_ratios(&unheld, &base);
    assert!(r.iter().any(|r| *r > 2.0), "without the hold: {r:?}\n{}", unheld.metrics.table());
}

/// [`through`] at 10 1/s with the report's chapter-3 trend settings
/// (`teleop_scenarios::report::CH3_TREND_DELAYED_START_OVERRIDES`), the
/// trend off when `trend` is false.
fn ch3_trend_through(delay_s: f64, trend: bool) -> Vec<String> {
    use teleop_scenarios::report::{jitter_override, CH3_TREND_DELAYED_START_OVERRIDES};
    let mut s = through(delay_s, 10.0);
    s.extend(CH3_TREND_DELAYED_START_OVERRIDES.iter().map(|o| jitter_override(o, delay_s)));
    if !trend {
        s.push("ground.predictor.disturbance_trend_s=0.0".into());
    }
    s
}

#[test]
fn the_trend_observer_flies_the_ndob_through_half_a_second_as_it_flies_without_delay() {
    // ch3-ndob-I's atan ramp at 0.5 s each way with 20 ms jitter, the
    // helix started when the first command acts. Tracking the ramp's slope:
    // RMS per axis within issue 18's 2x of the no-delay figures, on every
    // link: normal and pareto-normal jitter, overtaking and FIFO, with and
    // without Gilbert-Elliott bursty loss (measured [0.351-0.356,
    // 0.041-0.069, 0.026-0.040] against [0.344, 0.072, 0.025] m). Held over
    // the 1 s horizon instead, the estimate lags the ramp: [0.43, 0.58,
    // 0.15].
    let base = run("ch3-ndob-I.toml", &ch3_trend_through(0.0, true));
    let links: [Link; 4] = [
        ("normal", "overtake", false),
        ("normal", "fifo", true),
        ("pareto-normal", "fifo", false),
        ("pareto-normal", "overtake", true),
    ];
    assert_flies_each_link("ch3-ndob-I.toml", &ch3_trend_through(0.5, true), &links, &base, true);
    let held = run("ch3-ndob-I.toml", &ch3_trend_through(0.5, false));
    let r = rms_ratios(&held, &base);
    assert!(r.iter().any(|r| *r > 2.0), "held: {r:?}\n{}", held.metrics.table());
}
