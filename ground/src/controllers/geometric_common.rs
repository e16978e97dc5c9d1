//! Pieces shared by the geometric controllers of chapters 3, 4, 6 and 7:
//! the left attitude errors of section 3.3.1, the desired attitude of
//! section 3.4.1 and the first-order command filter of chapter 4 that
//! supplies `Omega_d` and `Omega_d'`.

use nalgebra::{Matrix3, Vector3};
use teleop_model::frames::vee;
use teleop_protocol::Time;

pub use crate::error::ConfigError;

/// Norms below this are treated as zero when normalising (guards against
/// division by zero for any finite input).
pub(crate) const NORM_FLOOR: f64 = 1e-9;

/// Checks every entry of `values` is finite and strictly positive.
pub(crate) fn check_positive(field: &str, values: &[f64]) -> Result<(), ConfigError> {
    for (i, v) in values.iter().enumerate() {
        if !(v.is_finite() && *v > 0.0) {
            let name = if values.len() == 1 { field.to_string() } else { format!("{field}[{i}]") };
            return Err(ConfigError::invalid(name, format!("must be finite and > 0, got {v}")));
        }
    }
    Ok(())
}

/// Checks every entry of `values` is finite and `>= 0`.
pub(crate) fn check_non_negative(field: &str, values: &[f64]) -> Result<(), ConfigError> {
    for (i, v) in values.iter().enumerate() {
        if !(v.is_finite() && *v >= 0.0) {
            let name = if values.len() == 1 { field.to_string() } else { format!("{field}[{i}]") };
            return Err(ConfigError::invalid(name, format!("must be finite and >= 0, got {v}")));
        }
    }
    Ok(())
}

/// `diag(d)`.
pub fn diag(d: &[f64; 3]) -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::from(*d))
}

/// `skew(A) = (A - A^T) / 2`.
pub fn skew(a: &Matrix3<f64>) -> Matrix3<f64> {
    (a - a.transpose()) * 0.5
}

/// The left attitude error of section 3.3.1 for `R_e = R R_d^T`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeError {
    /// `e_R = vee(skew(K R_e))` (world-frame axis; enters torques as `R_d^T e_R`).
    pub e_r: Vector3<f64>,
    /// `Psi = tr(K (I - R_e)) / 2`, the configuration error function.
    pub psi: f64,
    /// `E(K, R_e) = (tr(K R_e) I - R_e^T K) R_d / 2`, so that `e_R' = E e_Omega`.
    pub e_matrix: Matrix3<f64>,
}

/// Left attitude error between `world_from_body` and `world_from_desired`
/// with the diagonal weight `k_diag` (section 3.3.1, properties (2) and (4)).
pub fn attitude_error(
    world_from_body: &Matrix3<f64>,
    world_from_desired: &Matrix3<f64>,
    k_diag: &[f64; 3],
) -> AttitudeError {
    let k = diag(k_diag);
    let r_e = world_from_body * world_from_desired.transpose();
    let k_re = k * r_e;
    let e_r = vee(&skew(&k_re));
    let psi = 0.5 * (k - k_re).trace();
    let e_matrix = 0.5 * (Matrix3::identity() * k_re.trace() - r_e.transpose() * k) * world_from_desired;
    AttitudeError { e_r, psi, e_matrix }
}

/// The heading `b1d` of section 3.4.1 from a yaw angle (world frame).
pub fn heading_from_yaw(yaw_rad: f64) -> Vector3<f64> {
    let (s, c) = yaw_rad.sin_cos();
    Vector3::new(c, s, 0.0)
}

/// `R_d = [b2d x b3d, b2d, b3d]` with `b3d = f_c / |f_c|` and
/// `b2d = b3d x b1d / |b3d x b1d|` (section 3.4.1). Degenerate cases are
/// guarded so any finite input yields a rotation: `|f_c| ~ 0` takes
/// `b3d = e3`, and `b1d` parallel to `b3d` falls back to `fallback_b1`
/// (the current body x axis), then to the world x / y axes.
pub fn desired_attitude(
    force_world_n: &Vector3<f64>,
    b1d: &Vector3<f64>,
    fallback_b1: &Vector3<f64>,
) -> Matrix3<f64> {
    let norm = force_world_n.norm();
    let b3d = if norm.is_finite() && norm > NORM_FLOOR { force_world_n / norm } else { Vector3::z() };
    let candidates = [*b1d, *fallback_b1, Vector3::x(), Vector3::y()];
    let mut b2d = Vector3::y();
    for c in candidates.iter() {
        let cross = b3d.cross(c);
        let n = cross.norm();
        if n.is_finite() && n > 1e-6 {
            b2d = cross / n;
            break;
        }
    }
    let b1 = b2d.cross(&b3d);
    Matrix3::from_columns(&[b1, b2d, b3d])
}

