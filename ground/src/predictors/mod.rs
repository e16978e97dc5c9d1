//! Predictors (SPEC section 5): from delayed, timestamped measurements and the
//! commands already sent, an estimate of the state at the time the next
//! command will act. All times are on the ground clock; the station converts
//! vehicle sample times with its clock sync before calling in.

mod anchor;
pub mod ch5;
pub mod none;
pub mod replay;

pub use ch5::{
    Ch5Gains, Ch5GainsKeyword, Ch5GainsSetting, Ch5Model, Ch5Predictor, Ch5PredictorConfig, Ch5State,
};
pub use none::NoPredictor;
pub use replay::{ReplayPredictor, ReplayPredictorConfig, ReuseCounts};

/// What acted on the vehicle at a measurement's sample time, by its own
/// report (SPEC section 3: the acting command's sequence number and mode).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Acting {
    /// A ground command's wrench (zero: motors off, disarmed).
    Wrench(Wrench),
    /// Armed and waiting for its first command: the vehicle's idle law
    /// ([`IdleHold`], from its info) on its own state.
    Idle,
    /// The vehicle's own failsafe descent: not modelled here.
    Failsafe,
}

use crate::controllers::ModelEstimate;
use crate::error::ConfigError;
use serde::{Deserialize, Serialize};
use teleop_model::{IdleHold, RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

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
    /// given to `on_measurement`: what was really acting at its sample time.
    /// A late or lost command then costs one prediction, not the loop.
    /// Default: ignored (no model input to fix).
    fn on_acting(&mut self, _sample_time_ground: Time, _acting: &Acting) {}

    /// The playout delay moved (SPEC section 3): commands are now stamped to
    /// act `forward_delay` after issue; `backward_delay` is the nominal
    /// return delay. Default: ignored (the apply time is an argument anyway).
    fn on_delays(&mut self, _forward_delay: Time, _backward_delay: Time) {}

    /// The station's mapping of the vehicle clock moved: every instant the
    /// predictor holds that came from the vehicle clock (sample times, apply
    /// times, the instants its estimates are for) moves by `delta` on the
    /// ground clock, so measurements and commands stay on one time base.
    fn on_clock_shift(&mut self, delta: Time);

    /// The controller's current model of the vehicle (mass, inertia, CG),
    /// given at `now_ground` after each command.
    /// Default: ignored (no model to update).
    fn on_model_estimate(&mut self, _now_ground: Time, _estimate: &ModelEstimate) {}

    /// Short stable name, as in scenario files.
    fn name(&self) -> &'static str;
}

/// The controller's model estimate as a predictor uses it: low-passed with
/// a time constant of at least twice the prediction horizon `H`.
///
/// The controller's adaptation runs on the predicted state, and a change of
/// the estimate moves that state by the change times `H` (times `H^2 / 2`
/// in position): fed back at once, an estimate of rate `r` closes a loop of
/// gain about `r H`. With a first-order filter of time constant `T` the
/// scalar loop `d_c' = r (d + H d_p' - d_c)`, `d_p' = (d_c - d_p) / T` has
/// determinant `r / T > 0` and trace `r (H / T - 1) - 1 / T`, negative
/// whenever `T > H - 1 / r`: `T = 2 H` keeps it stable for any rate, and
/// the filtered estimate still converges to the controller's.
#[derive(Debug, Clone, Default)]
pub struct EstimateFilter {
    value: Option<(Time, ModelEstimate)>,
}

/// Shortest time constant of [`EstimateFilter`]: 20 ms.
const ESTIMATE_FILTER_MIN: Time = Time::from_millis(20);

