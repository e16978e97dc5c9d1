//! The no-predictor baseline: the controller sees the latest measurement as
//! it arrived, however old.

use super::Predictor;
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::Time;

/// Returns the newest measurement unchanged.
#[derive(Debug, Clone, Default)]
pub struct NoPredictor {
    latest: Option<(Time, RigidBodyState)>,
}

impl NoPredictor {
    pub fn new() -> NoPredictor {
        NoPredictor::default()
    }
}

impl Predictor for NoPredictor {
    fn on_measurement(&mut self, _now_ground: Time, sample_time_ground: Time, state: &RigidBodyState) {
        if self.latest.is_none_or(|(t, _)| sample_time_ground > t) {
            self.latest = Some((sample_time_ground, *state));
        }
    }

    fn predict(&mut self, _now_ground: Time, _apply_at_ground: Time) -> Option<RigidBodyState> {
        self.latest.map(|(_, s)| s)
    }

    fn on_command(&mut self, _now_ground: Time, _apply_at_ground: Time, _wrench: &Wrench) {}

    fn on_clock_shift(&mut self, delta: Time) {
        if let Some((t, _)) = self.latest.as_mut() {
            *t = t.saturating_add(delta);
        }
    }

    fn name(&self) -> &'static str {
        "none"
    }
}
