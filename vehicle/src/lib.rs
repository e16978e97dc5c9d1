//! The vehicle side (SPEC sections 1, 3, 4): the simulated plant, the
//! motor-level loop with its jitter buffer and failsafe, and the plant
//! backend trait (the Pixhawk backend is `teleop_pixhawk`'s; its settings
//! are here, in [`pixhawk_config`]).
//! The model it simulates (frames, state, parameters, dynamics) is
//! `teleop_model`'s, re-exported here under its old paths.

pub mod backend;
pub mod clock;
pub mod config;
pub mod error;
pub mod jitter_buffer;
pub mod motor_loop;
pub mod pixhawk_config;
pub mod plant;

pub use teleop_model::{frames, params, state, IdleHold};

pub use backend::{sim_plant, ActuationReport, BackendInfo, PlantBackend, PlantFactory, PlantInput};
pub use clock::SimClock;
pub use config::{
    ActuationConfig, ActuationKind, DisturbanceConfig, FailsafeConfig, InitialStateConfig, VehicleConfig,
};
pub use error::ConfigError;
pub use jitter_buffer::{BufferedCommand, JitterBuffer, JitterCounters};
pub use motor_loop::VehicleCore;
pub use params::{ParamOverrides, Preset, VehicleParams};
pub use plant::disturbance::DisturbanceProfile;
pub use plant::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel, RotationModel, TranslationModel};
pub use plant::sensor::SensorConfig;
pub use plant::sim::SimulatedPlant;
pub use state::{RigidBodyState, Wrench};
pub use teleop_protocol::VehicleCounters;
