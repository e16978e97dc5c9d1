//! Rigid-body dynamics of the simulated plant (SPEC section 4) and its fixed
//! RK4 step. Shared with the ground: the model-replay predictor (SPEC 5.2) and
//! the controller tests integrate the nominal model through
//! [`step_rigid_body`].

use crate::frames::{e3, euler_zyx_from_world_from_body, hat, reorthonormalize, RollPitchTrig, GRAVITY_M_S2};
use crate::state::{RigidBodyState, Wrench};
use nalgebra::{Matrix3, Vector3};

/// Which translational equation the plant integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TranslationModel {
    /// SPEC section 4 truth model: translation and rotation coupled through
    /// `r_G`, solved jointly for `v'` and `Omega'`.
    #[default]
    Full,
    /// Thesis (4.2): `v' = -g e3 + R f e3 / m (+ d_x / m)`, the `r_G` terms
    /// dropped from the translational equation (the chapter 4 simulations);
    /// the rotational equation stays (4.1).
    SimplifiedCh4,
}

/// Which rotational equation the plant integrates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationModel {
    /// SPEC section 4 truth model: Euler's equation for the body rates,
    /// `I_o Omega' + Omega x I_o Omega = tau (+ ...)`.
    #[default]
    RigidBody,
    /// The thesis's chapter-5 model (1.3) / (5.1), for reproduction: the
    /// body torque `[l U2, l U3, U4]` (plus the torque disturbance) drives
    /// the ZYX Euler-angle rates directly (the small-angle identification
    /// of Euler rates with body rates), as [`euler_accel_thesis`] writes
    /// it. The plant still carries `R, Omega`:
    /// `Omega' = W(eta) eta'' + W(eta)' eta'`. Uses the inertia's diagonal,
    /// ignores `r_G`, and is singular at `theta = +-pi/2`.
    ThesisEuler,
}

/// Mass properties of the body about the geometric centre O.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyModel {
    pub mass_kg: f64,
    /// `I_o`, inertia about O in the body frame (symmetric positive definite;
    /// `I_o + m hat(r_G)^2`, the inertia about the CG, must be too).
    pub inertia_kg_m2: Matrix3<f64>,
    /// `r_G`, centre of gravity relative to O, body frame.
    pub r_g_body_m: Vector3<f64>,
    pub translation: TranslationModel,
    pub rotation: RotationModel,
}

impl RigidBodyModel {
    /// A body with its CG at O and a diagonal inertia: exactly (2.19)-(2.20).
    pub fn centred(mass_kg: f64, inertia_diag_kg_m2: [f64; 3]) -> RigidBodyModel {
        RigidBodyModel {
            mass_kg,
            inertia_kg_m2: Matrix3::from_diagonal(&Vector3::from(inertia_diag_kg_m2)),
            r_g_body_m: Vector3::zeros(),
            translation: TranslationModel::Full,
            rotation: RotationModel::RigidBody,
        }
    }
}

impl RigidBodyModel {
    /// The ground's model of a vehicle from what it reports: CG at O, diagonal
    /// inertia, full translation model (exactly (2.19)-(2.20)).
    pub fn from_nominal(nominal: &teleop_protocol::NominalParams) -> RigidBodyModel {
        RigidBodyModel::centred(nominal.mass_kg, nominal.inertia_diag_kg_m2)
    }
}

/// External disturbance: force in the world frame, torque in the body frame
/// (`d_x`, `d_Omega` of SPEC section 4), held constant over one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExternalWrench {
    pub force_world_n: Vector3<f64>,
    pub torque_body_nm: Vector3<f64>,
}

/// Time derivative of a [`RigidBodyState`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyDerivative {
    /// `x' = v`, world frame.
    pub velocity_m_s: Vector3<f64>,
    /// `v'`, world frame.
    pub accel_world_m_s2: Vector3<f64>,
    /// `R' = R hat(Omega)`.
    pub world_from_body_dot: Matrix3<f64>,
    /// `Omega'`, body frame.
    pub omega_dot_body_rad_s2: Vector3<f64>,
}

