//! A sliding window over a counter that mostly increases but may arrive
//! reordered: IPsec ESP's anti-replay window (RFC 4303 section 3.4.3), also
//! DTLS's (RFC 6347 section 4.1.2.6). The highest value seen moves the
//! window; a value inside it is accepted once (a bitmap remembers which);
//! one below it is too old to tell from a replay. Memory is fixed.
//!
//! One fact, used three times: the signature timestamps of a signed stream
//! ([`crate::auth::Verifier`]), the vehicle's command sequences (duplicates
//! by sequence) and the ground's state sequences (reordered vs duplicate).

/// Largest step a sequence number may take above the highest one accepted
/// (or above zero, for the first of a stream): 2^32, which is 99 days of
/// packets lost in a row at 500 Hz. Sequences count up by one per packet from
/// near zero, so a larger jump is an absurd sequence (say `u64::MAX`, from a
/// buggy or restarted sender), and moving the window up to it would leave
/// every later, normal sequence below the window for good: the stream would
/// freeze. Such a value is refused ([`WindowVerdict::TooFarAhead`]) and the
/// window stays where it is.
pub const SEQ_MAX_STEP: u64 = 1 << 32;

/// The window over command and state sequence numbers: 1024 values, steps
/// above [`SEQ_MAX_STEP`] refused.
pub type SeqWindow = SlidingWindow<16, SEQ_MAX_STEP>;
/// The window over signature timestamps (10 us units): 131,072 units, about
/// 1.31 s of reordering, 16 KiB per stream. No step bound here: timestamps
/// are wall time, and the verifier refuses those from the future itself.
pub type TimestampWindow = SlidingWindow<2048>;

/// What [`SlidingWindow::check`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WindowVerdict {
    /// Above the highest seen: the window moves up to it. `skipped` is how
    /// many values between the old highest and this one were never seen (yet).
    Newest { skipped: u64 },
    /// Inside the window, not seen before (it arrived reordered).
    Reordered,
    /// Inside the window and already seen.
    Duplicate,
    /// Below the window: too old to tell from a replay.
    TooOld,
    /// More than the window's step bound (`MAX_STEP`) above the highest seen
    /// (above zero while nothing was seen): refused, the window unmoved.
    TooFarAhead,
}

impl WindowVerdict {
    /// The value is new (newest or reordered) and now marked seen.
    pub fn accepted(self) -> bool {
        matches!(self, WindowVerdict::Newest { .. } | WindowVerdict::Reordered)
    }
}

/// The window itself: the highest value accepted and a ring bitmap of the
/// `64 * WORDS` values at and below it (bit `v % bits` stands for `v`), so a
/// move clears only the bits it passes (RFC 6479's layout: no shifting).
/// A value more than `MAX_STEP` above the highest (above zero for the first)
/// is refused as [`WindowVerdict::TooFarAhead`]; the default, `u64::MAX`,
/// refuses nothing.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SlidingWindow<const WORDS: usize, const MAX_STEP: u64 = { u64::MAX }> {
    highest: Option<u64>,
    bits: [u64; WORDS],
}

impl<const WORDS: usize, const MAX_STEP: u64> Default for SlidingWindow<WORDS, MAX_STEP> {
    fn default() -> Self {
        SlidingWindow::new()
    }
}

impl<const WORDS: usize, const MAX_STEP: u64> SlidingWindow<WORDS, MAX_STEP> {
    /// Values the window covers: `highest - (SIZE - 1) ..= highest`.
    pub const SIZE: u64 = 64 * WORDS as u64;

    /// A window of no words would have nothing to index: refused at compile time.
    const NOT_EMPTY: () = assert!(WORDS > 0, "a SlidingWindow needs at least one word");

    pub const fn new() -> Self {
        let () = Self::NOT_EMPTY;
        SlidingWindow { highest: None, bits: [0; WORDS] }
    }

    /// The highest value accepted, if any.
    pub fn highest(&self) -> Option<u64> {
        self.highest
    }

    /// Classifies `value` without recording it.
    pub fn peek(&self, value: u64) -> WindowVerdict {
        let Some(highest) = self.highest else {
            if value > MAX_STEP {
                return WindowVerdict::TooFarAhead;
            }
            return WindowVerdict::Newest { skipped: 0 };
        };
        if value > highest {
            if value - highest > MAX_STEP {
                return WindowVerdict::TooFarAhead;
            }
            return WindowVerdict::Newest { skipped: value - highest - 1 };
        }
        if highest - value >= Self::SIZE {
            return WindowVerdict::TooOld;
        }
        if self.bit(value) {
            WindowVerdict::Duplicate
        } else {
            WindowVerdict::Reordered
        }
    }

    /// Classifies `value` and, when it is accepted, records it.
    pub fn check(&mut self, value: u64) -> WindowVerdict {
        let verdict = self.peek(value);
        match verdict {
            WindowVerdict::Newest { .. } => {
                match self.highest {
                    // The values the window now covers anew (h+1 ..= value)
                    // must read as unseen: clear their bits, a word at a time.
                    Some(h) if value - h < Self::SIZE => self.clear_ring(h + 1, value - h),
                    _ => self.bits = [0; WORDS],
                }
                self.highest = Some(value);
                self.set_bit(value);
            }
            WindowVerdict::Reordered => self.set_bit(value),
            WindowVerdict::Duplicate | WindowVerdict::TooOld | WindowVerdict::TooFarAhead => {}
        }
        verdict
    }

