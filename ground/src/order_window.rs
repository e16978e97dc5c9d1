//! A sliding window of the newest delays with two order statistics kept up
//! to date in O(log n) per sample: the playout delay's quantile and median
//! (SPEC section 3). A copy and select of the whole window every few samples
//! cost a quarter of a lockstep run (issue 15's profile); this keeps the
//! same answers, exactly, at a fraction of the cost.
//!
//! The window is split, in sorted order, into three sets: `low` (the
//! smallest `lo + 1`), `mid` (up to rank `hi`) and `high` (the rest), so the
//! `lo`-th and `hi`-th smallest are `low`'s and `mid`'s largest. Samples
//! carry an arrival number, so equal delays stay distinct.

use std::collections::{BTreeSet, VecDeque};
use teleop_protocol::Time;

type Key = (Time, u64);

#[derive(Debug, Clone, Default)]
pub struct OrderWindow {
    capacity: usize,
    fifo: VecDeque<Key>,
    next: u64,
    low: BTreeSet<Key>,
    mid: BTreeSet<Key>,
    high: BTreeSet<Key>,
}

impl OrderWindow {
    /// At most `capacity` (at least 1) of the newest samples.
    pub fn new(capacity: usize) -> OrderWindow {
        OrderWindow { capacity: capacity.max(1), ..OrderWindow::default() }
    }

    pub fn len(&self) -> usize {
        self.fifo.len()
    }

    /// Adds a sample, dropping the oldest when full.
    pub fn push(&mut self, value: Time) {
        if self.fifo.len() == self.capacity {
            if let Some(old) = self.fifo.pop_front() {
                let _ = self.low.remove(&old) || self.mid.remove(&old) || self.high.remove(&old);
            }
        }
        let key = (value, self.next);
        self.next += 1;
        self.fifo.push_back(key);
        if self.low.last().is_some_and(|m| key < *m) {
            self.low.insert(key);
        } else if self.mid.last().is_some_and(|m| key < *m) {
            self.mid.insert(key);
        } else {
            self.high.insert(key);
        }
    }

    /// The `a`-th and `b`-th smallest samples (0-based, clamped to the
    /// window), in that order; `None` when empty.
    pub fn order_stats(&mut self, a: usize, b: usize) -> Option<(Time, Time)> {
        let n = self.fifo.len();
        if n == 0 {
            return None;
        }
        let (a, b) = (a.min(n - 1), b.min(n - 1));
        let (lo, hi) = (a.min(b), a.max(b));
        self.rebalance(lo + 1, hi - lo);
        let at_lo = self.low.last()?.0;
        let at_hi = self.mid.last().map_or(at_lo, |k| k.0);
        Some(if a <= b { (at_lo, at_hi) } else { (at_hi, at_lo) })
    }

    /// Moves boundary elements between neighbouring sets until `low` holds
    /// `low_len` and `mid` holds `mid_len` (the order across sets is kept:
    /// every element of `low` is below every one of `mid`, and so on).
    fn rebalance(&mut self, low_len: usize, mid_len: usize) {
        while self.low.len() > low_len {
            let k = self.low.pop_last().expect("non-empty");
            self.mid.insert(k);
        }
        while self.low.len() < low_len {
            let k = match self.mid.pop_first() {
                Some(k) => k,
                None => self.high.pop_first().expect("low_len is within the window"),
            };
            self.low.insert(k);
        }
        while self.mid.len() > mid_len {
            let k = self.mid.pop_last().expect("non-empty");
            self.high.insert(k);
        }
        while self.mid.len() < mid_len {
            let k = self.high.pop_first().expect("low_len + mid_len is within the window");
            self.mid.insert(k);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Against sorting the window: the same order statistics, at every
        /// step, with repeats, for any pair of ranks.
        #[test]
        fn matches_a_sorted_copy_of_the_window(
            values in proptest::collection::vec(0i64..50, 1..300),
            capacity in 1usize..40,
            ranks in proptest::collection::vec((0usize..45, 0usize..45), 1..300),
        ) {
            let mut w = OrderWindow::new(capacity);
            let mut reference: VecDeque<i64> = VecDeque::new();
            for (i, v) in values.iter().enumerate() {
                w.push(Time(*v));
                if reference.len() == capacity {
                    reference.pop_front();
                }
                reference.push_back(*v);
                let mut sorted: Vec<i64> = reference.iter().copied().collect();
                sorted.sort_unstable();
                let (a, b) = ranks[i % ranks.len()];
                let n = sorted.len();
                let got = w.order_stats(a, b).expect("non-empty");
                prop_assert_eq!(got, (Time(sorted[a.min(n - 1)]), Time(sorted[b.min(n - 1)])));
                prop_assert_eq!(w.len(), n);
            }
        }
    }
}
