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
    run_lockstep(scenario, RunOptions { trace }, &mut |_| {}).unwrap()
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
        RunOptions { trace: true },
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
