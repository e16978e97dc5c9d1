//! The thesis's qualitative claims (SPEC section 7, chapters 3, 4, 6, 7),
//! each a test, run from the shipped scenario files through the lockstep
//! runtime with the baselines of `teleop_scenarios::report::experiments`.
//! Absolute figures are checked against the thesis where it gives enough
//! detail, each within a stated factor.

use std::path::Path;
use teleop_scenarios::report::{attitude_score, AttitudeScore, CH7_EXPONENTIAL};
use teleop_scenarios::{run_lockstep, Override, RunOptions, Scenario, VehicleMetrics};

fn load(file: &str, overrides: &[&str]) -> Scenario {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
    let ovs: Vec<Override> = overrides.iter().map(|o| o.parse().unwrap()).collect();
    Scenario::load(&path, &ovs).unwrap_or_else(|e| panic!("{e}"))
}

/// Runs and returns vehicle 1's metrics, asserting the run stayed stable.
fn run(file: &str, overrides: &[&str]) -> VehicleMetrics {
    let out = run_lockstep(&load(file, overrides), RunOptions::default(), &mut |_| {}).unwrap();
    assert!(out.metrics.stable, "{file} {overrides:?} unstable");
    out.metrics.vehicles[0].clone()
}

/// Runs with a trace and scores the attitude; also whether it stayed stable.
fn run_attitude(file: &str, overrides: &[&str]) -> (bool, AttitudeScore) {
    let out = run_lockstep(
        &load(file, overrides),
        RunOptions { trace: true, ..RunOptions::default() },
        &mut |_| {},
    )
    .unwrap();
    (out.metrics.stable, attitude_score(out.trace.as_ref().unwrap()))
}

/// Asserts `ours / thesis` within `[1/factor, factor]` per axis.
fn within_factor(label: &str, ours: [f64; 3], thesis: [f64; 3], factor: f64, axes: &[usize]) {
    for &i in axes {
        let ratio = ours[i] / thesis[i];
        assert!(ratio < factor && ratio > 1.0 / factor, "{label} axis {i}: ours {ours:?}, thesis {thesis:?}");
    }
}

#[test]
fn ch3_observer_lowers_rms_on_every_axis_in_both_scenarios() {
    // Table 3.2. SPEC 7: an independent reproduction at 60 s lands within
    // 10 % of scenario I; ours (x, y, z): I with [0.344, 0.072, 0.0247],
    // without [0.406, 0.217, 0.104]; II with [0.344, 0.070, 0.0239], without
    // [0.367, 0.153, 0.0708]. The worst is II's without-y, 15 % low
    // (integrator and filter details differ from Simulink): factor 1.25.
    let cases = [
        ("ch3-ndob-I.toml", [0.3363, 0.0771, 0.0253], [0.4069, 0.2450, 0.1039]),
        ("ch3-ndob-II.toml", [0.3358, 0.0749, 0.0245], [0.3634, 0.1809, 0.0716]),
    ];
    for (file, thesis_with, thesis_without) in cases {
        let with = run(file, &[]).rms_position_m;
        let without = run(file, &["ground.controller.observer_enabled=false"]).rms_position_m;
        println!("{file}: with {with:?} without {without:?}");
        for i in 0..3 {
            assert!(with[i] < without[i], "{file} axis {i}: {with:?} vs {without:?}");
        }
        within_factor(file, with, thesis_with, 1.25, &[0, 1, 2]);
        within_factor(file, without, thesis_without, 1.25, &[0, 1, 2]);
    }
}

#[test]
fn ch4_cg_compensation_lowers_horizontal_rms_in_both_scenarios() {
    // Section 4.4. Ours: I with [0.445, 0.121, 0.039], without [0.478,
    // 0.263, 0.087]; II with [0.559, 0.229, 0.046], without [0.672, 0.494,
    // 0.142]. The y figures are checked within 15 % where the thesis's
    // projection bounds are known (I; II without compensation, where the
    // bounds play no part); x is dominated by the 2 m initial error of the
    // helix start (1.7x the thesis: its horizon is not stated), z by the
    // unstated v_o' choice: neither is asserted. II with compensation uses
    // our doubled bounds (the thesis states none), so its y is not either.
    let cases = [("ch4-cg-I.toml", Some(0.1157), 0.2652), ("ch4-cg-II.toml", None, 0.5049)];
    for (file, thesis_with_y, thesis_without_y) in cases {
        let with = run(file, &[]).rms_position_m;
        let without = run(file, &["ground.controller.cg_compensation_enabled=false"]).rms_position_m;
        println!("{file}: with {with:?} without {without:?}");
        for i in 0..2 {
            assert!(with[i] < without[i], "{file} axis {i}: {with:?} vs {without:?}");
        }
        if let Some(y) = thesis_with_y {
            within_factor(file, with, [f64::NAN, y, f64::NAN], 1.15, &[1]);
        }
        within_factor(file, without, [f64::NAN, thesis_without_y, f64::NAN], 1.15, &[1]);
    }
}

