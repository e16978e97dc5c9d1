//! The sans-I/O delay line of one direction (SPEC section 2, architecture
//! rule 1): packets go in with `push(now, ..)`, come out with
//! `pop_ready(now)`; time is always an argument, randomness comes from the
//! line's own seeded ChaCha8 streams, so a run is a pure function of the
//! configuration, the seed and the push/pop calls.

use crate::config::{ConfigError, LinkConfig, LossModel, NetsimConfig, Ordering};
use crate::distribution::{DelaySampler, Distribution, EmpiricalTable};
use crate::stats::{DelayHistogram, LinkStatsReport};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::{BinaryHeap, VecDeque};
use teleop_protocol::Time;

/// A packet leaving the line, with its scheduled departure time.
#[derive(Debug, Clone, PartialEq)]
pub struct Delivery<P> {
    /// When it left the line (its scheduled time, not the `now` of the pop).
    pub deliver_at: Time,
    /// When it was pushed.
    pub pushed_at: Time,
    pub packet: P,
}

/// A copy in flight; the heap is a min-heap on `(deliver_at, order)`, so
/// copies due at the same instant leave in the order they were scheduled.
#[derive(Debug)]
struct Scheduled<P> {
    deliver_at: Time,
    order: u64,
    pushed_at: Time,
    push_index: u64,
    packet: P,
}

impl<P> PartialEq for Scheduled<P> {
    fn eq(&self, other: &Self) -> bool {
        self.deliver_at == other.deliver_at && self.order == other.order
    }
}
impl<P> Eq for Scheduled<P> {}
impl<P> PartialOrd for Scheduled<P> {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl<P> Ord for Scheduled<P> {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        // Reversed: BinaryHeap is a max-heap.
        (other.deliver_at, other.order).cmp(&(self.deliver_at, self.order))
    }
}

/// Random-stream ids: one ChaCha8 stream per impairment, so switching one
/// impairment on does not change the draws of the others.
const STREAM_DELAY: u64 = 1;
const STREAM_LOSS: u64 = 2;
const STREAM_DUPLICATE: u64 = 3;
const STREAM_REORDER: u64 = 4;

fn stream(seed: u64, id: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(id);
    rng
}

/// SplitMix64 finaliser: derives the backward link's seed from the run seed.
fn mix_seed(seed: u64) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One direction of the simulated network (netem on one interface). See
/// [`LinkConfig`] for the order in which impairments apply.
#[derive(Debug)]
pub struct DelayLine<P> {
    // Configuration, converted once.
    outages: Vec<(Time, Time)>,
    loss_model: LossModel,
    loss_p: f64,
    loss_r: f64,
    loss_in_bad: f64,
    loss_in_good: f64,
    duplicate: f64,
    reorder: f64,
    reorder_gap: u32,
    rate_bytes_per_s: f64,
    overhead_bytes: usize,
    queue_limit: usize,
    ordering: Ordering,
    // Random state.
    sampler: DelaySampler,
    delay_rng: ChaCha8Rng,
    loss_rng: ChaCha8Rng,
    duplicate_rng: ChaCha8Rng,
    reorder_rng: ChaCha8Rng,
    gilbert_bad: bool,
    /// netem's reorder `counter`: copies delayed normally since the last
    /// reordered one.
    reorder_counter: u32,
    // Queues. Copies in flight are split in two: those scheduled due no
    // sooner than every copy scheduled before them (all of them under a
    // constant delay or FIFO ordering) queue in order at O(1); the copies
    // that overtake go to a heap. A pop takes the earlier of the two fronts,
    // so copies leave in the same `(deliver_at, order)` order as from one
    // heap.
    in_order: VecDeque<Scheduled<P>>,
    overtaking: BinaryHeap<Scheduled<P>>,
    /// Serialisation end times of copies still in the rate limiter.
    transmitter: VecDeque<Time>,
    transmitter_free_at: Time,
    last_departure: Time,
    next_order: u64,
    next_push_index: u64,
    max_delivered_push_index: Option<u64>,
    // Statistics.
    stats: LinkStatsReport,
    histogram: DelayHistogram,
}

