//! Each Lyapunov function of the thesis is non-increasing along a
//! closed-loop attitude run with the ideal plant (`step_rigid_body`, RK4,
//! 1 kHz, no delay) and a fixed desired attitude, from a 1 rad error with
//! `Omega(0) = [0.2, 0.1, 0.5]`. The continuous-time derivatives are `<= 0`;
//! a step may rise by the integration error only, so each test allows a rise
//! of at most 1e-12 (V(0) ~ 0.5..5; rounding is ~1e-15, and this is far below
//! the ~1e-3 per-step decrease early in the run) and also checks V fell.

mod geometric_support;

use geometric_support::*;
use nalgebra::{Matrix3, Vector3};
use teleop_ground::controllers::adaptive::{AdaptiveConfig, AdaptiveController};
use teleop_ground::controllers::finite_time::{FiniteTimeConfig, FiniteTimeController};
use teleop_ground::controllers::geometric::{GeometricConfig, GeometricController};
use teleop_ground::controllers::geometric_common::AttitudeTarget;
use teleop_ground::controllers::predictor_feedback::{PredictorFeedbackConfig, PredictorFeedbackController};
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel, TranslationModel};
use teleop_model::frames::{rotation_about, GRAVITY_M_S2};
use teleop_model::{RigidBodyState, Wrench};

const DT: f64 = 1e-3;
/// The chapter 4 run starts from a smaller error so that the CG estimate
/// stays clear of the projection band (which (4.7) does not cover).
const ANGLE_CH4: f64 = 0.5;

fn initial() -> RigidBodyState {
    initial_at(1.0)
}

fn initial_at(angle_rad: f64) -> RigidBodyState {
    RigidBodyState {
        world_from_body: rotation_about(&Vector3::new(1.0, 1.0, 0.0), angle_rad),
        omega_body_rad_s: Vector3::new(0.2, 0.1, 0.5),
        ..Default::default()
    }
}

/// Runs `steps` of `step` (which advances the loop and returns the new V)
/// and checks monotonicity; returns (V(0), V(end)).
/// `end_fraction`: V(end) must be below this fraction of V(0).
fn check_monotone(
    v0: f64,
    steps: usize,
    end_fraction: f64,
    mut step: impl FnMut() -> f64,
    label: &str,
) -> (f64, f64) {
    let mut v = v0;
    let mut worst_rise: f64 = 0.0;
    for k in 0..steps {
        let next = step();
        assert!(next.is_finite());
        worst_rise = worst_rise.max(next - v);
        assert!(next <= v + 1e-12, "{label}: V rose from {v} to {next} at step {k}");
        v = next;
    }
    println!("{label}: V {v0} -> {v}, worst per-step rise {worst_rise:e}");
    assert!(v < end_fraction * v0, "{label}: V only fell from {v0} to {v}");
    (v0, v)
}

#[test]
fn ch3_rotational_lyapunov_with_observer_is_non_increasing() {
    // Proposition 3.1's V_R with c1 = 0 under a constant torque disturbance:
    // dV/dt = -e^T K_Omega e + e.Delta - Delta^T K_m I^-1 Delta <= 0 since
    // 4 K_Omega K_m / I_max = 4 * 5 * 5 / 0.1377 >> 1.
    let model = RigidBodyModel::centred(4.34, LEE_INERTIA);
    let mut c = GeometricController::new(&GeometricConfig::default(), &nominal(4.34, LEE_INERTIA));
    let target = AttitudeTarget::fixed(Matrix3::identity());
    let d = Vector3::from(DIST);
    let ext = ExternalWrench { force_world_n: Vector3::zeros(), torque_body_nm: d };
    let mut s = initial();
    let v0 = c.lyapunov_rotational(&s, &target, &d, 0.0);
    check_monotone(
        v0,
        10_000,
        1e-6,
        || {
            let w = Wrench { thrust_n: 4.34 * GRAVITY_M_S2, torque_body_nm: c.attitude_torque(&s, &target) };
            let next = step_rigid_body(&model, &s, &w, &ext, DT);
            c.observer_mut().update(DT, &s, &w, &next);
            s = next;
            c.lyapunov_rotational(&s, &target, &d, 0.0)
        },
        "ch3 V_R",
    );
    // The observer converged to the disturbance (rate K_m / I >= 36 /s).
    assert!((c.observer().torque_estimate_nm() - d).norm() < 1e-6);
}

