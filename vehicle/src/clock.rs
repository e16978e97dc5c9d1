//! Simulated vehicle clock (SPEC section 3): the vehicle's clock may be
//! offset from and drift against the true (ground/simulation) time, so the
//! ground must estimate the offset by ping/pong.

use crate::error::{check, ConfigError};
use serde::{Deserialize, Serialize};
use teleop_protocol::Time;

/// `vehicle = true * (1 + drift_ppm 1e-6) + offset_s`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimClock {
    /// Vehicle clock minus true time at true time zero, s; default 0.
    pub offset_s: f64,
    /// Rate error of the vehicle clock, parts per million (positive: runs fast); default 0.
    pub drift_ppm: f64,
}

impl SimClock {
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        check::within(&format!("{path}.offset_s"), self.offset_s, -1e6, 1e6)?;
        check::within(&format!("{path}.drift_ppm"), self.drift_ppm, -1e4, 1e4)
    }

    /// Vehicle-clock seconds per true second (`1 + drift`): the one
    /// statement of the drift model's rate.
    pub fn rate(&self) -> f64 {
        1.0 + self.drift_ppm * 1e-6
    }

    /// The vehicle clock's reading at true time `t`.
    pub fn vehicle_from_true(&self, t: Time) -> Time {
        let drift_ns = (t.as_nanos() as f64 * self.drift_ppm * 1e-6).round() as i64;
        Time(
            t.as_nanos()
                .saturating_add(drift_ns)
                .saturating_add(Time::from_secs_f64(self.offset_s).as_nanos()),
        )
    }

    /// The true time at which the vehicle clock reads `v` (inverse of
    /// [`SimClock::vehicle_from_true`] to within a nanosecond).
    pub fn true_from_vehicle(&self, v: Time) -> Time {
        let shifted = v.as_nanos().saturating_sub(Time::from_secs_f64(self.offset_s).as_nanos());
        let scale = self.rate();
        // shifted = t + t d  =>  t = shifted - shifted d / (1 + d), keeping the
        // large term exact in integers.
        let correction = (shifted as f64 * (self.drift_ppm * 1e-6) / scale).round() as i64;
        Time(shifted.saturating_sub(correction))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offset_and_drift_map_both_ways() {
        let clock = SimClock { offset_s: 2.5, drift_ppm: 50.0 };
        // After 1000 s a 50 ppm clock is 50 ms ahead, plus the offset.
        let v = clock.vehicle_from_true(Time::from_secs_f64(1000.0));
        assert_eq!(v, Time::from_secs_f64(1000.0 + 2.5 + 0.05));
        for t_s in [0.0, 0.001, 3.7, 12_345.678_901] {
            let t = Time::from_secs_f64(t_s);
            let back = clock.true_from_vehicle(clock.vehicle_from_true(t));
            // Two roundings of at most half a nanosecond each.
            assert!((back - t).abs() <= Time(1), "{t_s}: {back:?}");
        }
        assert_eq!(SimClock::default().vehicle_from_true(Time(123)), Time(123));
        let e = SimClock { offset_s: 0.0, drift_ppm: f64::NAN }.validate("vehicle.clock").unwrap_err();
        assert!(e.to_string().starts_with("vehicle.clock.drift_ppm"));
    }
}
