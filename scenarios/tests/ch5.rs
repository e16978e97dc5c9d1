//! Chapter 5 through the lockstep runtime (issue 5): the thesis's claims,
//! the long-delay refusal, predictor comparisons and determinism.

use std::path::{Path, PathBuf};
use teleop_scenarios::{run_lockstep, Override, RunOptions, RunOutput, Scenario};

fn file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(name)
}

fn load(name: &str, sets: &[&str]) -> Scenario {
    let overrides: Vec<Override> = sets.iter().map(|s| s.parse().unwrap()).collect();
    Scenario::load(&file(name), &overrides).unwrap()
}

fn run(scenario: &Scenario, trace: bool) -> RunOutput {
    run_lockstep(scenario, RunOptions { trace, ..RunOptions::default() }, &mut |_| {}).unwrap()
}

/// Largest settling time over the axes; `None` if an axis never settles.
fn worst_settling_s(output: &RunOutput) -> Option<f64> {
    let s = output.metrics.vehicles[0].settling_time_s;
    Some(s[0]?.max(s[1]?).max(s[2]?))
}

#[test]
fn ch5_regulation_meets_the_thesis_claims() {
    let scenario = load("ch5-regulation.toml", &[]);
    let output = run(&scenario, true);
    let m = &output.metrics;
    let v = &m.vehicles[0];
    assert!(m.stable, "{}", m.table());
    // "converges within 10 s": every axis enters and stays in the 0.02 m band.
    for axis in 0..3 {
        let t = v.settling_time_s[axis].expect("every axis settles");
        assert!(t < 10.0, "axis {axis} settles at {t} s");
    }
    let trace = output.trace.unwrap();
    // "rise time within 5 s": each axis first covers 90 % of its way to the
    // target (2 m from 0) before 5 s.
    for (axis, column) in [(0, 0usize), (1, 1), (2, 2)] {
        let rise = trace.rows.iter().find(|r| r.true_position_m[column] >= 1.8).map(|r| r.t_s);
        let rise = rise.unwrap_or_else(|| panic!("axis {axis} never rises"));
        assert!(rise < 5.0, "axis {axis} rise time {rise} s");
    }
    // "error in prediction goes to zero in less than 10 s": below 1e-3 m
    // from 10 s on (a millimetre: the predictor's model is exact here, so
    // the residual is integration error, far below it).
    let late_errors: Vec<f64> =
        trace.rows.iter().filter(|r| r.t_s >= 10.0).filter_map(|r| r.prediction_error_m).collect();
    assert!(late_errors.len() > 400);
    let worst = late_errors.iter().copied().fold(0.0, f64::max);
    assert!(worst < 1e-3, "prediction error after 10 s reaches {worst} m");
    // "peak overshoot within 20 %": measured and reported, not asserted;
    // with the pi/4 initial attitude x overshoots by far more (SPEC 7). We
    // only pin that the figure is measured and finite.
    println!("ch5-regulation overshoot per axis: {:?} (thesis claims < 0.2)", v.overshoot);
    assert!(v.overshoot.iter().all(|o| o.is_finite() && *o >= 0.0));
}

#[test]
fn ch5_long_delay_is_refused_diverges_forced_and_converges_with_auto_gains() {
    let scenario = load("ch5-long-delay.toml", &[]);
    let refused = run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).unwrap_err();
    assert!(refused.to_string().contains("exact delay bound"), "{refused}");

    let forced = run(&load("ch5-long-delay.toml", &["ground.require_certified_gains=false"]), false);
    assert!(!forced.metrics.stable, "table 5.1 gains at 1 s each way should diverge");

    let auto = run(&load("ch5-long-delay.toml", &["ground.predictor.gains=auto"]), false);
    assert!(auto.metrics.stable, "{}", auto.metrics.table());
    let auto_settling = worst_settling_s(&auto).expect("auto gains settle within the horizon");

    let replay = run(&load("ch5-long-delay.toml", &["ground.predictor.kind=replay"]), false);
    assert!(replay.metrics.stable, "{}", replay.metrics.table());
    let replay_settling = worst_settling_s(&replay).expect("replay settles within the horizon");
    assert!(
        replay_settling < auto_settling,
        "replay settles at {replay_settling} s, chapter 5 with auto gains at {auto_settling} s"
    );
}

#[test]
fn without_a_predictor_the_same_delay_destabilises_the_loop() {
    // 0.1 s each way: the chapter-5 predictor keeps it stable (previous
    // test), the delayed state as is does not.
    let with = run(&load("ch5-regulation.toml", &[]), false);
    let without = run(&load("ch5-regulation.toml", &["ground.predictor.kind=none"]), false);
    assert!(with.metrics.stable);
    assert!(!without.metrics.stable, "{}", without.metrics.table());
}

