//! Controllers (SPEC section 6) behind one trait, so any controller runs with
//! any predictor: each turns a (predicted) state and a reference sample into a
//! thrust and body torque.

pub mod backstepping;

use nalgebra::Vector3;
use teleop_model::dynamics::RigidBodyModel;
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::Time;

/// What a controller has learnt about the vehicle (issue 18): its current
/// mass, inertia and CG estimates (the chapter-4 adaptive law). A
/// model-based predictor takes it, so that it predicts the vehicle the
/// controller believes it flies. (A disturbance observer's estimate is not
/// handed over: it is made from the predictions, and fed back into them it
/// closes an unstable loop; the replay predictor estimates disturbances
/// from the measurements instead.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelEstimate {
    /// Mass, inertia about O, CG offset and translational equation.
    pub model: RigidBodyModel,
}

impl ModelEstimate {
    /// Finite, positive mass and a positive definite inertia: anything else
    /// (an estimate gone wrong) is not worth predicting with.
    pub fn is_usable(&self) -> bool {
        let m = &self.model;
        m.mass_kg.is_finite()
            && m.mass_kg > 0.0
            && m.inertia_kg_m2.iter().all(|v| v.is_finite())
            && m.inertia_kg_m2.cholesky().is_some()
            && m.r_g_body_m.iter().all(|v| v.is_finite())
    }
}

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

    /// The controller's current model of the vehicle, after the latest
    /// `command`; `None` (the default) when it has none beyond the nominal.
    fn model_estimate(&self) -> Option<ModelEstimate> {
        None
    }

    /// Short stable name, as used in scenario files and reports.
    fn name(&self) -> &'static str;
}

pub mod adaptive;
pub mod finite_time;
pub mod geometric;
pub mod geometric_common;
pub mod predictor_feedback;
