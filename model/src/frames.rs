//! Frames and rotation helpers (SPEC section 1): the one place where the
//! project's conventions are written down in code. World z up, `e3 = [0,0,1]`,
//! gravity `-g e3`; body x forward, y left, z up; `R = world_from_body`.

use nalgebra::{Matrix3, Quaternion, Rotation3, UnitQuaternion, Vector3};

/// Standard gravity used by every model and controller (SPEC section 1).
pub const GRAVITY_M_S2: f64 = 9.81;

/// `e3`, the world (and body) z axis.
pub fn e3() -> Vector3<f64> {
    Vector3::z()
}

/// `hat(w)`: the skew matrix with `hat(w) y = w x y`.
pub fn hat(w: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -w.z, w.y, w.z, 0.0, -w.x, -w.y, w.x, 0.0)
}

/// `vee`, the inverse of [`hat`] (reads the skew part of any matrix).
pub fn vee(m: &Matrix3<f64>) -> Vector3<f64> {
    Vector3::new(m[(2, 1)], m[(0, 2)], m[(1, 0)])
}

/// Wraps an angle to (-pi, pi] (SPEC section 1: yaw differences always wrapped).
pub fn wrap_angle_rad(angle: f64) -> f64 {
    use std::f64::consts::PI;
    let wrapped = (angle + PI).rem_euclid(2.0 * PI) - PI;
    if wrapped <= -PI {
        wrapped + 2.0 * PI
    } else {
        wrapped
    }
}

/// ZYX Euler angles `[phi, theta, psi]` (roll, pitch, yaw), the Chapter 5
/// parametrisation: `R = Rz(psi) Ry(theta) Rx(phi)` (the matrix under (1.1),
/// with its (2,3) entry corrected as SPEC section 1 says).
pub fn world_from_body_from_euler_zyx(euler_rad: &Vector3<f64>) -> Matrix3<f64> {
    let (sphi, cphi) = euler_rad.x.sin_cos();
    let (sth, cth) = euler_rad.y.sin_cos();
    let (spsi, cpsi) = euler_rad.z.sin_cos();
    Matrix3::new(
        cpsi * cth,
        cpsi * sth * sphi - spsi * cphi,
        cpsi * sth * cphi + spsi * sphi,
        spsi * cth,
        spsi * sth * sphi + cpsi * cphi,
        spsi * sth * cphi - cpsi * sphi,
        -sth,
        cth * sphi,
        cth * cphi,
    )
}

/// Inverse of [`world_from_body_from_euler_zyx`], with `theta` in
/// [-pi/2, pi/2] and `phi, psi` in (-pi, pi].
pub fn euler_zyx_from_world_from_body(r: &Matrix3<f64>) -> Vector3<f64> {
    let theta = (-r[(2, 0)]).clamp(-1.0, 1.0).asin();
    let phi = r[(2, 1)].atan2(r[(2, 2)]);
    let psi = r[(1, 0)].atan2(r[(0, 0)]);
    Vector3::new(phi, theta, psi)
}

/// Euler-angle rates `[phi', theta', psi']` from the body angular velocity:
/// `eta' = W(eta)^-1 Omega` for ZYX angles. Singular at `theta = +-pi/2`;
/// `cos(theta)` is kept away from zero so the result stays finite.
pub fn euler_rates_from_body_rates(euler_rad: &Vector3<f64>, omega_body: &Vector3<f64>) -> Vector3<f64> {
    RollPitchTrig::of(euler_rad).euler_rates_from_body_rates(omega_body)
}

/// Body angular velocity from ZYX Euler-angle rates: `Omega = W(eta) eta'`.
pub fn body_rates_from_euler_rates(euler_rad: &Vector3<f64>, euler_rates: &Vector3<f64>) -> Vector3<f64> {
    RollPitchTrig::of(euler_rad).body_rates_from_euler_rates(euler_rates)
}

