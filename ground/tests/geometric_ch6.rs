//! Chapter 6 claim (SPEC 7, ch6-attitude): with an input delay `D` the
//! predictor-feedback law, fed the model-replay predictor's estimate of the
//! state `D0` ahead (`teleop_ground::predictors::ReplayPredictor`),
//! stabilises the attitude from `R(0)` = 90 deg about y,
//! `Omega(0) = [0.2, 0.1, 0.5]` (`I = diag(0.082, 0.0845, 0.1377)`) at
//! `D = 0.05, 0.1, 0.2, 0.3` s and under the mismatch `D0 = 0.1`, true delay
//! `0.11` s; the same law on the current state does not at `D = 0.1` s.
//! The state is measured without delay (the thesis's model has input delay
//! only); control at 200 Hz, plant (ideal actuation, RK4) at 1 kHz; before
//! the first command acts the plant gets zero torque (the predictor's hover
//! assumption).

mod geometric_support;

use geometric_support::*;
use nalgebra::{Matrix3, Vector3};
use std::collections::VecDeque;
use teleop_ground::controllers::predictor_feedback::{PredictorFeedbackConfig, PredictorFeedbackController};
use teleop_ground::controllers::{Controller, ReferenceSample};
use teleop_ground::predictors::{Predictor, ReplayPredictor, ReplayPredictorConfig};
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel};
use teleop_model::frames::{rotation_about, GRAVITY_M_S2};
use teleop_model::{IdleHold, RigidBodyState, Wrench};
use teleop_protocol::Time;

const MASS_KG: f64 = 4.34;

struct Outcome {
    /// `Psi = tr(I - R) / 2` and `|Omega|` at the end.
    final_psi: f64,
    final_omega_rad_s: f64,
    /// Last time `Psi > 1e-4` (about 0.8 deg), s.
    settle_s: f64,
    /// First time `|Omega| > 100 rad/s` (the run stops there), s.
    diverged_at_s: Option<f64>,
}

/// Runs for `horizon_s` with true input delay `delay_s`; `predictor_horizon_s`
/// `Some(D0)` predicts `D0` ahead, `None` feeds the current state.
fn run_ch6(delay_s: f64, predictor_horizon_s: Option<f64>, horizon_s: f64) -> Outcome {
    let nominal = nominal(MASS_KG, LEE_INERTIA);
    let model = RigidBodyModel::centred(MASS_KG, LEE_INERTIA);
    let mut controller = PredictorFeedbackController::new(&PredictorFeedbackConfig::default(), &nominal);
    let mut predictor =
        ReplayPredictor::new(&ReplayPredictorConfig::default(), &nominal, IdleHold::HoverWrench);
    let reference = ReferenceSample::hover(Vector3::zeros(), 0.0);
    let mut state = RigidBodyState {
        world_from_body: rotation_about(&Vector3::y(), std::f64::consts::FRAC_PI_2),
        omega_body_rad_s: Vector3::new(0.2, 0.1, 0.5),
        ..Default::default()
    };
    let plant_dt = Time::from_millis(1);
    let control_every = 5;
    let delay = Time::from_secs_f64(delay_s);
    let hover = Wrench { thrust_n: MASS_KG * GRAVITY_M_S2, torque_body_nm: Vector3::zeros() };
    let mut in_flight: VecDeque<(Time, Wrench)> = VecDeque::new();
    let mut acting = hover;
    let mut settle_s = 0.0;
    let mut diverged_at_s = None;
    let steps = (horizon_s * 1000.0).round() as i64;
    for k in 0..steps {
        let t = Time::from_nanos(k * plant_dt.as_nanos());
        if k % control_every == 0 {
            let seen = match predictor_horizon_s {
                Some(d0) => {
                    predictor.on_measurement(t, t, &state);
                    predictor.predict(t, t + Time::from_secs_f64(d0)).expect("measured")
                }
                None => state,
            };
            let w = controller.command(t, &seen, &reference);
            assert!(w.is_finite());
            if let Some(d0) = predictor_horizon_s {
                predictor.on_command(t, t + Time::from_secs_f64(d0), &w);
            }
            in_flight.push_back((t + delay, w));
        }
        while in_flight.front().is_some_and(|(at, _)| *at <= t) {
            acting = in_flight.pop_front().map(|(_, w)| w).unwrap_or(acting);
        }
        state = step_rigid_body(&model, &state, &acting, &ExternalWrench::default(), plant_dt.as_secs_f64());
        let psi = 0.5 * (Matrix3::identity() - state.world_from_body).trace();
        if psi > 1e-4 {
            settle_s = (k + 1) as f64 * 1e-3;
        }
        let omega = state.omega_body_rad_s.norm();
        if !omega.is_finite() || omega > 100.0 {
            diverged_at_s = Some((k + 1) as f64 * 1e-3);
            break;
        }
    }
    Outcome {
        final_psi: 0.5 * (Matrix3::identity() - state.world_from_body).trace(),
        final_omega_rad_s: state.omega_body_rad_s.norm(),
        settle_s,
        diverged_at_s,
    }
}

#[test]
fn predictor_feedback_stabilises_for_every_delay_of_the_thesis() {
    for delay_s in [0.05, 0.1, 0.2, 0.3] {
        let out = run_ch6(delay_s, Some(delay_s), 8.0);
        println!(
            "ch6 D = {delay_s}: settles (Psi <= 1e-4) at {:.2} s, final Psi {:e}, |Omega| {:e}",
            out.settle_s, out.final_psi, out.final_omega_rad_s
        );
        // The thesis: "stabilises to (I, 0) within 5 s".
        assert!(out.diverged_at_s.is_none());
        assert!(out.settle_s < 5.0, "D = {delay_s}: settles at {}", out.settle_s);
        assert!(out.final_psi < 1e-8 && out.final_omega_rad_s < 1e-4, "D = {delay_s}");
    }
}

#[test]
fn predictor_feedback_is_robust_to_delay_mismatch() {
    // Proposition 6.6, section 6.7: D0 = 0.1 s, true delay D0 + 0.01 s.
    let out = run_ch6(0.11, Some(0.1), 8.0);
    println!(
        "ch6 mismatch: settles at {:.2} s, final Psi {:e}, |Omega| {:e}",
        out.settle_s, out.final_psi, out.final_omega_rad_s
    );
    assert!(out.diverged_at_s.is_none());
    assert!(out.settle_s < 5.0, "settles at {}", out.settle_s);
    assert!(out.final_psi < 1e-6 && out.final_omega_rad_s < 1e-3);
}

#[test]
fn the_same_law_without_prediction_fails_at_a_tenth_of_a_second() {
    let out = run_ch6(0.1, None, 8.0);
    println!("ch6 no predictor, D = 0.1: |Omega| passed 100 rad/s at {:?} s", out.diverged_at_s);
    // It diverges: |Omega| exceeds 100 rad/s within the 8 s run.
    assert!(out.diverged_at_s.is_some(), "final Psi {}, |Omega| {}", out.final_psi, out.final_omega_rad_s);
    // And with no delay the same law does stabilise (the failure is the delay's).
    let undelayed = run_ch6(0.0, None, 8.0);
    assert!(undelayed.diverged_at_s.is_none() && undelayed.settle_s < 5.0 && undelayed.final_psi < 1e-8);
}