/// `(v', Omega')` of SPEC section 4. With `r_G != 0` the two equations are
/// coupled through `v'` and `Omega'`; the 6x6 system
/// `[[m I, -m R hat(r_G)], [m hat(r_G) R^T, I_o]] [v'; Omega'] = [..]` is
/// solved exactly by its Schur complement, whose matrix is the inertia about
/// the CG, `I_G = I_o + m hat(r_G)^2` (parallel-axis theorem). Returns zeros
/// for `Omega'` if `I_G` is singular (a model that `validate` refuses).
pub fn accelerations(
    model: &RigidBodyModel,
    world_from_body: &Matrix3<f64>,
    omega_body_rad_s: &Vector3<f64>,
    wrench: &Wrench,
    external: &ExternalWrench,
) -> (Vector3<f64>, Vector3<f64>) {
    let m = model.mass_kg;
    let r = world_from_body;
    let w = omega_body_rad_s;
    let rg = &model.r_g_body_m;
    let i_o = &model.inertia_kg_m2;
    // Translational right-hand side over m: -g e3 + (R f e3 + d_x) / m.
    let force_accel = -GRAVITY_M_S2 * e3() + (r * (wrench.thrust_n * e3()) + external.force_world_n) / m;
    // Rotational right-hand side: tau - m g (r_G x R^T e3) + d_Omega - Omega x I_o Omega.
    let b = wrench.torque_body_nm - m * GRAVITY_M_S2 * rg.cross(&(r.transpose() * e3()))
        + external.torque_body_nm
        - w.cross(&(i_o * w));
    if model.rotation == RotationModel::ThesisEuler {
        let omega_dot = thesis_euler_omega_dot(
            model,
            world_from_body,
            w,
            &(wrench.torque_body_nm + external.torque_body_nm),
        );
        return (force_accel, omega_dot);
    }
    match model.translation {
        TranslationModel::Full if *rg == Vector3::zeros() => {
            // CG at O: the coupling terms below vanish (every product with
            // r_G is zero), so this is the same result without computing
            // them: `I_G = I_o`, `v' = force_accel`.
            let omega_dot = i_o.try_inverse().map(|inv| inv * b).unwrap_or_else(Vector3::zeros);
            (force_accel, omega_dot)
        }
        TranslationModel::Full => {
            // v' = a + R hat(r_G) Omega', a = force_accel - R (Omega x (Omega x r_G)).
            let a = force_accel - r * w.cross(&w.cross(rg));
            let hat_rg = hat(rg);
            let i_g = i_o + m * hat_rg * hat_rg;
            let rhs = b - m * hat_rg * (r.transpose() * a);
            let omega_dot = i_g.try_inverse().map(|inv| inv * rhs).unwrap_or_else(Vector3::zeros);
            let accel = a + r * (hat_rg * omega_dot);
            (accel, omega_dot)
        }
        TranslationModel::SimplifiedCh4 => {
            // (4.2) gives v' directly; (4.1) then gives Omega' with the
            // body-frame acceleration R^T v' = v_o_bar + Omega x v_o.
            let accel = force_accel;
            let rhs = b - m * rg.cross(&(r.transpose() * accel));
            let omega_dot = i_o.try_inverse().map(|inv| inv * rhs).unwrap_or_else(Vector3::zeros);
            (accel, omega_dot)
        }
    }
}