/// The sines and cosines of the roll and pitch of ZYX angles, computed once
/// for the maps between Euler-angle rates and body rates (`W(eta)`, its
/// inverse and its derivative), which a model evaluates together several
/// times a step. Each map gives the same bits as from the angles.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RollPitchTrig {
    pub sin_phi: f64,
    pub cos_phi: f64,
    pub sin_theta: f64,
    pub cos_theta: f64,
}

impl RollPitchTrig {
    pub fn of(euler_rad: &Vector3<f64>) -> RollPitchTrig {
        let (sin_phi, cos_phi) = euler_rad.x.sin_cos();
        let (sin_theta, cos_theta) = euler_rad.y.sin_cos();
        RollPitchTrig { sin_phi, cos_phi, sin_theta, cos_theta }
    }

    /// [`euler_rates_from_body_rates`].
    pub fn euler_rates_from_body_rates(&self, omega_body: &Vector3<f64>) -> Vector3<f64> {
        let (sphi, cphi) = (self.sin_phi, self.cos_phi);
        let cth = guard_away_from_zero(self.cos_theta, 1e-6);
        let tth = self.sin_theta / cth;
        let (p, q, r) = (omega_body.x, omega_body.y, omega_body.z);
        Vector3::new(p + sphi * tth * q + cphi * tth * r, cphi * q - sphi * r, (sphi * q + cphi * r) / cth)
    }

    /// [`body_rates_from_euler_rates`].
    pub fn body_rates_from_euler_rates(&self, euler_rates: &Vector3<f64>) -> Vector3<f64> {
        let (sphi, cphi, sth, cth) = (self.sin_phi, self.cos_phi, self.sin_theta, self.cos_theta);
        let (dphi, dth, dpsi) = (euler_rates.x, euler_rates.y, euler_rates.z);
        Vector3::new(dphi - sth * dpsi, cphi * dth + sphi * cth * dpsi, -sphi * dth + cphi * cth * dpsi)
    }
}

/// `value` with its magnitude kept at least `min_abs`, sign preserved
/// (zero maps to `+min_abs`).
pub fn guard_away_from_zero(value: f64, min_abs: f64) -> f64 {
    if value.abs() >= min_abs {
        value
    } else if value < 0.0 {
        -min_abs
    } else {
        min_abs
    }
}

/// Unit quaternion `[w, x, y, z]` (the wire layout) from a rotation matrix.
pub fn wxyz_from_world_from_body(r: &Matrix3<f64>) -> [f64; 4] {
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r));
    [q.w, q.i, q.j, q.k]
}

/// Rotation matrix from a `[w, x, y, z]` quaternion (normalised first; a zero
/// quaternion gives the identity).
pub fn world_from_body_from_wxyz(wxyz: &[f64; 4]) -> Matrix3<f64> {
    let q = Quaternion::new(wxyz[0], wxyz[1], wxyz[2], wxyz[3]);
    if q.norm() < 1e-12 {
        return Matrix3::identity();
    }
    UnitQuaternion::from_quaternion(q).to_rotation_matrix().into_inner()
}

/// The closest rotation to `m` (polar decomposition via SVD), used to keep an
/// integrated `R` on SO(3).
pub fn project_to_so3(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Matrix3::identity();
    };
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    u * d * v_t
}

/// The closest rotation to `m` for an `m` near SO(3), such as an `R` just
/// integrated over one step: Bjorck-Bowie iterations
/// `X <- X (I - (X^T X - I) / 2)`, which converge quadratically to the same
/// polar factor as [`project_to_so3`], stopped once `X^T X` is the identity
/// to 1e-15 (one or two iterations after a step). An `m` far from SO(3)
/// (`|X^T X - I|` above 0.1, or a reflection) goes through the SVD. A tenth
/// of the SVD's cost, and equal to it to rounding (1e-15).
pub fn reorthonormalize(m: &Matrix3<f64>) -> Matrix3<f64> {
    let mut x = *m;
    for _ in 0..4 {
        let err = x.transpose() * x - Matrix3::identity();
        let size = err.amax();
        if size.is_nan() || size > 0.1 || x.determinant() <= 0.0 {
            return project_to_so3(m);
        }
        if size < 1e-15 {
            break;
        }
        x -= 0.5 * x * err;
    }
    x
}

