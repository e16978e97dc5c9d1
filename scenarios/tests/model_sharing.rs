//! Predictors that share the controller's model (issue 18 item 3): the
//! replay predictor takes the chapter-3 disturbance observer's estimates
//! (and chapter 4's mass, inertia and CG), low-passed.

use std::path::Path;
use teleop_scenarios::{run_lockstep, Override, RunOptions, RunOutput, Scenario};

fn run(name: &str, sets: &[String]) -> RunOutput {
    let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    let scenario = Scenario::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join(name), &overrides).unwrap();
    run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).unwrap()
}

/// Replay, `delay_s` each way with 20 ms normal jitter (none at 0).
fn through(delay_s: f64, use_controller_model: bool) -> Vec<String> {
    let mut s = vec![
        format!("ground.predictor={{kind=\"replay\",use_controller_model={use_controller_model}}}"),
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
fn ndob_through_delay_and_jitter_keeps_its_accuracy_only_with_its_own_disturbance_estimate() {
    // ch3-ndob-I (ramp disturbance) at 0.1 s each way with 20 ms jitter.
    // With the observer's estimate in the replay: RMS per axis within 2x the
    // no-delay figures (measured [0.338, 0.069, 0.034] against [0.344,
    // 0.072, 0.025] m). With the nominal replay the disturbance the
    // controller cancels is missing from the prediction: about 3 m RMS.
    let base = run("ch3-ndob-I.toml", &through(0.0, true));
    let base_rms = base.metrics.vehicles[0].rms_position_m;
    let shared = run("ch3-ndob-I.toml", &through(0.1, true));
    assert!(shared.metrics.stable, "{}", shared.metrics.table());
    for axis in 0..3 {
        let ratio = shared.metrics.vehicles[0].rms_position_m[axis] / base_rms[axis];
        assert!(ratio <= 2.0, "axis {axis}: {ratio} x the no-delay RMS\n{}", shared.metrics.table());
    }
    let nominal = run("ch3-ndob-I.toml", &through(0.1, false));
    let worst = nominal.metrics.vehicles[0].rms_position_m.iter().copied().fold(0.0, f64::max);
    assert!(worst > 1.0, "nominal replay: {}", nominal.metrics.table());
}