#[test]
fn same_file_and_seed_give_identical_json_and_csv() {
    // Jitter and loss on, so the seeded streams matter.
    let sets = [
        "netsim.forward.jitter_s=0.01",
        "netsim.backward.loss.model=bernoulli",
        "netsim.backward.loss.p=0.05",
    ];
    let scenario = load("ch5-regulation.toml", &sets);
    let a = run(&scenario, true);
    let b = run(&scenario, true);
    let json = |o: &RunOutput| serde_json::to_string(&o.metrics).unwrap();
    assert_eq!(json(&a), json(&b));
    assert_eq!(a.trace.as_ref().unwrap().to_csv(), b.trace.as_ref().unwrap().to_csv());
    // And the seed is what makes them equal: another seed differs.
    let mut other = scenario.clone();
    other.seed += 1;
    assert_ne!(json(&a), json(&run(&other, false)));
}

/// Records what an observer is given.
#[derive(Default)]
struct Collect {
    rate_hz: f64,
    rows: Vec<teleop_scenarios::trace::TraceRow>,
    link_stats: Vec<(f64, Option<u32>, u64)>,
}

impl teleop_scenarios::RunObserver for Collect {
    fn rows_per_s(&self) -> f64 {
        self.rate_hz
    }
    fn on_row(&mut self, row: &teleop_scenarios::trace::TraceRow) {
        self.rows.push(row.clone());
    }
    fn on_link_stats(
        &mut self,
        t_s: f64,
        vehicle: Option<u32>,
        forward: &teleop_protocol::LinkStats,
        _backward: &teleop_protocol::LinkStats,
    ) {
        self.link_stats.push((t_s, vehicle, forward.packets_in));
    }
}

#[test]
fn an_observer_sees_the_trace_rows_at_its_rate_and_changes_nothing() {
    let scenario = load("ch5-regulation.toml", &["duration_s=3", "netsim.forward.jitter_s=0.01"]);
    let plain = run(&scenario, true);
    // At the trace rate (100 Hz) it gets exactly the trace's rows.
    let mut same_rate = Collect { rate_hz: scenario.metrics.trace_rate_hz, ..Collect::default() };
    let observed = teleop_scenarios::run_lockstep_observed(
        &scenario,
        RunOptions { trace: true, ..RunOptions::default() },
        &mut |_| {},
        Some(&mut same_rate),
    )
    .unwrap();
    let json = |o: &RunOutput| serde_json::to_string(&o.metrics).unwrap();
    assert_eq!(json(&plain), json(&observed), "observing must not change the run");
    assert_eq!(plain.trace.as_ref().unwrap().rows, same_rate.rows);
    // At 10 Hz: every tenth row of the 100 Hz trace, t = 0, 0.1, ... 3.0.
    let mut decimated = Collect { rate_hz: 10.0, ..Collect::default() };
    teleop_scenarios::run_lockstep_observed(
        &scenario,
        RunOptions::default(),
        &mut |_| {},
        Some(&mut decimated),
    )
    .unwrap();
    let every_tenth: Vec<_> = plain.trace.as_ref().unwrap().rows.iter().step_by(10).cloned().collect();
    assert_eq!(decimated.rows, every_tenth);
    assert_eq!(decimated.rows.len(), 31);
    // Link statistics once a second (t = 0, 1, 2, 3), for vehicle 1, growing.
    let times: Vec<f64> = decimated.link_stats.iter().map(|s| s.0).collect();
    assert_eq!(times, [0.0, 1.0, 2.0, 3.0]);
    assert!(decimated.link_stats.iter().all(|s| s.1 == Some(1)));
    assert!(decimated.link_stats.windows(2).all(|w| w[1].2 > w[0].2));
}

/// ch5-regulation at `delay_s` each way with `sets`, certification off
/// unless `certified`.
fn at_delay(delay_s: f64, sets: &[&str]) -> Scenario {
    let mut all =
        vec![format!("netsim.forward.delay_s={delay_s}"), format!("netsim.backward.delay_s={delay_s}")];
    all.extend(sets.iter().map(|s| s.to_string()));
    let all: Vec<&str> = all.iter().map(String::as_str).collect();
    load("ch5-regulation.toml", &all)
}

/// (5.6) and the backstepping exactly as the thesis writes them: the
/// small-angle model (1.3) in both, no thrust alignment, the predictor
/// started from the measurement itself.
const THESIS_GROUND: [&str; 4] = [
    "ground.predictor.model=thesis",
    "ground.predictor.propagate_start=false",
    "ground.controller.model=thesis",
    "ground.controller.align_thrust=false",
];