/// Rotation by `angle_rad` about a unit axis, as a matrix (Rodrigues).
pub fn rotation_about(axis: &Vector3<f64>, angle_rad: f64) -> Matrix3<f64> {
    Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(*axis), angle_rad).into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hat_is_the_cross_product_and_vee_inverts_it() {
        let w = Vector3::new(0.3, -1.2, 2.5);
        let y = Vector3::new(-0.7, 0.4, 1.1);
        assert!((hat(&w) * y - w.cross(&y)).norm() < 1e-15);
        assert!((vee(&hat(&w)) - w).norm() < 1e-15);
    }

    #[test]
    fn euler_zyx_round_trips_and_matches_the_corrected_matrix() {
        let eta = Vector3::new(0.4, -0.3, 2.9);
        let r = world_from_body_from_euler_zyx(&eta);
        let expected = rotation_about(&Vector3::z(), eta.z)
            * rotation_about(&Vector3::y(), eta.y)
            * rotation_about(&Vector3::x(), eta.x);
        assert!((r - expected).norm() < 1e-14);
        assert!((euler_zyx_from_world_from_body(&r) - eta).norm() < 1e-12);
        // The (2,3) entry (row 2, column 3, 1-based) SPEC section 1 corrects.
        let (sphi, cphi) = eta.x.sin_cos();
        let (spsi, cpsi) = eta.z.sin_cos();
        assert!((r[(1, 2)] - (spsi * eta.y.sin() * cphi - cpsi * sphi)).abs() < 1e-15);
    }

    #[test]
    fn euler_rates_invert_body_rates() {
        let eta = Vector3::new(0.2, 0.5, -1.0);
        let omega = Vector3::new(0.3, -0.8, 1.7);
        let rates = euler_rates_from_body_rates(&eta, &omega);
        assert!((body_rates_from_euler_rates(&eta, &rates) - omega).norm() < 1e-12);
    }

    #[test]
    fn wrap_angle_lands_in_the_half_open_interval() {
        use std::f64::consts::PI;
        assert!((wrap_angle_rad(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_angle_rad(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle_rad(0.5 + 4.0 * PI) - 0.5).abs() < 1e-12);
    }

    #[test]
    fn quaternion_round_trip_and_projection() {
        let r = world_from_body_from_euler_zyx(&Vector3::new(0.1, 0.2, 0.3));
        let back = world_from_body_from_wxyz(&wxyz_from_world_from_body(&r));
        assert!((back - r).norm() < 1e-12);
        let perturbed = r + Matrix3::repeat(1e-4);
        let p = project_to_so3(&perturbed);
        assert!((p.transpose() * p - Matrix3::identity()).norm() < 1e-12);
        assert!((p.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn reorthonormalize_agrees_with_the_svd_projection() {
        let r = world_from_body_from_euler_zyx(&Vector3::new(0.7, -1.2, 2.9));
        // Near SO(3), as after an integration step (1e-9), and farther
        // (1e-3, 0.05): the same polar factor to rounding (1e-14).
        for (k, size) in [1e-9, 1e-3, 0.05].into_iter().enumerate() {
            let noise = Matrix3::from_fn(|i, j| size * (((3 * i + j + k) as f64) * 1.7).sin());
            let m = r + noise;
            let fast = reorthonormalize(&m);
            assert!((fast - project_to_so3(&m)).amax() < 1e-14, "{size}: {fast} {}", project_to_so3(&m));
            assert!((fast.transpose() * fast - Matrix3::identity()).amax() < 1e-15);
        }
        // Far from it, and a reflection: the SVD's answer itself.
        let far = r * 1.5;
        assert_eq!(reorthonormalize(&far), project_to_so3(&far));
        let reflected = -r;
        assert_eq!(reorthonormalize(&reflected), project_to_so3(&reflected));
    }
}