    /// Forgets everything (a new stream).
    pub fn reset(&mut self) {
        *self = SlidingWindow::new();
    }

    /// Clears the bits of the `count` values from `first` on (`count` below
    /// `SIZE`, so no bit is visited twice): a masked head and tail, whole
    /// words between, wrapping round the ring.
    fn clear_ring(&mut self, first: u64, count: u64) {
        let mut bit = first % Self::SIZE;
        let mut left = count;
        while left > 0 {
            let offset = bit % 64;
            let take = (64 - offset).min(left);
            let mask = if take == 64 { u64::MAX } else { ((1u64 << take) - 1) << offset };
            self.bits[(bit / 64) as usize] &= !mask;
            bit = (bit + take) % Self::SIZE;
            left -= take;
        }
    }

    fn bit(&self, value: u64) -> bool {
        let bit = value % Self::SIZE;
        self.bits[(bit / 64) as usize] >> (bit % 64) & 1 == 1
    }

    fn set_bit(&mut self, value: u64) {
        let bit = value % Self::SIZE;
        self.bits[(bit / 64) as usize] |= 1 << (bit % 64);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn newest_reordered_duplicate_and_too_old() {
        const WINDOW_BITS: u64 = SeqWindow::SIZE;
        let mut w = SeqWindow::new();
        assert_eq!(w.check(10), WindowVerdict::Newest { skipped: 0 });
        assert_eq!(w.check(13), WindowVerdict::Newest { skipped: 2 });
        assert_eq!(w.check(12), WindowVerdict::Reordered);
        assert_eq!(w.check(12), WindowVerdict::Duplicate);
        assert_eq!(w.check(13), WindowVerdict::Duplicate);
        assert_eq!(w.check(10), WindowVerdict::Duplicate);
        assert_eq!(w.check(11), WindowVerdict::Reordered);
        let far = 13 + WINDOW_BITS;
        assert_eq!(w.check(far), WindowVerdict::Newest { skipped: WINDOW_BITS - 1 });
        // 13 is now exactly WINDOW_BITS below: out of the window.
        assert_eq!(w.check(13), WindowVerdict::TooOld);
        assert_eq!(w.check(far - (WINDOW_BITS - 1)), WindowVerdict::Reordered);
        assert_eq!(w.highest(), Some(far));
    }

    #[test]
    fn an_absurd_sequence_is_refused_and_the_stream_goes_on() {
        let mut w = SeqWindow::new();
        assert_eq!(w.check(u64::MAX), WindowVerdict::TooFarAhead, "first of a stream");
        assert_eq!(w.highest(), None);
        for seq in 1..=5 {
            assert!(w.check(seq).accepted(), "{seq}");
        }
        assert_eq!(w.check(u64::MAX), WindowVerdict::TooFarAhead);
        assert_eq!(w.check(5 + SEQ_MAX_STEP + 1), WindowVerdict::TooFarAhead);
        assert_eq!(w.highest(), Some(5));
        assert_eq!(w.check(6), WindowVerdict::Newest { skipped: 0 });
        assert_eq!(w.check(4), WindowVerdict::Duplicate, "the bits survived the refusals");
        // A step of exactly the bound is a (long) loss, not an absurd value.
        assert_eq!(w.check(6 + SEQ_MAX_STEP), WindowVerdict::Newest { skipped: SEQ_MAX_STEP - 1 });
        // The unbounded windows accept any step.
        let mut unbounded = SlidingWindow::<16>::new();
        assert_eq!(unbounded.check(u64::MAX), WindowVerdict::Newest { skipped: 0 });
        assert_eq!(TimestampWindow::new().check(u64::MAX), WindowVerdict::Newest { skipped: 0 });
    }

    #[test]
    fn moves_across_word_boundaries_keep_every_bit() {
        // Accept every value 0..3000 in strides that cross 64-bit words
        // unevenly; each must then be a duplicate while inside the window.
        const WINDOW_BITS: u64 = SeqWindow::SIZE;
        for stride in [1u64, 7, 63, 64, 65, 130, 1023] {
            let mut w = SeqWindow::new();
            let mut accepted = Vec::new();
            let mut v = 0;
            while v < 3000 {
                assert!(w.check(v).accepted(), "stride {stride}: {v}");
                accepted.push(v);
                v += stride;
            }
            let highest = w.highest().unwrap();
            for &a in &accepted {
                let expected =
                    if highest - a >= WINDOW_BITS { WindowVerdict::TooOld } else { WindowVerdict::Duplicate };
                assert_eq!(w.peek(a), expected, "stride {stride}: {a}");
            }
            // The values in between were never seen: reordered if in the window.
            for a in (highest.saturating_sub(WINDOW_BITS - 1)..highest).filter(|a| a % stride != 0) {
                assert_eq!(w.peek(a), WindowVerdict::Reordered, "stride {stride}: {a}");
            }
        }
    }
}
