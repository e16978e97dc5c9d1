//! The one place where the project's frames (world ENU-like z up, body
//! FLU: x forward, y left, z up; SPEC section 1) meet PX4's (local NED,
//! body FRD). World: `x_ned = y_enu`, `y_ned = x_enu`, `z_ned = -z_enu`
//! (project x is east, y north). Body: `x_frd = x_flu`, `y_frd = -y_flu`,
//! `z_frd = -z_flu`. Both maps are their own inverses.

use nalgebra::{Matrix3, Vector3};
use teleop_model::frames::{world_from_body_from_wxyz, wxyz_from_world_from_body};

/// `T_w`: ENU vector to NED vector (symmetric, its own inverse).
fn ned_from_enu() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

/// `T_b`: FLU vector to FRD vector (its own inverse).
fn frd_from_flu() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// A world-frame vector (position, velocity) from ENU to NED.
pub fn ned_from_enu_vector(v_enu: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_enu.y, v_enu.x, -v_enu.z)
}

/// A world-frame vector from NED to ENU.
pub fn enu_from_ned_vector(v_ned: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_ned.y, v_ned.x, -v_ned.z)
}

/// A body-frame vector (rates, torques) from FLU to FRD.
pub fn frd_from_flu_vector(v_flu: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_flu.x, -v_flu.y, -v_flu.z)
}

/// A body-frame vector from FRD to FLU.
pub fn flu_from_frd_vector(v_frd: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_frd.x, -v_frd.y, -v_frd.z)
}

/// `R_ned_frd = T_w R_enu_flu T_b`.
pub fn ned_from_frd(world_from_body: &Matrix3<f64>) -> Matrix3<f64> {
    ned_from_enu() * world_from_body * frd_from_flu()
}

/// `R_enu_flu = T_w R_ned_frd T_b` (both maps are involutions).
pub fn world_from_body_from_ned_frd(ned_from_frd: &Matrix3<f64>) -> Matrix3<f64> {
    ned_from_enu() * ned_from_frd * frd_from_flu()
}

/// PX4 attitude quaternion `[w, x, y, z]` (FRD body to NED) from `world_from_body`.
pub fn px4_wxyz_from_world_from_body(world_from_body: &Matrix3<f64>) -> [f64; 4] {
    wxyz_from_world_from_body(&ned_from_frd(world_from_body))
}

/// `world_from_body` from a PX4 attitude quaternion (normalised first).
pub fn world_from_body_from_px4_wxyz(q_wxyz: &[f64; 4]) -> Matrix3<f64> {
    world_from_body_from_ned_frd(&world_from_body_from_wxyz(q_wxyz))
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_model::frames::{euler_zyx_from_world_from_body, world_from_body_from_euler_zyx};

    #[test]
    fn vectors_and_attitudes_round_trip() {
        let v = Vector3::new(1.5, -2.0, 3.25);
        // Pure permutations and sign flips: exact.
        assert_eq!(enu_from_ned_vector(&ned_from_enu_vector(&v)), v);
        assert_eq!(flu_from_frd_vector(&frd_from_flu_vector(&v)), v);
        let r = world_from_body_from_euler_zyx(&Vector3::new(0.3, -0.4, 2.1));
        let back = world_from_body_from_px4_wxyz(&px4_wxyz_from_world_from_body(&r));
        // Quaternion extraction and normalisation: round-off only.
        assert!((back - r).norm() < 1e-12);
        let ned = ned_from_frd(&r);
        assert!((ned.transpose() * ned - Matrix3::identity()).norm() < 1e-12);
        assert!((ned.determinant() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn known_attitudes_map_as_px4_reads_them() {
        // Level, nose along world +x (east): PX4 yaw is +90 deg (east of north).
        let ned = ned_from_frd(&Matrix3::identity());
        let e = euler_zyx_from_world_from_body(&ned);
        assert!((e - Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2)).norm() < 1e-12);
        // A positive rotation about +y (left) tips the nose down; PX4's pitch
        // (about y right, nose up positive) is then the negative of ours.
        let r = world_from_body_from_euler_zyx(&Vector3::new(0.0, 0.2, 0.0));
        let e = euler_zyx_from_world_from_body(&ned_from_frd(&r));
        assert!((e.y + 0.2).abs() < 1e-12);
        // Thrust along +b3 (up) is along -z_frd, which points up in NED (-z).
        let b3_ned = ned_from_frd(&r) * Vector3::new(0.0, 0.0, -1.0);
        assert!((b3_ned - ned_from_enu_vector(&(r * Vector3::z()))).norm() < 1e-12);
        // A yaw rate about +z up is a negative yaw rate about z down.
        assert_eq!(frd_from_flu_vector(&Vector3::new(0.1, 0.2, 0.3)), Vector3::new(0.1, -0.2, -0.3));
    }
}
