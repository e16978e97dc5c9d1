//! The sliding anti-replay window against a naive model, and a fixed
//! sequence of verdicts (SPEC section 8).

use proptest::prelude::*;
use std::collections::HashSet;
use teleop_protocol::*;

/// What the window must answer, the slow way: every value ever accepted
/// and the highest one.
struct NaiveWindow {
    size: u64,
    /// Largest step above the highest (above zero for the first value).
    max_step: u64,
    highest: Option<u64>,
    seen: HashSet<u64>,
}

impl NaiveWindow {
    fn new(size: u64, max_step: u64) -> NaiveWindow {
        NaiveWindow { size, max_step, highest: None, seen: HashSet::new() }
    }

    fn peek(&self, value: u64) -> WindowVerdict {
        if value as u128 > self.highest.unwrap_or(0) as u128 + self.max_step as u128 {
            return WindowVerdict::TooFarAhead;
        }
        match self.highest {
            None => WindowVerdict::Newest { skipped: 0 },
            Some(h) if value > h => WindowVerdict::Newest { skipped: value - h - 1 },
            Some(h) if h - value >= self.size => WindowVerdict::TooOld,
            Some(_) if self.seen.contains(&value) => WindowVerdict::Duplicate,
            Some(_) => WindowVerdict::Reordered,
        }
    }

    fn check(&mut self, value: u64) -> WindowVerdict {
        let verdict = self.peek(value);
        if verdict.accepted() {
            self.seen.insert(value);
            self.highest = Some(self.highest.map_or(value, |h| h.max(value)));
        }
        verdict
    }
}

/// Steps from the highest value so far: mostly small (reordering and
/// duplicates near the top), some about the window's size (its lower edge,
/// moves that clear most of the ring), a few far (moves past the window).
fn steps(size: u64) -> impl Strategy<Value = Vec<i64>> {
    let size = size as i64;
    prop::collection::vec(
        prop_oneof![
            6 => -70i64..70,
            3 => -(size + 70)..(size + 70),
            1 => -(4 * size)..(4 * size),
        ],
        1..400,
    )
}

fn agrees_with_the_model<const WORDS: usize, const MAX_STEP: u64>(
    start: u64,
    steps: &[i64],
) -> Result<(), TestCaseError> {
    let size = SlidingWindow::<WORDS, MAX_STEP>::SIZE;
    let mut window = SlidingWindow::<WORDS, MAX_STEP>::new();
    let mut model = NaiveWindow::new(size, MAX_STEP);
    for (i, step) in steps.iter().enumerate() {
        let value = model.highest.unwrap_or(start).saturating_add_signed(*step);
        let want = model.check(value);
        prop_assert_eq!(window.peek(value), want, "step {} value {}: peek", i, value);
        prop_assert_eq!(window.check(value), want, "step {} value {}: check", i, value);
        prop_assert_eq!(window.highest(), model.highest);
    }
    // Every bit, not just the ones the steps asked about.
    let highest = model.highest.unwrap_or(start);
    for value in highest.saturating_sub(size + 3)..=highest.saturating_add(3) {
        prop_assert_eq!(window.peek(value), model.peek(value), "final sweep, value {}", value);
    }
    Ok(())
}

proptest! {
    #[test]
    fn a_one_word_window_agrees_with_the_model(start in 0u64..1 << 20, steps in steps(64)) {
        agrees_with_the_model::<1, { u64::MAX }>(start, &steps)?;
    }

    #[test]
    fn a_three_word_window_agrees_with_the_model(start in 0u64..1 << 20, steps in steps(192)) {
        agrees_with_the_model::<3, { u64::MAX }>(start, &steps)?;
    }

    #[test]
    fn the_sequence_window_agrees_with_the_model(start in 0u64..1 << 40, steps in steps(SeqWindow::SIZE)) {
        agrees_with_the_model::<16, { u64::MAX }>(start, &steps)?;
    }

    #[test]
    fn a_window_with_a_step_bound_agrees_with_the_model(start in 0u64..400, steps in steps(128)) {
        // Steps up to four windows (512) against a bound of 300: some refused,
        // the first value too when the start is above the bound.
        agrees_with_the_model::<2, 300>(start, &steps)?;
    }

    #[test]
    fn the_sequence_window_refuses_absurd_steps_and_agrees_with_the_model(
        start in 0u64..1 << 40,
        steps in steps(SeqWindow::SIZE),
        absurd in prop::collection::vec((0usize..400, (SEQ_MAX_STEP + 1)..=u64::MAX), 0..8),
    ) {
        // The steps with far jumps added in (relative to the highest).
        let mut steps = steps;
        for (at, jump) in absurd {
            let at = at.min(steps.len());
            steps.insert(at, i64::try_from(jump).unwrap_or(i64::MAX));
        }
        agrees_with_the_model::<16, SEQ_MAX_STEP>(start, &steps)?;
    }

    #[test]
    fn windows_near_the_top_of_u64_agree_with_the_model(back in 0u64..1 << 12, steps in steps(128)) {
        agrees_with_the_model::<2, { u64::MAX }>(u64::MAX - back, &steps)?;
    }
}

/// The signature timestamp window's verdicts on a fixed sequence (10 us
/// units). A change here changes which packets a receiver accepts.
#[test]
fn golden_verdicts_of_the_timestamp_window() {
    use WindowVerdict::*;
    const SIZE: u64 = TimestampWindow::SIZE;
    assert_eq!(SIZE, 131_072, "about 1.31 s of 10 us units");
    let t0 = 1_000_000_000u64;
    let sequence = [
        (t0, Newest { skipped: 0 }),
        (t0 + 500, Newest { skipped: 499 }),
        (t0 + 250, Reordered),
        (t0 + 250, Duplicate),
        (t0, Duplicate),
        // Below the first value but inside the window: reordered.
        (t0 - 1_000, Reordered),
        (t0 - 1_000, Duplicate),
        (t0 + 500 - (SIZE - 1), Reordered),
        (t0 + 500 - SIZE, TooOld),
        // One move of exactly the window's size: everything before is out.
        (t0 + 500 + SIZE, Newest { skipped: SIZE - 1 }),
        (t0 + 500, TooOld),
        (t0 + 501, Reordered),
        (t0 + 500 + SIZE, Duplicate),
        // A move far past the window forgets the whole bitmap.
        (t0 + 10 * SIZE, Newest { skipped: 10 * SIZE - 500 - SIZE - 1 }),
        (t0 + 10 * SIZE - 1, Reordered),
        (t0 + 500 + SIZE, TooOld),
    ];
    let mut window = TimestampWindow::new();
    for (i, (timestamp, want)) in sequence.into_iter().enumerate() {
        assert_eq!(window.check(timestamp), want, "entry {i}: timestamp {timestamp}");
    }
    assert_eq!(window.highest(), Some(t0 + 10 * SIZE));
}