/// The desired attitude motion fed to an attitude law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTarget {
    /// `R_d`.
    pub world_from_desired: Matrix3<f64>,
    /// `Omega_d`, body frame of `R_d`, rad/s.
    pub omega_d_rad_s: Vector3<f64>,
    /// `Omega_d'`, rad/s^2.
    pub omega_d_dot_rad_s2: Vector3<f64>,
}

impl AttitudeTarget {
    /// A constant desired attitude.
    pub fn fixed(world_from_desired: Matrix3<f64>) -> AttitudeTarget {
        AttitudeTarget {
            world_from_desired,
            omega_d_rad_s: Vector3::zeros(),
            omega_d_dot_rad_s2: Vector3::zeros(),
        }
    }
}

/// The first-order command filter of chapter 4 ("Desired angular
/// velocity"): each column of `R_d` is tracked by `b_c' = -T (b_c - b_d)`,
/// `Omega_d = vee(R_d^T R_d')` with `R_d' = -T (R_c - R_d)`, and
/// `Omega_dc' = -T (Omega_dc - Omega_d)` gives `Omega_d' = Omega_dc'`.
/// Each filter is advanced with the exact solution for its input
/// interpolated linearly between calls, so any step is stable and a
/// constant-rate input gives its exact rate after the transient.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandFilter {
    rate_per_s: [f64; 3],
    /// The filter at the previous call.
    state: Option<FilterState>,
}

/// `(R_c, R_d target, Omega_dc, Omega_d)` at one call.
type FilterState = (Matrix3<f64>, Matrix3<f64>, Vector3<f64>, Vector3<f64>);

/// One first-order filter `y' = -a (y - u)` over `dt` with `u` linear from
/// `u0` to `u1`: returns `y(dt)`.
fn foh_step(y0: f64, u0: f64, u1: f64, a: f64, dt: f64) -> f64 {
    if dt <= 0.0 {
        return y0;
    }
    let lag = (u1 - u0) / (dt * a);
    let decay = (-a * dt).exp();
    u1 - lag + (y0 - u0 + lag) * decay
}

impl CommandFilter {
    /// `rate_per_s` is the diagonal of `T_bar` (1/s).
    pub fn new(rate_per_s: [f64; 3]) -> CommandFilter {
        CommandFilter { rate_per_s, state: None }
    }

    /// Advances the filter by `dt_s` with the new target `R_d` and returns
    /// the target with its filtered `Omega_d`, `Omega_d'`. The first call
    /// starts at rest on the target (`Omega_d = Omega_d' = 0`).
    pub fn update(&mut self, dt_s: f64, world_from_desired: &Matrix3<f64>) -> AttitudeTarget {
        let r_d = *world_from_desired;
        let Some((r_c0, r_d0, w_c0, w_d0)) = self.state else {
            self.state = Some((r_d, r_d, Vector3::zeros(), Vector3::zeros()));
            return AttitudeTarget::fixed(r_d);
        };
        let dt = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
        if dt == 0.0 {
            return AttitudeTarget {
                world_from_desired: r_d,
                omega_d_rad_s: w_d0,
                omega_d_dot_rad_s2: Vector3::from_fn(|i, _| -self.rate_per_s[i] * (w_c0[i] - w_d0[i])),
            };
        }
        // Row i of every column uses the rate t_i of T_bar = diag(t1, t2, t3).
        let mut r_c = r_c0;
        let mut r_d_dot = Matrix3::zeros();
        for i in 0..3 {
            let a = self.rate_per_s[i];
            for j in 0..3 {
                r_c[(i, j)] = foh_step(r_c0[(i, j)], r_d0[(i, j)], r_d[(i, j)], a, dt);
                r_d_dot[(i, j)] = -a * (r_c[(i, j)] - r_d[(i, j)]);
            }
        }
        let omega_d = finite_or_zero(vee(&skew(&(r_d.transpose() * r_d_dot))));
        let mut w_c = w_c0;
        let mut omega_d_dot = Vector3::zeros();
        for i in 0..3 {
            let a = self.rate_per_s[i];
            w_c[i] = foh_step(w_c0[i], w_d0[i], omega_d[i], a, dt);
            omega_d_dot[i] = -a * (w_c[i] - omega_d[i]);
        }
        let omega_d_dot = finite_or_zero(omega_d_dot);
        if r_c.iter().all(|v| v.is_finite()) && w_c.iter().all(|v| v.is_finite()) {
            self.state = Some((r_c, r_d, w_c, omega_d));
        } else {
            self.state = Some((r_d, r_d, Vector3::zeros(), Vector3::zeros()));
        }
        AttitudeTarget { world_from_desired: r_d, omega_d_rad_s: omega_d, omega_d_dot_rad_s2: omega_d_dot }
    }
}

