//! Predictors (SPEC section 5): from delayed, timestamped measurements and the
//! commands already sent, an estimate of the state at the time the next
//! command will act. All times are on the ground clock; the station converts
//! vehicle sample times with its clock sync before calling in.

pub mod ch5;
pub mod none;
pub mod replay;

pub use ch5::{
    Ch5Gains, Ch5GainsKeyword, Ch5GainsSetting, Ch5Model, Ch5Predictor, Ch5PredictorConfig, Ch5State,
};
pub use none::NoPredictor;
pub use replay::{ReplayPredictor, ReplayPredictorConfig};

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};
use teleop_protocol::{NominalParams, Time};
use teleop_vehicle::{RigidBodyState, Wrench};

/// A state predictor, stepped by the station once per control period:
/// `predict(now, apply_at)` then, with the controller's output,
/// `on_command(now, apply_at, wrench)`. Measurements come in between with
/// `on_measurement`. Calls have non-decreasing `now_ground`.
pub trait Predictor: Send {
    /// A measurement sampled at `sample_time_ground` (the vehicle's sample
    /// time converted to the ground clock) that arrived at `now_ground`.
    /// Measurements older than the newest one already given are ignored.
    fn on_measurement(&mut self, now_ground: Time, sample_time_ground: Time, state: &RigidBodyState);

    /// The estimate of the state at `apply_at_ground` (the apply time of the
    /// command about to be issued at `now_ground`); `None` before the first
    /// measurement.
    fn predict(&mut self, now_ground: Time, apply_at_ground: Time) -> Option<RigidBodyState>;

    /// The command issued at `now_ground`, acting on the plant from
    /// `apply_at_ground` until the next one acts.
    fn on_command(&mut self, now_ground: Time, apply_at_ground: Time, wrench: &Wrench);

    /// Applied-command feedback (SPEC section 3) of the measurement just
    /// given to `on_measurement`: the wrench that was really acting at its
    /// sample time (`None`: no ground command acted, the vehicle was idle
    /// or in its failsafe). A late or lost command then costs one
    /// prediction, not the loop. Default: ignored (no model input to fix).
    fn on_acting(&mut self, _sample_time_ground: Time, _acting: Option<&Wrench>) {}

    /// The playout delay moved (SPEC section 3): commands are now stamped to
    /// act `forward_delay` after issue; `backward_delay` is the nominal
    /// return delay. Default: ignored (the apply time is an argument anyway).
    fn on_delays(&mut self, _forward_delay: Time, _backward_delay: Time) {}

    /// The station's mapping of the vehicle clock moved: every instant the
    /// predictor holds that came from the vehicle clock (sample times, apply
    /// times, the instants its estimates are for) moves by `delta` on the
    /// ground clock, so measurements and commands stay on one time base.
    fn on_clock_shift(&mut self, delta: Time);

    /// Short stable name, as in scenario files.
    fn name(&self) -> &'static str;
}

/// Which predictor the station runs (`[ground.predictor] kind = "..."`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum PredictorConfig {
    /// No prediction: the latest measurement as is (the baseline).
    None,
    /// The chapter-5 Razumikhin predictor (SPEC 5.1).
    Ch5(Ch5PredictorConfig),
    /// Model replay over the commands in flight (SPEC 5.2).
    Replay(ReplayPredictorConfig),
}

impl Default for PredictorConfig {
    fn default() -> Self {
        PredictorConfig::Ch5(Ch5PredictorConfig::default())
    }
}

impl PredictorConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        match self {
            PredictorConfig::None => Ok(()),
            PredictorConfig::Ch5(c) => c.validate(),
            PredictorConfig::Replay(c) => c.validate(),
        }
    }

    /// The `kind` string, as written in scenario files.
    pub fn kind(&self) -> &'static str {
        match self {
            PredictorConfig::None => "none",
            PredictorConfig::Ch5(_) => "ch5",
            PredictorConfig::Replay(_) => "replay",
        }
    }
}

/// A predictor for a vehicle with the given nominal parameters; the nominal
/// delays set the chapter-5 predictor's `tau_f`, `tau` and its automatic gains.
pub fn build_predictor(
    config: &PredictorConfig,
    nominal: &NominalParams,
    forward_delay_s: f64,
    backward_delay_s: f64,
) -> Box<dyn Predictor> {
    match config {
        PredictorConfig::None => Box::new(NoPredictor::new()),
        PredictorConfig::Ch5(c) => Box::new(Ch5Predictor::new(c, nominal, forward_delay_s, backward_delay_s)),
        PredictorConfig::Replay(c) => Box::new(ReplayPredictor::new(c, nominal)),
    }
}