impl<P: Clone> DelayLine<P> {
    /// Builds a line from a validated configuration; reads `table_path` for
    /// `distribution = "empirical"`.
    pub fn new(config: &LinkConfig, seed: u64) -> Result<DelayLine<P>, ConfigError> {
        let table = if config.distribution == Distribution::Empirical {
            config.validate_fields()?;
            Some(config.load_table()?)
        } else {
            None
        };
        Self::with_table(config, table, seed)
    }

    /// As [`new`](Self::new) but with the empirical table supplied by the
    /// caller (no file I/O); `table` is needed only for `empirical`, and
    /// then `table_path` is not read (it may be absent).
    pub fn with_table(
        config: &LinkConfig,
        table: Option<EmpiricalTable>,
        seed: u64,
    ) -> Result<DelayLine<P>, ConfigError> {
        let mut check = config.clone();
        if config.distribution == Distribution::Empirical {
            if table.is_none() {
                return Err(ConfigError::invalid(
                    "table_path",
                    "is required with distribution = \"empirical\"",
                ));
            }
            check.table_path.get_or_insert_with(|| "<supplied table>".into());
        }
        check.validate_fields()?;
        let table = if config.distribution == Distribution::Empirical { table } else { None };
        Ok(DelayLine {
            outages: config
                .outages
                .iter()
                .map(|[start, end]| (Time::from_secs_f64(*start), Time::from_secs_f64(*end)))
                .collect(),
            loss_model: config.loss.model,
            loss_p: config.loss.p,
            loss_r: config.loss.r_or_default(),
            loss_in_bad: config.loss.one_minus_h,
            loss_in_good: config.loss.one_minus_k,
            duplicate: config.duplicate,
            reorder: config.reorder,
            reorder_gap: config.reorder_gap,
            rate_bytes_per_s: config.rate_bytes_per_s,
            overhead_bytes: config.overhead_bytes as usize,
            queue_limit: config.queue_limit_packets as usize,
            ordering: config.ordering,
            sampler: DelaySampler::new(
                config.delay_s,
                config.jitter_s,
                config.distribution,
                table,
                config.correlation,
            ),
            delay_rng: stream(seed, STREAM_DELAY),
            loss_rng: stream(seed, STREAM_LOSS),
            duplicate_rng: stream(seed, STREAM_DUPLICATE),
            reorder_rng: stream(seed, STREAM_REORDER),
            gilbert_bad: false,
            reorder_counter: 0,
            in_order: VecDeque::new(),
            overtaking: BinaryHeap::new(),
            transmitter: VecDeque::new(),
            transmitter_free_at: Time::ZERO,
            last_departure: Time::ZERO,
            next_order: 0,
            next_push_index: 0,
            max_delivered_push_index: None,
            stats: LinkStatsReport::default(),
            histogram: DelayHistogram::new(),
        })
    }

    /// Offers a packet of `size_bytes` (payload as seen by the rate limiter)
    /// to the line at `now`. `now` must not go backwards between calls.
    pub fn push(&mut self, now: Time, size_bytes: usize, packet: P) {
        self.stats.packets_in += 1;
        let push_index = self.next_push_index;
        self.next_push_index += 1;
        if self.outages.iter().any(|(start, end)| *start <= now && now < *end) {
            self.stats.outage_drops += 1;
            return;
        }
        if self.lose() {
            self.stats.lost += 1;
            return;
        }
        let duplicated = self.duplicate > 0.0 && self.duplicate_rng.random::<f64>() < self.duplicate;
        if duplicated {
            self.stats.duplicated += 1;
            self.schedule(now, size_bytes, push_index, packet.clone());
        }
        self.schedule(now, size_bytes, push_index, packet);
    }

    /// Steps the loss model once (netem: the loss decision uses the current
    /// state, then the chain moves).
    fn lose(&mut self) -> bool {
        match self.loss_model {
            LossModel::None => false,
            LossModel::Bernoulli => self.loss_p > 0.0 && self.loss_rng.random::<f64>() < self.loss_p,
            LossModel::GilbertElliott => {
                let loss_probability = if self.gilbert_bad { self.loss_in_bad } else { self.loss_in_good };
                let lost = self.loss_rng.random::<f64>() < loss_probability;
                let switch = if self.gilbert_bad { self.loss_r } else { self.loss_p };
                if self.loss_rng.random::<f64>() < switch {
                    self.gilbert_bad = !self.gilbert_bad;
                }
                lost
            }
        }
    }