impl EstimateFilter {
    /// Takes `estimate` given at `now` for predictions over `horizon`;
    /// returns the filtered one.
    pub fn update(&mut self, now: Time, horizon: Time, estimate: &ModelEstimate) -> ModelEstimate {
        let next = match self.value {
            None => *estimate,
            Some((last, old)) => {
                let t_const = horizon.saturating_add(horizon).max(ESTIMATE_FILTER_MIN).as_secs_f64();
                let w = -(-(now - last).max(Time::ZERO).as_secs_f64() / t_const).exp_m1();
                let (a, b) = (&old.model, &estimate.model);
                ModelEstimate {
                    model: teleop_model::RigidBodyModel {
                        mass_kg: a.mass_kg + w * (b.mass_kg - a.mass_kg),
                        // A convex combination of positive definite
                        // matrices is positive definite.
                        inertia_kg_m2: a.inertia_kg_m2 + (b.inertia_kg_m2 - a.inertia_kg_m2) * w,
                        r_g_body_m: a.r_g_body_m + (b.r_g_body_m - a.r_g_body_m) * w,
                        ..*b
                    },
                }
            }
        };
        self.value = Some((now, next));
        next
    }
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

/// A predictor for a vehicle with the given nominal parameters and idle law
/// (from its info); the nominal delays set the chapter-5 predictor's
/// `tau_f`, `tau` and its automatic gains.
pub fn build_predictor(
    config: &PredictorConfig,
    nominal: &NominalParams,
    idle: IdleHold,
    forward_delay_s: f64,
    backward_delay_s: f64,
) -> Box<dyn Predictor> {
    match config {
        PredictorConfig::None => Box::new(NoPredictor::new()),
        PredictorConfig::Ch5(c) => Box::new(Ch5Predictor::new(c, nominal, forward_delay_s, backward_delay_s)),
        PredictorConfig::Replay(c) => Box::new(ReplayPredictor::new(c, nominal, idle)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Vector3};
    use teleop_model::RigidBodyModel;

    fn estimate(mass_kg: f64, cg_x_m: f64) -> ModelEstimate {
        ModelEstimate {
            model: RigidBodyModel {
                r_g_body_m: Vector3::new(cg_x_m, 0.0, 0.0),
                ..RigidBodyModel::centred(mass_kg, [0.1, 0.1, 0.2])
            },
        }
    }

    #[test]
    fn the_estimate_filter_follows_with_a_time_constant_of_twice_the_horizon() {
        // A step from 1 kg to 2 kg, horizon 0.5 s: T = 1 s. After 1 s of
        // 1 ms updates the filtered mass has covered 1 - 1/e of the step
        // (1e-9: the discrete updates compose exactly to exp(-t / T)).
        let mut f = EstimateFilter::default();
        let horizon = Time::from_millis(500);
        assert_eq!(f.update(Time::ZERO, horizon, &estimate(1.0, 0.0)).model.mass_kg, 1.0);
        let mut out = estimate(1.0, 0.0);
        for ms in 1..=1000 {
            out = f.update(Time::from_millis(ms), horizon, &estimate(2.0, 0.3));
        }
        let expected = 2.0 - (-1.0f64).exp();
        assert!((out.model.mass_kg - expected).abs() < 1e-9, "{}", out.model.mass_kg);
        assert!((out.model.r_g_body_m.x - 0.3 * (1.0 - (-1.0f64).exp())).abs() < 1e-9);
        // A short horizon is held to the 20 ms floor, not followed at once.
        let mut g = EstimateFilter::default();
        g.update(Time::ZERO, Time::ZERO, &estimate(1.0, 0.0));
        let next = g.update(Time::from_millis(1), Time::ZERO, &estimate(2.0, 0.0));
        assert!(next.model.mass_kg < 1.06, "{}", next.model.mass_kg);
    }

    #[test]
    fn an_estimate_that_is_no_physical_body_is_not_used() {
        assert!(estimate(1.0, 0.0).is_usable());
        assert!(!estimate(-1.0, 0.0).is_usable());
        assert!(!estimate(1.0, f64::NAN).is_usable());
        // Off-diagonal terms larger than the diagonal: not positive definite.
        let mut bad = estimate(1.0, 0.0);
        bad.model.inertia_kg_m2 = Matrix3::new(0.1, 0.3, 0.0, 0.3, 0.1, 0.0, 0.0, 0.0, 0.2);
        assert!(!bad.is_usable());
    }
}
