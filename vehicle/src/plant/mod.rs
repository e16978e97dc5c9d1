//! The simulated plant (SPEC section 4): rigid-body dynamics, disturbances,
//! actuation, sensors and the ground plane.

pub mod actuation;
pub mod disturbance;
pub mod dynamics;
pub mod sensor;
pub mod sim;