    /// Rate limiter, reordering, delay and ordering for one copy.
    fn schedule(&mut self, now: Time, size_bytes: usize, push_index: u64, packet: P) {
        let mut ready = now;
        if self.rate_bytes_per_s > 0.0 {
            while self.transmitter.front().is_some_and(|end| *end <= now) {
                self.transmitter.pop_front();
            }
            if self.transmitter.len() >= self.queue_limit {
                self.stats.queue_drops += 1;
                return;
            }
            let bytes = size_bytes.saturating_add(self.overhead_bytes) as f64;
            let start = self.transmitter_free_at.max(now);
            let end = start.saturating_add(Time::from_secs_f64(bytes / self.rate_bytes_per_s));
            self.transmitter_free_at = end;
            self.transmitter.push_back(end);
            ready = end;
        }
        // netem: `if (gap == 0 || counter < gap - 1 || reorder < random)`
        // delay normally and count, else send now and reset the counter.
        let reordered = self.reorder > 0.0
            && self.reorder_counter + 1 >= self.reorder_gap
            && self.reorder_rng.random::<f64>() < self.reorder;
        let mut deliver_at = if reordered {
            self.reorder_counter = 0;
            ready
        } else {
            self.reorder_counter = self.reorder_counter.saturating_add(1);
            let delay_s = self.sampler.sample_s(&mut self.delay_rng);
            ready.saturating_add(Time::from_secs_f64(delay_s))
        };
        if self.ordering == Ordering::Fifo {
            deliver_at = deliver_at.max(self.last_departure);
            self.last_departure = deliver_at;
        }
        let order = self.next_order;
        self.next_order += 1;
        let item = Scheduled { deliver_at, order, pushed_at: now, push_index, packet };
        // `order` grows with each copy, so due no sooner than the last
        // in-order copy means later in `(deliver_at, order)`.
        if self.in_order.back().is_none_or(|last| last.deliver_at <= deliver_at) {
            self.in_order.push_back(item);
        } else {
            self.overtaking.push(item);
        }
    }

    /// The next copy due at or before `now`, earliest first, with its times.
    pub fn pop_next(&mut self, now: Time) -> Option<Delivery<P>> {
        if self.earliest()?.deliver_at > now {
            return None;
        }
        let item = self.pop_earliest()?;
        self.stats.packets_out += 1;
        match self.max_delivered_push_index {
            Some(max) if item.push_index < max => self.stats.reordered += 1,
            Some(max) if item.push_index == max => {}
            _ => self.max_delivered_push_index = Some(item.push_index),
        }
        self.histogram.record(item.deliver_at.saturating_sub(item.pushed_at));
        Some(Delivery { deliver_at: item.deliver_at, pushed_at: item.pushed_at, packet: item.packet })
    }

    /// Appends every copy due at or before `now` to `out`, earliest first
    /// (reuse `out` to stay allocation-free).
    pub fn pop_ready_into(&mut self, now: Time, out: &mut Vec<P>) {
        while let Some(delivery) = self.pop_next(now) {
            out.push(delivery.packet);
        }
    }

    /// Every copy due at or before `now`, earliest first.
    pub fn pop_ready(&mut self, now: Time) -> Vec<P> {
        let mut out = Vec::new();
        self.pop_ready_into(now, &mut out);
        out
    }
}

impl<P> DelayLine<P> {
    /// The earliest copy in flight: the front of whichever queue holds it.
    fn earliest(&self) -> Option<&Scheduled<P>> {
        match (self.in_order.front(), self.overtaking.peek()) {
            (Some(a), Some(b)) => {
                Some(if (a.deliver_at, a.order) <= (b.deliver_at, b.order) { a } else { b })
            }
            (a, b) => a.or(b),
        }
    }