#[test]
fn ch4_rotational_lyapunov_is_non_increasing() {
    // (4.7) against the true I_o and r_G with m_hat = m: (4.11) gives
    // dV/dt = -e^T K_Omega e <= 0 (the CG stays inside the projection band,
    // checked below, so the unmodified update acts).
    let r_g = Vector3::new(0.02, 0.02, 0.01);
    let model = RigidBodyModel {
        r_g_body_m: r_g,
        translation: TranslationModel::SimplifiedCh4,
        ..RigidBodyModel::centred(1.0, F450_INERTIA)
    };
    // k2 is lowered from table 4.1's 0.2 (with which r_hat crosses the
    // 0.02 m wide set within ~10 ms of a 0.5 rad/s rate error and rides the
    // projection) so the run stays where (4.11) applies; any k2 > 0 works.
    let cfg = AdaptiveConfig { initial_mass_scale: 1.0, cg_adaptation_rate: 0.002, ..Default::default() };
    let mut c = AdaptiveController::new(&cfg, &nominal(1.0, F450_INERTIA));
    let target = AttitudeTarget::fixed(Matrix3::identity());
    let mut s = initial_at(ANGLE_CH4);
    let v0 = c.lyapunov_rotational(&s, &target, &model.inertia_kg_m2, &r_g);
    // V(end) is mostly |r_G - r_hat|^2 / (2 k2): below half of V(0).
    check_monotone(
        v0,
        10_000,
        0.5,
        || {
            let a = c.body_acceleration_m_s2(&s);
            let w = Wrench { thrust_n: GRAVITY_M_S2, torque_body_nm: c.attitude_torque(&s, &target, &a) };
            let next = step_rigid_body(&model, &s, &w, &ExternalWrench::default(), DT);
            c.adapt_attitude(DT, &s, &target, &a);
            s = next;
            let cg = c.estimates().cg_body_m;
            for i in 0..3 {
                assert!(cg[i] > cfg.cg_min_m[i] + cfg.cg_projection_margin_m);
                assert!(cg[i] < cfg.cg_max_m[i] - cfg.cg_projection_margin_m);
            }
            c.lyapunov_rotational(&s, &target, &model.inertia_kg_m2, &r_g)
        },
        "ch4 V_R",
    );
    // (4.7) keeps the parameter errors (only bounded, section 4.4), so V
    // need not reach zero; the rate error must have fallen from 0.55 rad/s
    // to below 1e-2 rad/s (it converges only asymptotically, ~2e-3 at 10 s).
    assert!(s.omega_body_rad_s.norm() < 1e-2, "{}", s.omega_body_rad_s);
}

#[test]
fn ch7_rotational_lyapunov_is_non_increasing() {
    // (7.6)/(7.9): dV_R/dt = -K_l |l|^(a+1) - |e_R|^(a+1) (up to epsilon).
    let model = RigidBodyModel::centred(1.0, LEE_INERTIA);
    let c = FiniteTimeController::new(&FiniteTimeConfig::default(), &nominal(1.0, LEE_INERTIA));
    let target = AttitudeTarget::fixed(Matrix3::identity());
    let mut s = initial();
    let v0 = c.lyapunov_rotational(&s, &target);
    check_monotone(
        v0,
        10_000,
        1e-6,
        || {
            let w = Wrench { thrust_n: GRAVITY_M_S2, torque_body_nm: c.attitude_torque(&s, &target) };
            s = step_rigid_body(&model, &s, &w, &ExternalWrench::default(), DT);
            c.lyapunov_rotational(&s, &target)
        },
        "ch7 V_R",
    );
}

#[test]
fn ch6_lyapunov_without_delay_is_non_increasing() {
    // Proposition 6.1 (D = 0): V = Omega^T I Omega / 2 + k_R Psi,
    // dV/dt = -k_Omega |Omega|^2.
    let model = RigidBodyModel::centred(4.34, LEE_INERTIA);
    let c =
        PredictorFeedbackController::new(&PredictorFeedbackConfig::default(), &nominal(4.34, LEE_INERTIA));
    let r_d = Matrix3::identity();
    let mut s = initial();
    let v0 = c.lyapunov(&s, &r_d);
    check_monotone(
        v0,
        10_000,
        1e-6,
        || {
            let w = Wrench { thrust_n: 4.34 * GRAVITY_M_S2, torque_body_nm: c.torque(&s, &r_d) };
            s = step_rigid_body(&model, &s, &w, &ExternalWrench::default(), DT);
            c.lyapunov(&s, &r_d)
        },
        "ch6 V",
    );
}
