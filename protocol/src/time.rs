//! Time as integer nanoseconds (SPEC section 1): every crate shares this type,
//! seconds as `f64` only at the edges (configuration, plots, metrics).

use serde::{Deserialize, Serialize};
use std::ops::{Add, AddAssign, Sub, SubAssign};

/// An instant or a span, in integer nanoseconds. Instants are measured on the
/// clock of whoever stamped them (ground or vehicle); the type does not know
/// which, so field names say it (`sample_time_vehicle`, `apply_at_vehicle`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct Time(pub i64);

impl Time {
    pub const ZERO: Time = Time(0);
    pub const MAX: Time = Time(i64::MAX);

    /// Nanoseconds from seconds, rounded to the nearest nanosecond and
    /// saturated at the `i64` range (non-finite input gives zero).
    pub fn from_secs_f64(secs: f64) -> Time {
        if !secs.is_finite() {
            return Time::ZERO;
        }
        Time((secs * 1e9).round().clamp(i64::MIN as f64, i64::MAX as f64) as i64)
    }

    pub const fn from_nanos(nanos: i64) -> Time {
        Time(nanos)
    }

    pub const fn from_micros(micros: i64) -> Time {
        Time(micros * 1_000)
    }

    pub const fn from_millis(millis: i64) -> Time {
        Time(millis * 1_000_000)
    }

    pub const fn as_nanos(self) -> i64 {
        self.0
    }

    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    pub fn saturating_add(self, other: Time) -> Time {
        Time(self.0.saturating_add(other.0))
    }

    pub fn saturating_sub(self, other: Time) -> Time {
        Time(self.0.saturating_sub(other.0))
    }

    pub fn abs(self) -> Time {
        Time(self.0.saturating_abs())
    }
}

impl Add for Time {
    type Output = Time;
    fn add(self, rhs: Time) -> Time {
        Time(self.0 + rhs.0)
    }
}

impl AddAssign for Time {
    fn add_assign(&mut self, rhs: Time) {
        self.0 += rhs.0;
    }
}

impl Sub for Time {
    type Output = Time;
    fn sub(self, rhs: Time) -> Time {
        Time(self.0 - rhs.0)
    }
}

impl SubAssign for Time {
    fn sub_assign(&mut self, rhs: Time) {
        self.0 -= rhs.0;
    }
}

impl std::fmt::Display for Time {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:.6} s", self.as_secs_f64())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seconds_round_trip_to_the_nanosecond() {
        for secs in [0.0, 1e-9, 0.001, 0.1, 1.5, 1_234.567_890_123] {
            let t = Time::from_secs_f64(secs);
            // One nanosecond of rounding is the type's resolution.
            assert!((t.as_secs_f64() - secs).abs() <= 1e-9, "{secs}");
        }
        assert_eq!(Time::from_secs_f64(f64::NAN), Time::ZERO);
        assert_eq!(Time::from_millis(3) + Time::from_micros(5), Time(3_005_000));
    }
}