#[test]
fn inside_its_certificate_the_chapter_5_loop_settles_at_0_15_and_0_18_s_each_way() {
    // Issue 18: table 5.1's gains are certified to tau < pi/8 = 0.39 s.
    // With the defaults (the rigid-body model in the predictor and the
    // controller) the pi/4 start settles at both delays: every axis enters
    // and stays in the 0.02 m band inside the 15 s horizon (measured: after
    // 4.1 / 4.0 / 3.1 s at 0.15 s and 11.1 / 4.0 / 3.3 s at 0.18 s; the
    // reference on the thesis's model took 24.6 s on x at 0.18 s).
    for delay_s in [0.15, 0.18] {
        let scenario = at_delay(delay_s, &[]);
        let out = run(&scenario, false);
        let m = &out.metrics;
        assert!(m.settled, "{delay_s} s: {}", m.table());
        let worst = worst_settling_s(&out).unwrap_or_else(|| panic!("{delay_s} s: an axis never settles"));
        assert!(worst < 15.0, "{delay_s} s: settles at {worst} s\n{}", m.table());
    }
}

#[test]
fn on_the_thesis_s_own_model_its_equations_settle_at_0_15_and_0_18_s_each_way() {
    // The reference reproduction of issue 18: the thesis's equations on the
    // thesis's plant (1.3) converge at 0.15 s (0.02 m band after 4.1 / 2.9 /
    // 2.7 s in the reference) and 0.18 s (after 24.6 / 7.1 / 12.4 s). Here
    // (horizon 30 s, tilt limit 1 rad where the reference had none):
    // about 4.1 / 4.1 / 2.7 s and 16.9 / 5.1 / 13.1 s. Bound: every axis
    // inside the band before 25 s, the reference's slowest.
    for delay_s in [0.15, 0.18] {
        let mut sets =
            vec!["vehicle.rotation=thesis_euler", "duration_s=30", "ground.require_certified_gains=false"];
        sets.extend(THESIS_GROUND);
        let out = run(&at_delay(delay_s, &sets), false);
        let worst = worst_settling_s(&out).unwrap_or_else(|| panic!("{delay_s} s: {}", out.metrics.table()));
        assert!(worst < 25.0, "{delay_s} s: settles at {worst} s\n{}", out.metrics.table());
    }
}

#[test]
fn the_thesis_s_model_against_a_rigid_body_is_refused_where_it_diverges() {
    // On the full rigid body the thesis's equations diverge at 0.15 s each
    // way (k tau = 1.2, inside pi/2): the small-angle model's error drives
    // the prediction error. The certificate for `model = "thesis"` stops
    // at k tau = 1 (0.125 s each way): 0.12 s is accepted and settles,
    // 0.15 s is refused with the reason, and forced it diverges.
    let accepted = run(&at_delay(0.12, &THESIS_GROUND), false);
    assert!(accepted.metrics.settled, "{}", accepted.metrics.table());

    let refused =
        run_lockstep(&at_delay(0.15, &THESIS_GROUND), RunOptions::default(), &mut |_| {}).unwrap_err();
    let reason = refused.to_string();
    assert!(reason.contains("model = \"thesis\"") && reason.contains("k tau < 1"), "{reason}");

    let mut forced_sets = THESIS_GROUND.to_vec();
    forced_sets.push("ground.require_certified_gains=false");
    let forced = run(&at_delay(0.15, &forced_sets), false);
    assert!(!forced.metrics.stable, "{}", forced.metrics.table());

    // The thesis's (1.3) prediction against torques computed for the rigid
    // body drifts even at the thesis's own 0.1 s: refused, and forced it
    // diverges.
    let mixed = ["ground.predictor.model=thesis"];
    let refused = run_lockstep(&at_delay(0.1, &mixed), RunOptions::default(), &mut |_| {}).unwrap_err();
    assert!(refused.to_string().contains("certified only with controller"), "{refused}");
    let forced = run(
        &at_delay(0.1, &["ground.predictor.model=thesis", "ground.require_certified_gains=false"]),
        false,
    );
    assert!(!forced.metrics.stable, "{}", forced.metrics.table());
}

#[test]
fn replay_and_backstepping_settle_from_the_pi_4_start_at_every_delay_to_1_5_s() {
    // Issue 18 item 2: with an exact prediction the loop must behave as the
    // undelayed one. It did not from 0.25 s each way (the thesis's torque
    // law on the rigid body, and the full thrust along a 45-degree tilted
    // axis, failed the large-angle transient). Every 0.25 s step to 1.5 s:
    // settled (final error in the 0.05 m band). And the large-angle guard
    // is what makes it: without both parts 0.25 s diverges.
    for step in 0..=6 {
        let delay_s = 0.25 * step as f64;
        let out = run(&at_delay(delay_s, &["ground.predictor.kind=replay"]), false);
        assert!(out.metrics.settled, "{delay_s} s: {}", out.metrics.table());
    }
    let old = run(
        &at_delay(
            0.25,
            &[
                "ground.predictor.kind=replay",
                "ground.controller.model=thesis",
                "ground.controller.align_thrust=false",
            ],
        ),
        false,
    );
    assert!(!old.metrics.stable, "{}", old.metrics.table());
}
