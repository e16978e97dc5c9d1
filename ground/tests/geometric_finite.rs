//! Every geometric controller returns a finite wrench for any finite input,
//! including degenerate ones (zero or non-orthogonal `R`, huge errors and
//! rates, zero-length and huge time steps, zero-thrust references).

mod geometric_support;

use geometric_support::*;
use nalgebra::{Matrix3, Vector3};
use teleop_ground::controllers::adaptive::{AdaptiveConfig, AdaptiveController};
use teleop_ground::controllers::finite_time::{FiniteTimeConfig, FiniteTimeController};
use teleop_ground::controllers::geometric::{GeometricConfig, GeometricController};
use teleop_ground::controllers::predictor_feedback::{PredictorFeedbackConfig, PredictorFeedbackController};
use teleop_ground::controllers::{Controller, ReferenceSample};
use teleop_model::frames::GRAVITY_M_S2;
use teleop_model::RigidBodyState;
use teleop_protocol::Time;

fn states() -> Vec<RigidBodyState> {
    let big = 1e150;
    let mut out = vec![RigidBodyState::default()];
    for r in [
        Matrix3::zeros(),
        Matrix3::identity() * 3.0,
        Matrix3::new(1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
        -Matrix3::identity(),
        Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0)),
    ] {
        for (x, v, w) in [
            (Vector3::zeros(), Vector3::zeros(), Vector3::zeros()),
            (Vector3::new(big, -big, big), Vector3::new(-big, big, 0.0), Vector3::new(big, big, -big)),
            (Vector3::new(1e-300, 0.0, 0.0), Vector3::new(0.0, 1e-300, 0.0), Vector3::new(0.0, 0.0, 1e-300)),
        ] {
            out.push(RigidBodyState {
                position_m: x,
                velocity_m_s: v,
                world_from_body: r,
                omega_body_rad_s: w,
            });
        }
    }
    out
}

fn references() -> Vec<ReferenceSample> {
    let mut free_fall = ReferenceSample::hover(Vector3::zeros(), 0.0);
    free_fall.acceleration_m_s2 = Vector3::new(0.0, 0.0, -GRAVITY_M_S2);
    let mut wild = ReferenceSample::hover(Vector3::new(1e150, 0.0, -1e150), 1e10);
    wild.acceleration_m_s2 = Vector3::new(1e100, -1e100, 1e100);
    vec![ReferenceSample::hover(Vector3::zeros(), 0.0), free_fall, wild, helix(3.0)]
}

fn exercise<C: Controller>(mut c: C) {
    // Times with repeats, tiny and huge gaps, and (cycling) going backwards.
    let times = [0i64, 0, 1, 1_000_000, 1_000_001, 3_600_000_000_000, 3_600_000_000_000, i64::MAX / 2];
    let mut k = 0;
    for s in states() {
        for r in references() {
            let t = Time::from_nanos(times[k % times.len()]);
            k += 1;
            let w = c.command(t, &s, &r);
            assert!(w.is_finite(), "{}: {w:?} for {s:?}, {r:?}", c.name());
        }
    }
    // And it still commands sensibly afterwards (finite on a normal state).
    let w = c.command(Time::MAX, &RigidBodyState::default(), &ReferenceSample::hover(Vector3::zeros(), 0.0));
    assert!(w.is_finite());
}

#[test]
fn every_controller_is_finite_on_degenerate_input() {
    let n = nominal(4.34, LEE_INERTIA);
    exercise(GeometricController::new(&GeometricConfig::default(), &n));
    exercise(GeometricController::new(
        &GeometricConfig { observer_enabled: false, ..Default::default() },
        &n,
    ));
    exercise(AdaptiveController::new(&AdaptiveConfig::default(), &n));
    exercise(FiniteTimeController::new(&FiniteTimeConfig::default(), &n));
    exercise(PredictorFeedbackController::new(&PredictorFeedbackConfig::default(), &n));
}
