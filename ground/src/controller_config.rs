//! Which controller a station runs (`[ground.controller] kind = "..."`), and
//! the one constructor the station calls. New controllers add a variant here
//! and an arm in [`build_controller`] and [`ControllerConfig::validate`].

use crate::controllers::adaptive::{AdaptiveConfig, AdaptiveController};
use crate::controllers::backstepping::{BacksteppingConfig, BacksteppingController};
use crate::controllers::finite_time::{FiniteTimeConfig, FiniteTimeController};
use crate::controllers::geometric::{GeometricConfig, GeometricController};
use crate::controllers::predictor_feedback::{PredictorFeedbackConfig, PredictorFeedbackController};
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
    /// Chapter 3: geometric tracking on SE(3) with disturbance observers
    /// (`observer_enabled = false`: the exponential baseline).
    Geometric(GeometricConfig),
    /// Chapter 4: adaptive geometric control with mass, inertia and
    /// centre-of-gravity estimates.
    Adaptive(AdaptiveConfig),
    /// Chapter 6: predictor-feedback attitude stabilisation (run it with the
    /// replay predictor, which supplies the prediction).
    PredictorFeedback(PredictorFeedbackConfig),
    /// Chapter 7: finite-time geometric control.
    FiniteTime(FiniteTimeConfig),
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
            ControllerConfig::Geometric(c) => c.validate(),
            ControllerConfig::Adaptive(c) => c.validate(),
            ControllerConfig::PredictorFeedback(c) => c.validate(),
            ControllerConfig::FiniteTime(c) => c.validate(),
        }
    }

    /// The `kind` string, as written in scenario files.
    pub fn kind(&self) -> &'static str {
        match self {
            ControllerConfig::Backstepping(_) => "backstepping",
            ControllerConfig::Geometric(_) => "geometric",
            ControllerConfig::Adaptive(_) => "adaptive",
            ControllerConfig::PredictorFeedback(_) => "predictor_feedback",
            ControllerConfig::FiniteTime(_) => "finite_time",
        }
    }
}

/// A controller for a vehicle with the given nominal parameters.
pub fn build_controller(config: &ControllerConfig, nominal: &NominalParams) -> Box<dyn Controller> {
    match config {
        ControllerConfig::Backstepping(c) => Box::new(BacksteppingController::new(c, nominal)),
        ControllerConfig::Geometric(c) => Box::new(GeometricController::new(c, nominal)),
        ControllerConfig::Adaptive(c) => Box::new(AdaptiveController::new(c, nominal)),
        ControllerConfig::PredictorFeedback(c) => Box::new(PredictorFeedbackController::new(c, nominal)),
        ControllerConfig::FiniteTime(c) => Box::new(FiniteTimeController::new(c, nominal)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kind_parses_from_toml_and_builds() {
        let nominal = NominalParams {
            mass_kg: 4.34,
            inertia_diag_kg_m2: [0.082, 0.0845, 0.1377],
            arm_m: 0.315,
            thrust_coeff_n_s2: 2.1e-5,
            drag_coeff_nm_s2: 1.7e-8,
            motor_speed_min_rad_s: 0.0,
            motor_speed_max_rad_s: 1000.0,
        };
        for kind in ["backstepping", "geometric", "adaptive", "predictor_feedback", "finite_time"] {
            let config: ControllerConfig = toml::from_str(&format!("kind = \"{kind}\"")).unwrap();
            assert_eq!(config.kind(), kind);
            config.validate().unwrap();
            assert!(!build_controller(&config, &nominal).name().is_empty());
        }
        assert!(toml::from_str::<ControllerConfig>("kind = \"pid\"").is_err());
    }
}
