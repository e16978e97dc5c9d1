//! Per-direction link statistics and the bounded-memory delay histogram.

use teleop_protocol::{LinkStats, StatsSource, Time};

/// Cumulative statistics of one delay line since it was built.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStatsReport {
    /// Packets pushed (including those later dropped).
    pub packets_in: u64,
    /// Copies delivered by `pop_ready` (duplicates included).
    pub packets_out: u64,
    /// Dropped by the loss model.
    pub lost: u64,
    /// Extra copies made by duplication.
    pub duplicated: u64,
    /// Delivered copies that left after a copy of a packet pushed later than
    /// them (measured at delivery, whatever caused it).
    pub reordered: u64,
    /// Copies refused by the full rate-limiter queue.
    pub queue_drops: u64,
    /// Packets pushed during an outage window.
    pub outage_drops: u64,
    /// Delay (scheduled departure minus push time) percentiles over every
    /// delivered copy, nearest-rank, from a log-linear histogram: within
    /// 1/256 (0.4 %) of the exact value, exact below 256 ns. Zero when
    /// nothing was delivered.
    pub delay_p50: Time,
    pub delay_p90: Time,
    pub delay_p99: Time,
    /// Exact largest delay.
    pub delay_max: Time,
}

impl LinkStatsReport {
    /// Copies taken in (duplicates included) and not yet delivered, lost or
    /// dropped: still in flight, not lost. The one definition every runtime
    /// uses; it equals [`crate::DelayLine::in_flight`] of the line these
    /// statistics describe (`tests/impairments.rs`).
    pub fn in_flight(&self) -> u64 {
        (self.packets_in + self.duplicated)
            .saturating_sub(self.packets_out + self.lost + self.queue_drops + self.outage_drops)
    }

    /// The wire form. The wire has no outage field: `lost` there is
    /// `lost + outage_drops`; `late` and `rejected` are 0 (the delay line
    /// judges neither; the relay puts its oversized drops in `rejected`).
    pub fn to_wire(&self, source: StatsSource) -> LinkStats {
        LinkStats {
            source,
            packets_in: self.packets_in,
            packets_out: self.packets_out,
            lost: self.lost + self.outage_drops,
            duplicated: self.duplicated,
            reordered: self.reordered,
            queue_drops: self.queue_drops,
            late: 0,
            rejected: 0,
            delay_p50: self.delay_p50,
            delay_p90: self.delay_p90,
            delay_p99: self.delay_p99,
            delay_max: self.delay_max,
        }
    }
}

/// Sub-buckets per power of two above the exact range; bucket width is at
/// most 1/128 of the value, the reported midpoint within 1/256.
const SUB_BUCKETS: usize = 128;
const EXACT_BELOW: u64 = 2 * SUB_BUCKETS as u64;
/// Highest exponent of a non-negative i64 is 62.
const BUCKETS: usize = EXACT_BELOW as usize + (62 - 8 + 1) * SUB_BUCKETS;

/// Log-linear histogram of delays in nanoseconds (HDR-histogram style,
/// fixed 58 KB), so a long-running relay keeps bounded memory.
#[derive(Debug, Clone)]
pub(crate) struct DelayHistogram {
    counts: Vec<u64>,
    total: u64,
    min_ns: i64,
    max_ns: i64,
}

impl DelayHistogram {
    pub(crate) fn new() -> DelayHistogram {
        DelayHistogram { counts: vec![0; BUCKETS], total: 0, min_ns: i64::MAX, max_ns: 0 }
    }

    fn index(ns: u64) -> usize {
        if ns < EXACT_BELOW {
            return ns as usize;
        }
        let exponent = 63 - ns.leading_zeros() as usize; // >= 8
        let shift = exponent - 7;
        let mantissa = (ns >> shift) as usize; // in [128, 255]
        EXACT_BELOW as usize + (exponent - 8) * SUB_BUCKETS + (mantissa - SUB_BUCKETS)
    }

    /// Lowest value and width of bucket `index`.
    fn bucket_range(index: usize) -> (u64, u64) {
        if index < EXACT_BELOW as usize {
            return (index as u64, 1);
        }
        let k = index - EXACT_BELOW as usize;
        let exponent = 8 + k / SUB_BUCKETS;
        let mantissa = (SUB_BUCKETS + k % SUB_BUCKETS) as u64;
        let shift = exponent - 7;
        (mantissa << shift, 1u64 << shift)
    }

    pub(crate) fn record(&mut self, delay: Time) {
        let ns = delay.as_nanos().max(0);
        self.counts[Self::index(ns as u64)] += 1;
        self.total += 1;
        self.min_ns = self.min_ns.min(ns);
        self.max_ns = self.max_ns.max(ns);
    }

    pub(crate) fn max(&self) -> Time {
        Time::from_nanos(self.max_ns)
    }

    /// Nearest-rank quantiles for ascending `qs` in (0, 1].
    pub(crate) fn quantiles<const N: usize>(&self, qs: [f64; N]) -> [Time; N] {
        let mut out = [Time::ZERO; N];
        if self.total == 0 {
            return out;
        }
        let mut cumulative = 0u64;
        let mut next = 0usize;
        for (index, count) in self.counts.iter().enumerate() {
            if *count == 0 {
                continue;
            }
            cumulative += count;
            while next < N {
                let rank = ((qs[next] * self.total as f64).ceil() as u64).clamp(1, self.total);
                if cumulative < rank {
                    break;
                }
                let (low, width) = Self::bucket_range(index);
                let mid = (low + (width - 1) / 2) as i64;
                out[next] = Time::from_nanos(mid.clamp(self.min_ns, self.max_ns));
                next += 1;
            }
            if next == N {
                break;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_tile_the_range_without_gaps() {
        let mut expected_low = 0u64;
        for index in 0..BUCKETS {
            let (low, width) = DelayHistogram::bucket_range(index);
            assert_eq!(low, expected_low, "bucket {index}");
            assert_eq!(DelayHistogram::index(low), index);
            assert_eq!(DelayHistogram::index(low + width - 1), index);
            // Width at most 1/128 of the bucket's values above the exact range.
            assert!(width == 1 || width * 128 <= low, "bucket {index}");
            expected_low = low + width;
        }
        assert_eq!(DelayHistogram::index(i64::MAX as u64), BUCKETS - 1);
    }

    #[test]
    fn quantiles_are_within_histogram_precision() {
        let mut h = DelayHistogram::new();
        // 1..=10_000 microseconds: exact nearest-rank p50 = 5000 us,
        // p90 = 9000 us, p99 = 9900 us.
        for us in 1..=10_000i64 {
            h.record(Time::from_micros(us));
        }
        let [p50, p90, p99] = h.quantiles([0.5, 0.9, 0.99]);
        for (got, exact_us) in [(p50, 5000.0), (p90, 9000.0), (p99, 9900.0)] {
            let exact = exact_us * 1e3;
            // Bucket midpoint: relative error <= 1/256.
            assert!((got.as_nanos() as f64 - exact).abs() <= exact / 256.0, "{got} vs {exact}");
        }
        assert_eq!(h.max(), Time::from_millis(10));
    }
}
