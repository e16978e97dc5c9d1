//! Small closed-loop runs of the station against the exact nominal plant with
//! fixed delays (ch5-regulation, SPEC section 7: table 5.1, start angles
//! pi/4, target x = y = z = 2, psi_d = pi/4, thesis-ch5 parameters).

mod ch5_support;

use ch5_support::{ch5_start, run_loop, Run};
use nalgebra::Vector3;
use teleop_ground::predictors::PredictorConfig;
use teleop_ground::reference::{HoverReference, ReferenceConfig};
use teleop_ground::station::GroundConfig;
use teleop_model::frames::{euler_zyx_from_world_from_body, wrap_angle_rad};

const TARGET: [f64; 3] = [2.0, 2.0, 2.0];

fn ch5_regulation(predictor: PredictorConfig, tau_f_s: f64, tau_b_s: f64) -> GroundConfig {
    GroundConfig {
        forward_delay_nominal_s: tau_f_s,
        backward_delay_nominal_s: tau_b_s,
        predictor,
        reference: ReferenceConfig::Hover(HoverReference {
            position_m: TARGET,
            yaw_rad: std::f64::consts::FRAC_PI_4,
        }),
        ..GroundConfig::default()
    }
}

/// Largest position error over `[from_s, end]`, infinite if the run blew up.
fn worst_error(run: &Run, from_s: f64) -> f64 {
    let from = (from_s * 1000.0) as usize;
    run.truth[from..]
        .iter()
        .map(|s| {
            let e = (s.position_m - Vector3::from(TARGET)).norm();
            if e.is_finite() {
                e
            } else {
                f64::INFINITY
            }
        })
        .fold(0.0, f64::max)
}

#[test]
fn ch5_regulation_converges_with_the_ch5_predictor() {
    let config = ch5_regulation(PredictorConfig::default(), 0.1, 0.1);
    let run = run_loop(&config, ch5_start(), 0.1, 0.1, 12.0);
    let err = run.max_error_after(10.0, Vector3::from(TARGET));
    println!("ch5 0.1+0.1 s: max |error| per axis over 10-12 s = {err:?}");
    // SPEC section 7: each axis inside the 0.02 m band from 10 s on.
    assert!(err.iter().all(|e| e.is_finite() && *e < 0.02), "error after 10 s: {err:?}");
    let eta = euler_zyx_from_world_from_body(&run.final_state().world_from_body);
    // Heading settles on psi_d = pi/4; 0.01 rad is the same band in angle.
    assert!(wrap_angle_rad(eta.z - std::f64::consts::FRAC_PI_4).abs() < 0.01, "final yaw {}", eta.z);
}

#[test]
fn ch5_prediction_converges_to_the_true_future_state() {
    let config = ch5_regulation(PredictorConfig::default(), 0.1, 0.1);
    let run = run_loop(&config, ch5_start(), 0.1, 0.1, 12.0);
    // Compare each command's predicted state with the truth at its apply time.
    let error_between = |from_ms: usize, to_ms: usize| {
        run.predictions
            .iter()
            .filter(|(ms, _)| *ms >= from_ms && *ms < to_ms.min(run.truth.len()))
            .map(|(ms, p)| {
                let t = &run.truth[*ms];
                (p.position_m - t.position_m).norm() + (p.world_from_body - t.world_from_body).norm()
            })
            .fold(0.0, f64::max)
    };
    let early = error_between(0, 2000);
    let late = error_between(10_000, 12_000);
    println!("ch5 prediction error (position m + |dR|): 0-2 s {early:.3e}, 10-12 s {late:.3e}");
    // The prediction error must go to zero within 10 s (thesis 5.6); 1e-3
    // is 5 % of the 0.02 m band. The early error shows the test is not
    // trivially satisfied.
    assert!(late < 1e-3, "late prediction error {late}");
    assert!(early > 10.0 * late, "early {early} vs late {late}");
}

#[test]
fn no_predictor_diverges_where_ch5_keeps_the_loop_stable() {
    for (tau_f, tau_b) in [(0.1, 0.1), (0.15, 0.15)] {
        let none =
            run_loop(&ch5_regulation(PredictorConfig::None, tau_f, tau_b), ch5_start(), tau_f, tau_b, 20.0);
        let ch5 = run_loop(
            &ch5_regulation(PredictorConfig::default(), tau_f, tau_b),
            ch5_start(),
            tau_f,
            tau_b,
            20.0,
        );
        let (e_none, e_ch5) = (worst_error(&none, 15.0), worst_error(&ch5, 15.0));
        println!("{tau_f}+{tau_b} s: worst error over 15-20 s: none {e_none:.3e}, ch5 {e_ch5:.3e}");
        // Diverged: more than 10 m off (in practice it overflows); stable:
        // inside the 0.02 m band.
        assert!(e_none > 10.0, "no predictor at {tau_f}+{tau_b} s stayed within {e_none} m");
        assert!(e_ch5 < 0.02, "ch5 at {tau_f}+{tau_b} s: {e_ch5} m");
    }
}

#[test]
fn replay_predictor_regulates_and_predicts_exactly_on_the_exact_model() {
    let replay = PredictorConfig::Replay(Default::default());
    let run = run_loop(&ch5_regulation(replay, 0.1, 0.1), ch5_start(), 0.1, 0.1, 12.0);
    let err = run.max_error_after(10.0, Vector3::from(TARGET));
    assert!(err.max() < 0.02, "replay 0.1+0.1 s error after 10 s {err:?}");
    // After the first commands act the replayed model is the plant itself,
    // step for step: only rounding separates them (1e-9 m is far above the
    // ~1e-14 seen and far below any physical effect). This harness's
    // states report no acting command, so the residual observer, which
    // needs that report, keeps its estimate at zero.
    let worst = run
        .predictions
        .iter()
        .filter(|(ms, _)| *ms >= 2000 && *ms < run.truth.len())
        .map(|(ms, p)| (p.position_m - run.truth[*ms].position_m).norm())
        .fold(0.0, f64::max);
    println!("replay prediction error 2-12 s: {worst:.3e} m");
    assert!(worst < 1e-9, "replay prediction error {worst}");
}