/// Seconds elapsed since `prev` (zero on the first call, for a clock that
/// goes backwards, or for a non-finite result).
pub(crate) fn elapsed_s(prev: Option<Time>, now: Time) -> f64 {
    match prev {
        Some(p) if now > p => (now - p).as_secs_f64(),
        _ => 0.0,
    }
}

/// `v` if finite, else zero: keeps outputs finite for any finite input.
pub(crate) fn finite_or_zero(v: Vector3<f64>) -> Vector3<f64> {
    if v.iter().all(|x| x.is_finite()) {
        v
    } else {
        Vector3::zeros()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_model::frames::rotation_about;

    #[test]
    fn attitude_error_is_zero_at_the_target_and_psi_matches_the_angle() {
        let r_d = rotation_about(&Vector3::new(0.2, -0.5, 1.0), 0.7);
        let e = attitude_error(&r_d, &r_d, &[10.0, 10.0, 10.0]);
        assert!(e.e_r.norm() < 1e-12);
        assert!(e.psi.abs() < 1e-12);
        // With K = k I, Psi = k (1 - cos(theta)) and |e_R| = k sin(theta)
        // for a rotation error of theta (rounding-level tolerance).
        let theta = 0.4;
        let r = rotation_about(&Vector3::x(), theta) * r_d;
        let e = attitude_error(&r, &r_d, &[2.0, 2.0, 2.0]);
        assert!((e.psi - 2.0 * (1.0 - theta.cos())).abs() < 1e-12);
        assert!((e.e_r.norm() - 2.0 * theta.sin()).abs() < 1e-12);
    }

    #[test]
    fn e_matrix_predicts_the_error_rate() {
        // e_R' = E e_Omega with R' = R hat(Omega), R_d' = R_d hat(Omega_d):
        // compare with a central finite difference (h = 1e-6, error O(h^2)).
        let k = [1.0, 2.0, 3.0];
        let r0 = rotation_about(&Vector3::new(1.0, 0.3, -0.2), 0.9);
        let rd0 = rotation_about(&Vector3::new(-0.4, 1.0, 0.5), 0.3);
        let w = Vector3::new(0.3, -0.8, 0.5);
        let wd = Vector3::new(-0.2, 0.1, 0.4);
        let h = 1e-6;
        let at = |s: f64| {
            let r = r0 * rotation_about(&w, w.norm() * s);
            let rd = rd0 * rotation_about(&wd, wd.norm() * s);
            attitude_error(&r, &rd, &k).e_r
        };
        let fd = (at(h) - at(-h)) / (2.0 * h);
        let e = attitude_error(&r0, &rd0, &k);
        assert!((fd - e.e_matrix * (w - wd)).norm() < 1e-8, "{fd} vs {}", e.e_matrix * (w - wd));
    }

    #[test]
    fn desired_attitude_is_a_rotation_even_when_degenerate() {
        for (f, b1) in [
            (Vector3::new(1.0, 2.0, 30.0), heading_from_yaw(0.3)),
            (Vector3::zeros(), heading_from_yaw(0.0)),
            (Vector3::new(5.0, 0.0, 0.0), Vector3::x()),
        ] {
            let r = desired_attitude(&f, &b1, &Vector3::x());
            assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-12);
            assert!((r.determinant() - 1.0).abs() < 1e-12);
        }
        let r = desired_attitude(&Vector3::new(0.0, 0.0, 9.0), &heading_from_yaw(0.5), &Vector3::x());
        assert!((r - rotation_about(&Vector3::z(), 0.5)).norm() < 1e-12);
    }

    #[test]
    fn command_filter_recovers_a_constant_rate() {
        // R_d rotating at a constant body rate w: after the filter transient
        // (T = 50, so exp(-50 * 1 s) ~ 0) Omega_d must match w up to the
        // filter's sinusoidal gain error (w/T)^2/2 ~ 5e-5 relative; 1e-4 rad/s.
        let w = Vector3::new(0.1, -0.3, 0.4);
        let mut f = CommandFilter::new([50.0; 3]);
        let dt = 1e-3;
        let mut last = AttitudeTarget::fixed(Matrix3::identity());
        for k in 0..1000 {
            let rd = rotation_about(&w, w.norm() * k as f64 * dt);
            last = f.update(dt, &rd);
        }
        assert!((last.omega_d_rad_s - w).norm() < 1e-4, "{}", last.omega_d_rad_s);
        assert!(last.omega_d_dot_rad_s2.norm() < 1e-2);
    }
}