/// ZYX Euler accelerations `eta''` of the thesis's chapter-5 model (1.3):
/// `[a theta' psi' + tau_x / Ix, b phi' psi' + tau_y / Iy, c phi' theta' +
/// tau_z / Iz]`, `tau = [l U2, l U3, U4]`.
pub fn euler_accel_thesis(
    inertia_diag_kg_m2: [f64; 3],
    euler_rates: &Vector3<f64>,
    torque_body_nm: &Vector3<f64>,
) -> Vector3<f64> {
    let [ix, iy, iz] = inertia_diag_kg_m2;
    let (a, b, c) = ((iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz);
    let d = euler_rates;
    Vector3::new(
        a * d.y * d.z + torque_body_nm.x / ix,
        b * d.x * d.z + torque_body_nm.y / iy,
        c * d.x * d.y + torque_body_nm.z / iz,
    )
}

/// `W(eta)' eta'`: the part of `Omega' = W(eta) eta'' + W(eta)' eta'` that
/// comes from the angles moving (`Omega = W(eta) eta'`, ZYX).
pub fn euler_rate_transport(euler_rad: &Vector3<f64>, euler_rates: &Vector3<f64>) -> Vector3<f64> {
    euler_rate_transport_trig(&RollPitchTrig::of(euler_rad), euler_rates)
}

/// [`euler_rate_transport`] from the angles' sines and cosines.
pub fn euler_rate_transport_trig(trig: &RollPitchTrig, euler_rates: &Vector3<f64>) -> Vector3<f64> {
    let (sphi, cphi, sth, cth) = (trig.sin_phi, trig.cos_phi, trig.sin_theta, trig.cos_theta);
    let (dphi, dth, dpsi) = (euler_rates.x, euler_rates.y, euler_rates.z);
    Vector3::new(
        -dpsi * dth * cth,
        -dth * dphi * sphi + dpsi * (dphi * cphi * cth - dth * sphi * sth),
        -dth * dphi * cphi + dpsi * (-dphi * sphi * cth - dth * cphi * sth),
    )
}

/// ZYX Euler accelerations `eta''` of the rigid body (Euler's equation
/// `I Omega' = tau - Omega x I Omega`, diagonal `I`, CG at O), exact at any
/// attitude away from `theta = +-pi/2`: `eta'' = W^-1 (Omega' - W' eta')`.
pub fn euler_accel_rigid_body(
    inertia_diag_kg_m2: [f64; 3],
    euler_rad: &Vector3<f64>,
    euler_rates: &Vector3<f64>,
    torque_body_nm: &Vector3<f64>,
) -> Vector3<f64> {
    euler_accel_rigid_body_trig(
        inertia_diag_kg_m2,
        &RollPitchTrig::of(euler_rad),
        euler_rates,
        torque_body_nm,
    )
}

/// [`euler_accel_rigid_body`] from the angles' sines and cosines (a model
/// that needs them too computes them once).
pub fn euler_accel_rigid_body_trig(
    inertia_diag_kg_m2: [f64; 3],
    trig: &RollPitchTrig,
    euler_rates: &Vector3<f64>,
    torque_body_nm: &Vector3<f64>,
) -> Vector3<f64> {
    let inertia = Vector3::from(inertia_diag_kg_m2);
    let omega = trig.body_rates_from_euler_rates(euler_rates);
    let omega_dot = (torque_body_nm - omega.cross(&inertia.component_mul(&omega))).component_div(&inertia);
    trig.euler_rates_from_body_rates(&(omega_dot - euler_rate_transport_trig(trig, euler_rates)))
}

/// `Omega'` of [`RotationModel::ThesisEuler`]: the Euler accelerations of
/// (1.3) mapped to the body frame by differentiating `Omega = W(eta) eta'`.
fn thesis_euler_omega_dot(
    model: &RigidBodyModel,
    world_from_body: &Matrix3<f64>,
    omega_body_rad_s: &Vector3<f64>,
    torque_body_nm: &Vector3<f64>,
) -> Vector3<f64> {
    let i = &model.inertia_kg_m2;
    let eta = euler_zyx_from_world_from_body(world_from_body);
    let trig = RollPitchTrig::of(&eta);
    let rates = trig.euler_rates_from_body_rates(omega_body_rad_s);
    let eta_ddot = euler_accel_thesis([i[(0, 0)], i[(1, 1)], i[(2, 2)]], &rates, torque_body_nm);
    trig.body_rates_from_euler_rates(&eta_ddot) + euler_rate_transport_trig(&trig, &rates)
}

/// The full state derivative (SPEC section 4).
pub fn derivative(
    model: &RigidBodyModel,
    state: &RigidBodyState,
    wrench: &Wrench,
    external: &ExternalWrench,
) -> RigidBodyDerivative {
    let (accel, omega_dot) =
        accelerations(model, &state.world_from_body, &state.omega_body_rad_s, wrench, external);
    RigidBodyDerivative {
        velocity_m_s: state.velocity_m_s,
        accel_world_m_s2: accel,
        world_from_body_dot: state.world_from_body * hat(&state.omega_body_rad_s),
        omega_dot_body_rad_s2: omega_dot,
    }
}

fn advance(state: &RigidBodyState, d: &RigidBodyDerivative, h: f64) -> RigidBodyState {
    RigidBodyState {
        position_m: state.position_m + d.velocity_m_s * h,
        velocity_m_s: state.velocity_m_s + d.accel_world_m_s2 * h,
        world_from_body: state.world_from_body + d.world_from_body_dot * h,
        omega_body_rad_s: state.omega_body_rad_s + d.omega_dot_body_rad_s2 * h,
    }
}

/// One fixed RK4 step of the SPEC section 4 equations, with the wrench and the
/// external disturbance held over the step. `R` is integrated in the
/// embedding space and re-projected onto SO(3) ([`reorthonormalize`]: the
/// polar factor, as [`crate::frames::project_to_so3`] gives it, at a tenth
/// of the cost),
/// which keeps it orthonormal to rounding and does not lower the method's
/// order.
/// With `r_G = 0` this integrates exactly (2.19)-(2.20). A non-positive or
/// non-finite `dt_s` returns the state unchanged.
pub fn step_rigid_body(
    model: &RigidBodyModel,
    state: &RigidBodyState,
    wrench: &Wrench,
    external: &ExternalWrench,
    dt_s: f64,
) -> RigidBodyState {
    if !(dt_s.is_finite() && dt_s > 0.0) {
        return *state;
    }
    let k1 = derivative(model, state, wrench, external);
    let k2 = derivative(model, &advance(state, &k1, 0.5 * dt_s), wrench, external);
    let k3 = derivative(model, &advance(state, &k2, 0.5 * dt_s), wrench, external);
    let k4 = derivative(model, &advance(state, &k3, dt_s), wrench, external);
    let h6 = dt_s / 6.0;
    let r = state.world_from_body
        + (k1.world_from_body_dot
            + 2.0 * k2.world_from_body_dot
            + 2.0 * k3.world_from_body_dot
            + k4.world_from_body_dot)
            * h6;
    RigidBodyState {
        position_m: state.position_m
            + (k1.velocity_m_s + 2.0 * k2.velocity_m_s + 2.0 * k3.velocity_m_s + k4.velocity_m_s) * h6,
        velocity_m_s: state.velocity_m_s
            + (k1.accel_world_m_s2
                + 2.0 * k2.accel_world_m_s2
                + 2.0 * k3.accel_world_m_s2
                + k4.accel_world_m_s2)
                * h6,
        world_from_body: reorthonormalize(&r),
        omega_body_rad_s: state.omega_body_rad_s
            + (k1.omega_dot_body_rad_s2
                + 2.0 * k2.omega_dot_body_rad_s2
                + 2.0 * k3.omega_dot_body_rad_s2
                + k4.omega_dot_body_rad_s2)
                * h6,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::{euler_rates_from_body_rates, rotation_about, world_from_body_from_euler_zyx};
    use nalgebra::{Matrix6, Vector6};

    fn tumbling_state() -> RigidBodyState {
        RigidBodyState {
            position_m: Vector3::new(1.0, -2.0, 3.0),
            velocity_m_s: Vector3::new(0.5, 0.1, -0.3),
            world_from_body: world_from_body_from_euler_zyx(&Vector3::new(0.3, -0.5, 1.2)),
            omega_body_rad_s: Vector3::new(2.0, -3.0, 1.5),
        }
    }

    fn lee_model() -> RigidBodyModel {
        RigidBodyModel::centred(4.34, [0.082, 0.0845, 0.1377])
    }

    fn orthonormality_error(r: &Matrix3<f64>) -> f64 {
        (r.transpose() * r - Matrix3::identity()).abs().max()
    }

    #[test]
    fn zero_offset_derivative_equals_2_19_and_2_20() {
        let model = lee_model();
        let s = tumbling_state();
        let wrench = Wrench { thrust_n: 50.0, torque_body_nm: Vector3::new(0.3, -0.2, 0.1) };
        let ext = ExternalWrench {
            force_world_n: Vector3::new(1.0, 2.0, -0.5),
            torque_body_nm: Vector3::new(0.05, 0.0, -0.02),
        };
        let d = derivative(&model, &s, &wrench, &ext);
        let i = model.inertia_kg_m2;
        let w = s.omega_body_rad_s;
        // (2.19): I Omega' = I Omega x Omega + tau; (2.20): m v' = -m g e3 + R f e3.
        let omega_dot =
            i.try_inverse().unwrap() * ((i * w).cross(&w) + wrench.torque_body_nm + ext.torque_body_nm);
        let accel = (-model.mass_kg * GRAVITY_M_S2 * e3()
            + s.world_from_body * (wrench.thrust_n * e3())
            + ext.force_world_n)
            / model.mass_kg;
        // Same arithmetic in a different order: agreement to rounding (1e-12).
        assert!((d.omega_dot_body_rad_s2 - omega_dot).norm() < 1e-12);
        assert!((d.accel_world_m_s2 - accel).norm() < 1e-12);
        assert!((d.world_from_body_dot - s.world_from_body * hat(&w)).norm() < 1e-15);
        assert_eq!(d.velocity_m_s, s.velocity_m_s);
    }

    #[test]
    fn offset_cg_solution_satisfies_the_coupled_6x6_system() {
        let mut model = RigidBodyModel::centred(1.0, [0.006, 0.008, 0.015]);
        model.r_g_body_m = Vector3::new(0.04, 0.04, 0.02);
        let s = tumbling_state();
        let wrench = Wrench { thrust_n: 12.0, torque_body_nm: Vector3::new(0.01, -0.02, 0.003) };
        let ext = ExternalWrench {
            force_world_n: Vector3::new(0.13, 0.2, 0.26),
            torque_body_nm: Vector3::new(0.01, 0.02, 0.03),
        };
        let (accel, omega_dot) =
            accelerations(&model, &s.world_from_body, &s.omega_body_rad_s, &wrench, &ext);
        // Direct 6x6 LU solve of SPEC section 4's equations.
        let (m, r, w, rg) = (model.mass_kg, s.world_from_body, s.omega_body_rad_s, model.r_g_body_m);
        let mut a = Matrix6::zeros();
        a.fixed_view_mut::<3, 3>(0, 0).copy_from(&(m * Matrix3::identity()));
        a.fixed_view_mut::<3, 3>(0, 3).copy_from(&(-m * r * hat(&rg)));
        a.fixed_view_mut::<3, 3>(3, 0).copy_from(&(m * hat(&rg) * r.transpose()));
        a.fixed_view_mut::<3, 3>(3, 3).copy_from(&model.inertia_kg_m2);
        let top = -m * GRAVITY_M_S2 * e3() + r * (wrench.thrust_n * e3()) + ext.force_world_n
            - m * r * w.cross(&w.cross(&rg));
        let bottom = wrench.torque_body_nm - m * GRAVITY_M_S2 * rg.cross(&(r.transpose() * e3()))
            + ext.torque_body_nm
            - w.cross(&(model.inertia_kg_m2 * w));
        let mut rhs = Vector6::zeros();
        rhs.fixed_rows_mut::<3>(0).copy_from(&top);
        rhs.fixed_rows_mut::<3>(3).copy_from(&bottom);
        let x = a.lu().solve(&rhs).unwrap();
        // Two exact solves of a well-conditioned system: rounding-level agreement.
        assert!((x.fixed_rows::<3>(0) - accel).norm() < 1e-9, "{x} vs {accel}");
        assert!((x.fixed_rows::<3>(3) - omega_dot).norm() < 1e-9, "{x} vs {omega_dot}");
        // And the r_G terms matter here: the simplified model differs.
        let mut simplified = model;
        simplified.translation = TranslationModel::SimplifiedCh4;
        let (accel_s, _) = accelerations(&simplified, &s.world_from_body, &s.omega_body_rad_s, &wrench, &ext);
        assert!((accel_s - accel).norm() > 1e-2);
    }

    #[test]
    fn free_fall_and_constant_thrust_climb_match_the_closed_form() {
        let model = RigidBodyModel::centred(0.468, [4.1e-3, 4.1e-3, 8.8e-3]);
        for thrust_n in [0.0, 1.3 * 0.468 * GRAVITY_M_S2] {
            let mut s = RigidBodyState { velocity_m_s: Vector3::new(1.0, 0.0, 2.0), ..Default::default() };
            let v0 = s.velocity_m_s;
            let wrench = Wrench { thrust_n, torque_body_nm: Vector3::zeros() };
            for _ in 0..3000 {
                s = step_rigid_body(&model, &s, &wrench, &ExternalWrench::default(), 1e-3);
            }
            let t = 3.0;
            let a = Vector3::new(0.0, 0.0, thrust_n / model.mass_kg - GRAVITY_M_S2);
            // RK4 is exact for a constant acceleration: only rounding remains
            // (3000 steps of ~1e-15 relative error each: 1e-9 is generous).
            assert!((s.position_m - (v0 * t + 0.5 * a * t * t)).norm() < 1e-9);
            assert!((s.velocity_m_s - (v0 + a * t)).norm() < 1e-9);
        }
    }

    #[test]
    fn exact_hover_thrust_holds_position() {
        let mut model = lee_model();
        // With a CG offset the hover torque must balance gravity's moment:
        // tau = m g (r_G x e3) at level attitude.
        model.r_g_body_m = Vector3::new(0.01, -0.02, 0.005);
        let tau = model.mass_kg * GRAVITY_M_S2 * model.r_g_body_m.cross(&e3());
        let wrench = Wrench { thrust_n: model.mass_kg * GRAVITY_M_S2, torque_body_nm: tau };
        let mut s = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 5.0), ..Default::default() };
        for _ in 0..60_000 {
            s = step_rigid_body(&model, &s, &wrench, &ExternalWrench::default(), 1e-3);
        }
        // One simulated minute: equilibrium is exact, only rounding drifts.
        assert!((s.position_m - Vector3::new(0.0, 0.0, 5.0)).norm() < 1e-9, "{}", s.position_m);
        assert!(s.omega_body_rad_s.norm() < 1e-12);
    }

    fn momentum_and_energy(model: &RigidBodyModel, s: &RigidBodyState) -> (f64, f64) {
        let h = model.inertia_kg_m2 * s.omega_body_rad_s;
        (h.norm(), 0.5 * s.omega_body_rad_s.dot(&h))
    }

    #[test]
    fn torque_free_rotation_conserves_momentum_norm_and_energy() {
        // (a) Lee's vehicle near its intermediate axis, so it tumbles
        // (Dzhanibekov flips); (b) the F450 inertia spinning fast about no
        // principal axis. Gravity only moves the translation.
        let cases = [
            ("tumble near the intermediate axis", lee_model(), Vector3::new(0.05, 4.0, 0.05)),
            (
                "fast asymmetric spin",
                RigidBodyModel::centred(1.0, [0.006, 0.008, 0.015]),
                Vector3::new(6.0, -8.0, 10.0),
            ),
        ];
        for (name, model, omega0) in cases {
            let mut s = RigidBodyState { omega_body_rad_s: omega0, ..Default::default() };
            let (h0, e0) = momentum_and_energy(&model, &s);
            let hw0 = model.inertia_kg_m2 * omega0;
            let (mut dh, mut de, mut dhw, mut worst_r) = (0.0_f64, 0.0_f64, 0.0_f64, 0.0_f64);
            for _ in 0..60_000 {
                s = step_rigid_body(&model, &s, &Wrench::default(), &ExternalWrench::default(), 1e-3);
                worst_r = worst_r.max(orthonormality_error(&s.world_from_body));
                let (h1, e1) = momentum_and_energy(&model, &s);
                dh = dh.max((h1 - h0).abs() / h0);
                de = de.max((e1 - e0).abs() / e0);
                let hw = s.world_from_body * (model.inertia_kg_m2 * s.omega_body_rad_s);
                dhw = dhw.max((hw - hw0).norm() / hw0.norm());
            }
            eprintln!(
                "torque-free, {name}, one simulated minute at 1 kHz: max relative drift |H| {dh:.2e}, \
                 energy {de:.2e}, world H vector {dhw:.2e}; max |R^T R - I| {worst_r:.2e}"
            );
            // RK4's local error is ~(|Omega| h)^5 ~ 1e-10 per step at 14 rad/s,
            // so 1e-6 relative over a minute has a wide margin yet catches any
            // wrong sign or missing term (those drift by O(1)).
            assert!(dh < 1e-6 && de < 1e-6 && dhw < 1e-6, "{name}");
            assert!(worst_r < 1e-9);
        }
    }

    #[test]
    fn rotation_stays_orthonormal_over_a_long_tumbling_run() {
        let mut model = RigidBodyModel::centred(1.0, [0.006, 0.008, 0.015]);
        model.r_g_body_m = Vector3::new(0.02, 0.02, 0.01);
        let mut s = tumbling_state();
        s.omega_body_rad_s = Vector3::new(8.0, -6.0, 10.0);
        // Free flight with the CG offset: torque-free about the CG, so the
        // tumble stays bounded while coupling every term of the model
        // (thrust at O off the CG would spin the body up without bound).
        let wrench = Wrench::default();
        let mut worst = 0.0_f64;
        for _ in 0..200_000 {
            s = step_rigid_body(&model, &s, &wrench, &ExternalWrench::default(), 1e-3);
            worst = worst.max(orthonormality_error(&s.world_from_body));
        }
        assert!(s.is_finite());
        assert!(worst < 1e-9, "{worst}");
        assert!((s.world_from_body.determinant() - 1.0).abs() < 1e-9);
    }

    #[test]
    fn error_shrinks_at_fourth_order_when_the_step_halves() {
        let mut model = lee_model();
        model.r_g_body_m = Vector3::new(0.01, 0.02, -0.01);
        let wrench = Wrench { thrust_n: 45.0, torque_body_nm: Vector3::new(0.2, -0.1, 0.05) };
        let ext = ExternalWrench { force_world_n: Vector3::new(0.5, -0.3, 0.2), ..Default::default() };
        let start = RigidBodyState { omega_body_rad_s: Vector3::new(1.0, -2.0, 3.0), ..tumbling_state() };
        let run = |dt: f64| {
            let n = (1.0 / dt).round() as usize;
            let mut s = start;
            for _ in 0..n {
                s = step_rigid_body(&model, &s, &wrench, &ext, dt);
            }
            s
        };
        let reference = run(1.0 / 6400.0);
        let err = |s: RigidBodyState| {
            (s.position_m - reference.position_m).norm()
                + (s.velocity_m_s - reference.velocity_m_s).norm()
                + (s.world_from_body - reference.world_from_body).norm()
                + (s.omega_body_rad_s - reference.omega_body_rad_s).norm()
        };
        let e1 = err(run(1.0 / 50.0));
        let e2 = err(run(1.0 / 100.0));
        let e3_ = err(run(1.0 / 200.0));
        let (q1, q2) = (e1 / e2, e2 / e3_);
        eprintln!("RK4 step-halving error ratios: {q1:.2}, {q2:.2}");
        // Fourth order means 16; the asymptotic regime and the finite
        // reference allow +-25 %. A second-order method gives 4.
        assert!((12.0..20.0).contains(&q1) && (12.0..20.0).contains(&q2), "{q1} {q2}");
    }

    #[test]
    fn bad_step_returns_the_state_unchanged() {
        let s = tumbling_state();
        let model = lee_model();
        for dt in [0.0, -1.0, f64::NAN] {
            assert_eq!(step_rigid_body(&model, &s, &Wrench::default(), &ExternalWrench::default(), dt), s);
        }
        // And a rotation about a fixed principal axis integrates to the exact angle.
        let mut s = RigidBodyState { omega_body_rad_s: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
        for _ in 0..1000 {
            s = step_rigid_body(&model, &s, &Wrench::default(), &ExternalWrench::default(), 1e-3);
        }
        // RK4 phase error for w h = 1e-3 over 1000 steps: ~1e-15; 1e-10 margin.
        assert!((s.world_from_body - rotation_about(&Vector3::z(), 1.0)).norm() < 1e-10);
    }

    /// Euler angles and rates of `s`.
    fn euler_and_rates(s: &RigidBodyState) -> (Vector3<f64>, Vector3<f64>) {
        let eta = euler_zyx_from_world_from_body(&s.world_from_body);
        (eta, euler_rates_from_body_rates(&eta, &s.omega_body_rad_s))
    }

    /// `eta''` at `s` measured on the integrated trajectory: the
    /// second-order one-sided difference of the Euler rates over two RK4
    /// steps of `h`.
    fn measured_euler_accel(
        model: &RigidBodyModel,
        s: &RigidBodyState,
        wrench: &Wrench,
        h: f64,
    ) -> Vector3<f64> {
        let ext = ExternalWrench::default();
        let ahead = step_rigid_body(model, s, wrench, &ext, h);
        let (_, r0) = euler_and_rates(s);
        let (_, r1) = euler_and_rates(&ahead);
        let ahead2 = step_rigid_body(model, &ahead, wrench, &ext, h);
        let (_, r2) = euler_and_rates(&ahead2);
        (-3.0 * r0 + 4.0 * r1 - r2) / (2.0 * h)
    }

    #[test]
    fn the_rigid_body_s_euler_accelerations_are_what_the_plant_does() {
        // euler_accel_rigid_body (the ch5 predictor's and the backstepping
        // controller's rigid-body model) against the plant's own
        // trajectory, at a large attitude with fast rates and a torque:
        // agreement to the difference's O(h^2) error (h = 1e-4 s, rates of
        // a few rad/s: about 1e-5 rad/s^2; bound 1e-4).
        let model = RigidBodyModel::centred(0.468, [4.1e-3, 4.1e-3, 8.8e-3]);
        let s = tumbling_state();
        let wrench = Wrench { thrust_n: 5.0, torque_body_nm: Vector3::new(0.02, -0.01, 0.005) };
        let (eta, rates) = euler_and_rates(&s);
        let predicted =
            euler_accel_rigid_body([4.1e-3, 4.1e-3, 8.8e-3], &eta, &rates, &wrench.torque_body_nm);
        let measured = measured_euler_accel(&model, &s, &wrench, 1e-4);
        assert!((predicted - measured).norm() < 1e-4, "{predicted} vs {measured}");
        // And the thesis's (1.3) is not the rigid body there: off by far more.
        let thesis = euler_accel_thesis([4.1e-3, 4.1e-3, 8.8e-3], &rates, &wrench.torque_body_nm);
        assert!((thesis - measured).norm() > 1.0, "{thesis} vs {measured}");
    }

    #[test]
    fn the_thesis_euler_plant_follows_1_3() {
        // RotationModel::ThesisEuler: the plant's Euler accelerations are
        // (1.3)'s, to the same difference error (bound 1e-4 rad/s^2).
        let model = RigidBodyModel {
            rotation: RotationModel::ThesisEuler,
            ..RigidBodyModel::centred(0.468, [4.1e-3, 4.1e-3, 8.8e-3])
        };
        let s = tumbling_state();
        let wrench = Wrench { thrust_n: 5.0, torque_body_nm: Vector3::new(0.02, -0.01, 0.005) };
        let (_, rates) = euler_and_rates(&s);
        let expected = euler_accel_thesis([4.1e-3, 4.1e-3, 8.8e-3], &rates, &wrench.torque_body_nm);
        let measured = measured_euler_accel(&model, &s, &wrench, 1e-4);
        assert!((expected - measured).norm() < 1e-4, "{expected} vs {measured}");
        // Translation is unchanged: v' = -g e3 + R U1 e3 / m.
        let (accel, _) = accelerations(
            &model,
            &s.world_from_body,
            &s.omega_body_rad_s,
            &wrench,
            &ExternalWrench::default(),
        );
        let expected_accel = -GRAVITY_M_S2 * e3() + s.world_from_body * e3() * (5.0 / 0.468);
        assert!((accel - expected_accel).norm() < 1e-12);
    }
}