#[test]
fn ch6_predictor_feedback_stabilises_at_every_delay_and_under_mismatch() {
    // Section 6.7: "stabilises to (I, 0) within 5 s". Psi = tr(I - R)/2
    // must stay below 1e-4 (0.8 deg) from before 5 s to the end of the 8 s
    // run, and end below 1e-8 (the closed loop is exponentially stable).
    let runs: Vec<(String, Vec<String>)> = ["0.05", "0.1", "0.2", "0.3"]
        .iter()
        .map(|d| ("ch6-attitude.toml".to_string(), vec![format!("netsim.forward.delay_s={d}")]))
        .chain(std::iter::once(("ch6-attitude-mismatch.toml".to_string(), vec![])))
        .collect();
    for (file, overrides) in &runs {
        let ovs: Vec<&str> = overrides.iter().map(String::as_str).collect();
        let (stable, score) = run_attitude(file, &ovs);
        println!("{file} {ovs:?}: {score:?}");
        assert!(stable, "{file} {ovs:?}");
        let settle = score.settle_s.unwrap_or(f64::INFINITY);
        assert!(settle < 5.0, "{file} {ovs:?}: {score:?}");
        assert!(score.final_psi < 1e-8, "{file} {ovs:?}: {score:?}");
    }
}

#[test]
fn ch6_the_same_law_without_prediction_fails_at_a_tenth_of_a_second() {
    let (stable, score) = run_attitude("ch6-attitude.toml", &["ground.predictor.kind=none"]);
    println!("ch6 without predictor: stable {stable}, {score:?}");
    // Fails: it never settles within the 8 s run (it blows up about 1.5 s in).
    assert!(score.settle_s.is_none(), "{score:?}");
    assert!(!stable || score.final_psi > 1e-2, "{score:?}");
    // With no delay the same law stabilises: the failure is the delay's.
    let (stable, score) =
        run_attitude("ch6-attitude.toml", &["ground.predictor.kind=none", "netsim.forward.delay_s=0"]);
    assert!(stable && score.settle_s.is_some_and(|t| t < 5.0), "{score:?}");
}

#[test]
fn ch7_finite_time_settles_sooner_and_has_lower_rms_under_disturbance() {
    // Table 7.2: finite-time within 0.02 m after ~5 s, the exponential law
    // ~25 s. Ours [3.4, 3.3, 1.7] s vs [10.3, 8.9, 5.1] s: asserted sooner on
    // every axis, and the finite-time law within 6 s (factor 1.2 of 5 s).
    let ft = run("ch7-ft.toml", &[]);
    let ex = run("ch7-ft.toml", &[CH7_EXPONENTIAL]);
    println!("ch7-ft settling {:?} vs {:?}", ft.settling_time_s, ex.settling_time_s);
    for i in 0..3 {
        let (Some(a), Some(b)) = (ft.settling_time_s[i], ex.settling_time_s[i]) else {
            panic!("axis {i} never settles: {:?} {:?}", ft.settling_time_s, ex.settling_time_s)
        };
        assert!(a < b && a < 6.0, "axis {i}: {a} vs {b}");
    }
    // Table 7.3 under the ramp: [0.3621, 0.1880, 0.0849] vs [2.9028, 2.8644,
    // 0.6898] m, a ratio of 4.5..15. Ours [0.247, 0.092, 0.064] vs [1.11,
    // 1.04, 0.49] (4.5..11): the finite-time law within a factor 2.2 of the
    // thesis on every axis (y is 2.05x lower), and the ratio above 3.
    let ft = run("ch7-dist.toml", &[]).rms_position_m;
    let ex = run("ch7-dist.toml", &[CH7_EXPONENTIAL]).rms_position_m;
    println!("ch7-dist rms {ft:?} vs {ex:?}");
    for i in 0..3 {
        assert!(3.0 * ft[i] < ex[i], "axis {i}: {ft:?} vs {ex:?}");
    }
    within_factor("ch7-dist", ft, [0.3621, 0.1880, 0.0849], 2.2, &[0, 1, 2]);
}
