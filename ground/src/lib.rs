//! The ground side (SPEC sections 3, 5, 6): predictors, controllers,
//! references, certification, clock sync and the station core (no I/O).

pub mod certify;
pub mod clock_sync;
pub mod controller_config;
pub mod controllers;
pub mod error;
pub mod gcs_config;
pub mod measurement_hold;
mod order_window;
pub mod playout;
pub mod predictors;
pub mod reference;
pub mod ros2;
pub mod station;

pub use certify::{auto_gains, certify, Certificate, Prop52Bounds};
pub use clock_sync::{ClockSync, ClockSyncConfig};
pub use controller_config::{build_controller, ControllerConfig};
pub use controllers::{Controller, ReferenceSample};
pub use error::ConfigError;
pub use playout::{DelayHistogram, PlayoutConfig, PlayoutDelay};
pub use predictors::{build_predictor, Ch5Gains, Predictor, PredictorConfig};
pub use reference::ReferenceConfig;
pub use station::{GroundConfig, GroundCounters, Outgoing, PlayoutSummary, StationCore, TickRecord};