    fn pop_earliest(&mut self) -> Option<Scheduled<P>> {
        let from_heap = match (self.in_order.front(), self.overtaking.peek()) {
            (Some(a), Some(b)) => (b.deliver_at, b.order) < (a.deliver_at, a.order),
            (None, Some(_)) => true,
            _ => false,
        };
        if from_heap {
            self.overtaking.pop()
        } else {
            self.in_order.pop_front()
        }
    }

    /// When the earliest copy in flight is due (a lockstep runner can jump
    /// its clock there); `None` when the line is empty.
    pub fn next_ready_time(&self) -> Option<Time> {
        self.earliest().map(|item| item.deliver_at)
    }

    /// Copies scheduled but not yet popped.
    pub fn in_flight(&self) -> usize {
        self.in_order.len() + self.overtaking.len()
    }

    /// Cumulative statistics, with delay percentiles as of now.
    pub fn stats(&self) -> LinkStatsReport {
        let [p50, p90, p99] = self.histogram.quantiles([0.5, 0.9, 0.99]);
        LinkStatsReport {
            delay_p50: p50,
            delay_p90: p90,
            delay_p99: p99,
            delay_max: self.histogram.max(),
            ..self.stats
        }
    }
}

/// Both directions, built from one run seed.
#[derive(Debug)]
pub struct NetsimLines<F, B> {
    /// Ground to vehicle.
    pub forward: DelayLine<F>,
    /// Vehicle to ground.
    pub backward: DelayLine<B>,
}

impl NetsimConfig {
    /// Builds both lines: forward with `seed`, backward with a seed derived
    /// from it (SplitMix64), so the two directions are independent.
    pub fn build_lines<F: Clone, B: Clone>(&self, seed: u64) -> Result<NetsimLines<F, B>, ConfigError> {
        Ok(NetsimLines {
            forward: DelayLine::new(&self.forward, seed).map_err(|e| e.prefixed("forward"))?,
            backward: DelayLine::new(&self.backward, mix_seed(seed)).map_err(|e| e.prefixed("backward"))?,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Copies leave in `(deliver_at, order)` order whichever queue holds
    /// them, as from one heap: pushed 1 ms apart through 2 ms of normal
    /// jitter, with netem reordering sending some at once, about half
    /// overtake (the heap) and the rest queue in order; FIFO never
    /// overtakes.
    #[test]
    fn the_two_queues_release_copies_as_one_heap_would() {
        for (ordering, distribution) in [
            (Ordering::Overtake, Distribution::Normal),
            (Ordering::Overtake, Distribution::ParetoNormal),
            (Ordering::Fifo, Distribution::Normal),
        ] {
            let config = LinkConfig {
                delay_s: 0.02,
                jitter_s: 0.002,
                distribution,
                ordering,
                // netem reordering is refused with FIFO ordering.
                reorder: if ordering == Ordering::Overtake { 0.05 } else { 0.0 },
                ..LinkConfig::default()
            };
            let mut line = DelayLine::new(&config, 3).unwrap();
            let n = 5_000u64;
            let mut out = Vec::new();
            let (mut saw_in_order, mut saw_overtaking) = (false, false);
            for i in 0..n {
                let now = Time::from_millis(i as i64);
                while let Some(d) = line.pop_next(now) {
                    out.push((d.deliver_at, d.packet));
                }
                line.push(now, 100, i);
                saw_in_order |= !line.in_order.is_empty();
                saw_overtaking |= !line.overtaking.is_empty();
                assert_eq!(line.in_flight() as u64, i + 1 - out.len() as u64);
            }
            while let Some(t) = line.next_ready_time() {
                while let Some(d) = line.pop_next(t) {
                    out.push((d.deliver_at, d.packet));
                }
            }
            assert!(saw_in_order, "{ordering:?} {distribution:?}: nothing queued in order");
            assert_eq!(saw_overtaking, ordering == Ordering::Overtake, "{ordering:?} {distribution:?}");
            assert_eq!(out.len() as u64, n);
            // One copy each (no duplication), pushed in packet order, so
            // `order` follows the packet: the departures must be sorted.
            assert!(
                out.windows(2).all(|w| w[0] < w[1]),
                "{ordering:?} {distribution:?}: departures out of (deliver_at, order) order"
            );
        }
    }
}
