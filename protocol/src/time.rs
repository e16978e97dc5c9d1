//! Time as integer nanoseconds (SPEC section 1): every crate shares this type,
//! seconds as `f64` only at the edges (configuration, plots, metrics).
//!
//! Arithmetic saturates at the `i64` range (about +-292 years): stamps come
//! off the network, and an authentic but absurd one (`i64::MAX`, `i64::MIN`)
//! must neither panic (debug) nor wrap round to the other end (release).
//! `+`, `-`, `+=` and `-=` therefore all saturate, in this one place; use
//! [`Time::checked_add`] and [`Time::checked_sub`] where reaching the end of
//! the range must be told apart from a true result.

use bincode::{Decode, Encode};
use serde::{Deserialize, Serialize};
use std::ops::{Add, AddAssign, Sub, SubAssign};

/// An instant or a span, in integer nanoseconds. Instants are measured on the
/// clock of whoever stamped them (ground or vehicle); the type does not know
/// which, so field names say it (`sample_time_vehicle`, `apply_at_vehicle`).
#[derive(
    Debug, Clone, Copy, Default, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, Encode, Decode,
)]
pub struct Time(pub i64);

impl Time {
    pub const ZERO: Time = Time(0);
    pub const MAX: Time = Time(i64::MAX);
    pub const MIN: Time = Time(i64::MIN);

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

    /// Saturated at the `i64` range (about +-292 years).
    pub const fn from_micros(micros: i64) -> Time {
        Time(micros.saturating_mul(1_000))
    }

    /// Saturated at the `i64` range (about +-292 years).
    pub const fn from_millis(millis: i64) -> Time {
        Time(millis.saturating_mul(1_000_000))
    }

    pub const fn as_nanos(self) -> i64 {
        self.0
    }

    pub fn as_secs_f64(self) -> f64 {
        self.0 as f64 * 1e-9
    }

    /// The same as `+` (which saturates too); kept for call sites that say so.
    pub const fn saturating_add(self, other: Time) -> Time {
        Time(self.0.saturating_add(other.0))
    }

    /// The same as `-` (which saturates too); kept for call sites that say so.
    pub const fn saturating_sub(self, other: Time) -> Time {
        Time(self.0.saturating_sub(other.0))
    }

    /// `None` where the sum leaves the `i64` range.
    pub const fn checked_add(self, other: Time) -> Option<Time> {
        match self.0.checked_add(other.0) {
            Some(nanos) => Some(Time(nanos)),
            None => None,
        }
    }

    /// `None` where the difference leaves the `i64` range.
    pub const fn checked_sub(self, other: Time) -> Option<Time> {
        match self.0.checked_sub(other.0) {
            Some(nanos) => Some(Time(nanos)),
            None => None,
        }
    }

    pub fn abs(self) -> Time {
        Time(self.0.saturating_abs())
    }
}

/// Saturating (see the module documentation).
impl Add for Time {
    type Output = Time;
    fn add(self, rhs: Time) -> Time {
        self.saturating_add(rhs)
    }
}

/// Saturating (see the module documentation).
impl AddAssign for Time {
    fn add_assign(&mut self, rhs: Time) {
        *self = self.saturating_add(rhs);
    }
}

/// Saturating (see the module documentation).
impl Sub for Time {
    type Output = Time;
    fn sub(self, rhs: Time) -> Time {
        self.saturating_sub(rhs)
    }
}

/// Saturating (see the module documentation).
impl SubAssign for Time {
    fn sub_assign(&mut self, rhs: Time) {
        *self = self.saturating_sub(rhs);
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

    #[test]
    fn operators_saturate_at_the_ends_of_the_range() {
        let second = Time::from_millis(1_000);
        assert_eq!(Time::MAX + second, Time::MAX);
        assert_eq!(Time::MIN - second, Time::MIN);
        assert_eq!(Time::MAX - Time::MIN, Time::MAX);
        assert_eq!(Time::MIN - Time::MAX, Time::MIN);
        assert_eq!(Time::MIN + Time::MIN, Time::MIN);
        assert_eq!(Time::ZERO - Time::MIN, Time::MAX);
        let mut t = Time::MAX - second;
        t += second;
        t += second;
        assert_eq!(t, Time::MAX);
        t = Time::MIN + second;
        t -= second;
        t -= second;
        assert_eq!(t, Time::MIN);
        // Inside the range nothing changes.
        assert_eq!(Time::MAX - second + second, Time::MAX);
        assert_eq!(Time(-5) - Time(7), Time(-12));
    }

    #[test]
    fn checked_operations_say_where_the_range_ends() {
        let second = Time::from_millis(1_000);
        assert_eq!(Time::MAX.checked_add(second), None);
        assert_eq!(Time::MIN.checked_sub(second), None);
        assert_eq!(Time::MAX.checked_sub(Time::MIN), None);
        assert_eq!(Time::MAX.checked_sub(second), Some(Time(i64::MAX - 1_000_000_000)));
        assert_eq!(Time::MIN.checked_add(Time::MAX), Some(Time(-1)));
    }

    #[test]
    fn unit_constructors_saturate() {
        assert_eq!(Time::from_millis(i64::MAX), Time::MAX);
        assert_eq!(Time::from_millis(i64::MIN), Time::MIN);
        assert_eq!(Time::from_micros(i64::MAX), Time::MAX);
        assert_eq!(Time::from_micros(i64::MIN), Time::MIN);
        // The largest exact values still convert exactly.
        assert_eq!(Time::from_millis(i64::MAX / 1_000_000), Time(i64::MAX / 1_000_000 * 1_000_000));
        assert_eq!(Time::from_micros(-7), Time(-7_000));
        assert_eq!(Time::from_secs_f64(1e300), Time::MAX);
        assert_eq!(Time::from_secs_f64(-1e300), Time::MIN);
        // Conversions out of the extremes are finite.
        assert!(Time::MAX.as_secs_f64().is_finite() && Time::MIN.as_secs_f64() < 0.0);
        assert_eq!(Time::MIN.abs(), Time::MAX);
    }
}
