//! The simulated plant (SPEC section 4): rigid-body dynamics, disturbances,
//! actuation, sensors and the ground plane.

pub mod disturbance;
pub mod sensor;
pub mod sim;

/// The rigid-body dynamics and the actuation (the "+" rotor layout) are
/// the shared model's (`teleop_model`).
pub use teleop_model::{actuation, dynamics};
