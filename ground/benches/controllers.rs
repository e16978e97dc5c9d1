//! One `command` step of each geometric controller (ns), on a mid-flight
//! helix state (the filters and observers warmed up by 100 steps).

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::hint::black_box;
use teleop_ground::controllers::adaptive::{AdaptiveConfig, AdaptiveController};
use teleop_ground::controllers::finite_time::{FiniteTimeConfig, FiniteTimeController};
use teleop_ground::controllers::geometric::{GeometricConfig, GeometricController};
use teleop_ground::controllers::predictor_feedback::{PredictorFeedbackConfig, PredictorFeedbackController};
use teleop_ground::controllers::Controller;
use teleop_ground::reference::{HelixReference, ReferenceConfig};
use teleop_model::frames::rotation_about;
use teleop_model::RigidBodyState;
use teleop_protocol::{NominalParams, Time};

fn nominal() -> NominalParams {
    NominalParams {
        mass_kg: 4.34,
        inertia_diag_kg_m2: [0.082, 0.0845, 0.1377],
        arm_m: 0.315,
        thrust_coeff_n_s2: 1e-5,
        drag_coeff_nm_s2: 1e-7,
        motor_speed_min_rad_s: 0.0,
        motor_speed_max_rad_s: 3000.0,
    }
}

fn bench_one<C: Controller>(c: &mut Criterion, name: &str, mut controller: C) {
    let helix = ReferenceConfig::Helix(HelixReference::default());
    let state = RigidBodyState {
        position_m: Vector3::new(1.9, 0.1, 0.05),
        velocity_m_s: Vector3::new(0.1, 0.5, 0.4),
        world_from_body: rotation_about(&Vector3::new(0.3, 1.0, 0.2), 0.2),
        omega_body_rad_s: Vector3::new(0.2, -0.1, 0.3),
    };
    let mut k: i64 = 0;
    for _ in 0..100 {
        k += 1;
        controller.command(Time::from_millis(k), &state, &helix.sample(k as f64 * 1e-3));
    }
    let reference = helix.sample(k as f64 * 1e-3);
    c.bench_function(name, |b| {
        b.iter(|| {
            k += 1;
            black_box(controller.command(Time::from_millis(k), black_box(&state), black_box(&reference)))
        })
    });
}

fn controllers(c: &mut Criterion) {
    let n = nominal();
    bench_one(c, "geometric_ndob", GeometricController::new(&GeometricConfig::default(), &n));
    let exp = GeometricConfig { observer_enabled: false, ..Default::default() };
    bench_one(c, "geometric_exponential", GeometricController::new(&exp, &n));
    bench_one(c, "geometric_adaptive", AdaptiveController::new(&AdaptiveConfig::default(), &n));
    bench_one(c, "geometric_finite_time", FiniteTimeController::new(&FiniteTimeConfig::default(), &n));
    bench_one(
        c,
        "predictor_feedback",
        PredictorFeedbackController::new(&PredictorFeedbackConfig::default(), &n),
    );
}

criterion_group!(benches, controllers);
criterion_main!(benches);
