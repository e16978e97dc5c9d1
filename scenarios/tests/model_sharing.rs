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
/// the observer learns before the first command.
fn ch4_through(delay_s: f64, torque_per_thrust: bool, blend_in_s: f64) -> Vec<String> {
    let mut s = through(delay_s, 10.0);
    s[0] = format!(
        "ground.predictor={{kind=\"replay\",disturbance_rate_per_s=10.0,torque_per_thrust={torque_per_thrust},\
         use_controller_model=false}}"
    );
    s.push("vehicle.idle_hold=\"hold_level\"".into());
    s.push(format!("ground.reference.blend_in_s={blend_in_s}"));
    s
}

#[test]
fn the_cg_lever_keeps_the_adaptive_law_flying_through_delay_and_jitter() {
    // A 2 cm CG offset on the 1 kg vehicle torques it by f x 0.02 N m, and
    // the thrust f moves a lot in the opening transient. A constant-torque
    // observer is right at the thrust it learnt at only: at 0.5 s each way
    // with 20 ms jitter and the helix eased in, the run diverges (stopped
    // at 2.5 s). The thrust lever keeps the prediction within millimetres
    // and the flight stable, through 0.5 s with the eased-in helix and
    // through 0.25 s with the thesis's 2 m step start.
    let constant = run("ch4-cg-I.toml", &ch4_through(0.5, false, 3.0));
    assert!(!constant.metrics.stable, "{}", constant.metrics.table());
    for (delay_s, blend_in_s) in [(0.25, 0.0), (0.5, 3.0)] {
        let lever = run("ch4-cg-I.toml", &ch4_through(delay_s, true, blend_in_s));
        let m = &lever.metrics;
        println!("{delay_s} s, blend {blend_in_s} s:\n{}", m.table());
        assert!(m.stable, "{delay_s} s, blend {blend_in_s} s: {}", m.table());
        // The prediction within 2 cm RMS (measured 7.5 mm at 0.25 s),
        // against metres when it diverges.
        assert!(m.vehicles[0].prediction_error_rms_m < 0.02, "{}", m.table());
        // And the flight tracks: under 0.75 m RMS on every axis (measured
        // at most 0.51 m).
        assert!(m.vehicles[0].rms_position_m.iter().all(|r| *r < 0.75), "{}", m.table());
    }
}

/// [`through`] at 10 1/s with the report's chapter-3 trend settings
/// (`teleop_scenarios::report::CH3_TREND_DELAYED_START_OVERRIDES`), the
/// trend off when `trend` is false.
fn ch3_trend_through(delay_s: f64, trend: bool) -> Vec<String> {
    use teleop_scenarios::report::{CH3_TREND_DELAYED_START_OVERRIDES, DELAY_PLACEHOLDER};
    let mut s = through(delay_s, 10.0);
    s.extend(
        CH3_TREND_DELAYED_START_OVERRIDES.iter().map(|o| o.replace(DELAY_PLACEHOLDER, &delay_s.to_string())),
    );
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
    let base_rms = base.metrics.vehicles[0].rms_position_m;
    let ratios = |out: &RunOutput| -> Vec<f64> {
        out.metrics.vehicles[0].rms_position_m.iter().zip(base_rms).map(|(rms, base)| rms / base).collect()
    };
    let links: [(&str, &str, bool); 4] = [
        ("normal", "overtake", false),
        ("normal", "fifo", true),
        ("pareto-normal", "fifo", false),
        ("pareto-normal", "overtake", true),
    ];
    for (distribution, ordering, bursty) in links {
        let mut sets = ch3_trend_through(0.5, true);
        for l in ["forward", "backward"] {
            sets.push(format!("netsim.{l}.distribution={distribution}"));
            sets.push(format!("netsim.{l}.ordering={ordering}"));
            if bursty {
                sets.push(format!("netsim.{l}.loss={{model=\"gilbert-elliott\",p=0.01,r=0.3}}"));
            }
        }
        let out = run("ch3-ndob-I.toml", &sets);
        let (m, v) = (&out.metrics, &out.metrics.vehicles[0]);
        let name = format!("{distribution} {ordering} bursty {bursty}");
        assert!(m.stable && m.settled, "{name}: {}", m.table());
        let r = ratios(&out);
        assert!(r.iter().all(|r| *r <= 2.0), "{name}: {r:?} x the no-delay RMS\n{}", m.table());
        assert!(v.cmd_on_time_fraction.expect("arrived") >= 0.99, "{name}: {}", m.table());
        if bursty {
            assert!(v.drops.cmd_lost > 100, "{name}: the loss happened\n{}", m.table());
        }
    }
    let held = run("ch3-ndob-I.toml", &ch3_trend_through(0.5, false));
    let r = ratios(&held);
    assert!(r.iter().any(|r| *r > 2.0), "held: {r:?}\n{}", held.metrics.table());
}
