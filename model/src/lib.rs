//! teleop-model: the one description of a quadrotor that the ground and the
//! vehicle share (SPEC sections 1 and 4): frames and rotations, the
//! rigid-body state and wrench, the physical parameters and presets, the
//! actuation with the "+" rotor layout (one place: the mixer's forward
//! model, from which the Pixhawk's actuator limits are derived too), and
//! the rigid-body dynamics with their integrators. The ground's predictors and
//! controllers use it to model the vehicle; the vehicle's plant simulates
//! it. No I/O, no clock: time steps are arguments.

pub mod actuation;
pub mod dynamics;
pub mod error;
pub mod frames;
pub mod idle;
pub mod params;
pub mod state;

pub use dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel, RotationModel, TranslationModel};
pub use error::ConfigError;
pub use idle::IdleHold;
pub use params::{ParamOverrides, Preset, VehicleParams};
pub use state::{RigidBodyState, Wrench};
