//! The rigid-body state shared by the plant, the predictors and the
//! controllers, and its conversion to and from the wire [`State`].

use crate::frames::{world_from_body_from_wxyz, wxyz_from_world_from_body};
use nalgebra::{Matrix3, Vector3};
use teleop_protocol::State;

/// State of the geometric centre O (SPEC section 4), world frame unless named.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidBodyState {
    pub position_m: Vector3<f64>,
    pub velocity_m_s: Vector3<f64>,
    /// `R`, body to world.
    pub world_from_body: Matrix3<f64>,
    /// `Omega`, body frame.
    pub omega_body_rad_s: Vector3<f64>,
}

impl Default for RigidBodyState {
    fn default() -> Self {
        RigidBodyState {
            position_m: Vector3::zeros(),
            velocity_m_s: Vector3::zeros(),
            world_from_body: Matrix3::identity(),
            omega_body_rad_s: Vector3::zeros(),
        }
    }
}

impl RigidBodyState {
    /// The kinematic part of a wire state packet.
    pub fn from_wire(state: &State) -> RigidBodyState {
        RigidBodyState {
            position_m: Vector3::from(state.position_m),
            velocity_m_s: Vector3::from(state.velocity_m_s),
            world_from_body: world_from_body_from_wxyz(&state.world_from_body_wxyz),
            omega_body_rad_s: Vector3::from(state.omega_body_rad_s),
        }
    }

    /// `[position, velocity, quaternion wxyz, omega]` for a wire packet.
    pub fn to_wire_arrays(&self) -> ([f64; 3], [f64; 3], [f64; 4], [f64; 3]) {
        (
            self.position_m.into(),
            self.velocity_m_s.into(),
            wxyz_from_world_from_body(&self.world_from_body),
            self.omega_body_rad_s.into(),
        )
    }

    pub fn is_finite(&self) -> bool {
        self.position_m.iter().all(|v| v.is_finite())
            && self.velocity_m_s.iter().all(|v| v.is_finite())
            && self.world_from_body.iter().all(|v| v.is_finite())
            && self.omega_body_rad_s.iter().all(|v| v.is_finite())
    }
}

/// Collective thrust along `+b3` and body torque about O: what controllers
/// output and plants take (`ideal` actuation applies it exactly).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Wrench {
    pub thrust_n: f64,
    pub torque_body_nm: Vector3<f64>,
}

impl Wrench {
    pub fn is_finite(&self) -> bool {
        self.thrust_n.is_finite() && self.torque_body_nm.iter().all(|v| v.is_finite())
    }
}
