//! Which controller a station runs (`[ground.controller] kind = "..."`), and
//! the one constructor the station calls. New controllers add a variant here
//! and an arm in [`build_controller`] and [`ControllerConfig::validate`].

use crate::controllers::backstepping::{BacksteppingConfig, BacksteppingController};
use crate::controllers::Controller;
use crate::error::ConfigError;
use serde::{Deserialize, Serialize};
use teleop_protocol::NominalParams;

/// The controller and its gains, internally tagged by `kind`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ControllerConfig {
    /// Chapter-5 backstepping (SPEC section 6).
    Backstepping(BacksteppingConfig),
}

impl Default for ControllerConfig {
    fn default() -> Self {
        ControllerConfig::Backstepping(BacksteppingConfig::default())
    }
}

impl ControllerConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self {
            ControllerConfig::Backstepping(c) => c.validate(),
        }
    }

    /// The `kind` string, as written in scenario files.
    pub fn kind(&self) -> &'static str {
        match self {
            ControllerConfig::Backstepping(_) => "backstepping",
        }
    }
}

/// A controller for a vehicle with the given nominal parameters.
pub fn build_controller(config: &ControllerConfig, nominal: &NominalParams) -> Box<dyn Controller> {
    match config {
        ControllerConfig::Backstepping(c) => Box::new(BacksteppingController::new(c, nominal)),
    }
}
