//! The vehicle side (SPEC sections 1, 3, 4): frames, the simulated plant, the
//! motor-level loop with its jitter buffer and failsafe, and plant backends.

pub mod frames;
pub mod plant;
pub mod state;

pub use state::{RigidBodyState, Wrench};
