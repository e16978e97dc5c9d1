//! Controllers (SPEC section 6) behind one trait, so any controller runs with
//! any predictor: each turns a (predicted) state and a reference sample into a
//! thrust and body torque.

pub mod backstepping;

use nalgebra::Vector3;
use teleop_protocol::Time;
use teleop_vehicle::{RigidBodyState, Wrench};

/// The reference at one instant, analytic up to the derivatives the
/// controllers need (world frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReferenceSample {
    pub position_m: Vector3<f64>,
    pub velocity_m_s: Vector3<f64>,
    pub acceleration_m_s2: Vector3<f64>,
    pub jerk_m_s3: Vector3<f64>,
    /// Desired heading `psi_d`; geometric controllers take `b1d` from it.
    pub yaw_rad: f64,
    pub yaw_rate_rad_s: f64,
    pub yaw_accel_rad_s2: f64,
}

impl ReferenceSample {
    /// Hold still at `position_m` facing `yaw_rad`.
    pub fn hover(position_m: Vector3<f64>, yaw_rad: f64) -> ReferenceSample {
        ReferenceSample {
            position_m,
            velocity_m_s: Vector3::zeros(),
            acceleration_m_s2: Vector3::zeros(),
            jerk_m_s3: Vector3::zeros(),
            yaw_rad,
            yaw_rate_rad_s: 0.0,
            yaw_accel_rad_s2: 0.0,
        }
    }
}

/// A flight controller: a sans-I/O core stepped by the ground station.
pub trait Controller: Send {
    /// The wrench to apply at time `t` (ground clock; the command's apply
    /// time), given the state estimate for that time. Called once per control
    /// period with non-decreasing `t`; controllers with internal filters or
    /// observers integrate them over the time since the previous call. Must
    /// return finite values for any finite input.
    fn command(&mut self, t: Time, state: &RigidBodyState, reference: &ReferenceSample) -> Wrench;

    /// Short stable name, as used in scenario files and reports.
    fn name(&self) -> &'static str;
}

pub mod adaptive;
pub mod finite_time;
pub mod geometric;
pub mod geometric_common;
pub mod predictor_feedback;
