//! `Time` arithmetic never panics and always equals the exact result clamped
//! to the `i64` range (SPEC section 1; stamps come off the network).

use proptest::prelude::*;
use teleop_protocol::Time;

/// Nanoseconds biased toward the ends of the range and zero, where the
/// overflows are, with the rest uniform.
fn nanos() -> impl Strategy<Value = i64> {
    prop_oneof![
        2 => prop_oneof![Just(i64::MIN), Just(i64::MIN + 1), Just(-1i64), Just(0), Just(1), Just(i64::MAX - 1), Just(i64::MAX)],
        2 => (i64::MAX - 1_000_000_000_000)..=i64::MAX,
        2 => i64::MIN..=(i64::MIN + 1_000_000_000_000),
        3 => any::<i64>(),
    ]
}

fn clamped(exact: i128) -> Time {
    Time(exact.clamp(i64::MIN as i128, i64::MAX as i128) as i64)
}

proptest! {
    #[test]
    fn operators_are_the_exact_result_saturated(a in nanos(), b in nanos()) {
        let (ta, tb) = (Time(a), Time(b));
        let sum = clamped(a as i128 + b as i128);
        let difference = clamped(a as i128 - b as i128);
        prop_assert_eq!(ta + tb, sum);
        prop_assert_eq!(ta - tb, difference);
        let mut t = ta;
        t += tb;
        prop_assert_eq!(t, sum);
        let mut t = ta;
        t -= tb;
        prop_assert_eq!(t, difference);
        prop_assert_eq!(ta.saturating_add(tb), sum);
        prop_assert_eq!(ta.saturating_sub(tb), difference);
        // Checked: the exact result where it fits, None where it does not.
        let fits = |exact: i128| i64::try_from(exact).ok().map(Time);
        prop_assert_eq!(ta.checked_add(tb), fits(a as i128 + b as i128));
        prop_assert_eq!(ta.checked_sub(tb), fits(a as i128 - b as i128));
        // The other conversions on the same values.
        prop_assert!(ta.as_secs_f64().is_finite());
        prop_assert!(ta.abs() >= Time::ZERO);
        prop_assert_eq!(Time::from_millis(a), clamped(a as i128 * 1_000_000));
        prop_assert_eq!(Time::from_micros(a), clamped(a as i128 * 1_000));
    }

    #[test]
    fn seconds_convert_without_panicking(secs in any::<f64>()) {
        let t = Time::from_secs_f64(secs);
        if !secs.is_finite() {
            prop_assert_eq!(t, Time::ZERO);
        } else if secs >= 9.3e9 {
            prop_assert_eq!(t, Time::MAX);
        } else if secs <= -9.3e9 {
            prop_assert_eq!(t, Time::MIN);
        }
    }
}
