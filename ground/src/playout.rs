//! The adaptive playout delay (SPEC section 3): how far ahead of its issue
//! time a command is stamped to act. From the measured one-way forward delays
//! (the vehicle reports when each command arrived, the clock estimate maps
//! that to the ground clock) it tracks a high quantile plus a margin, so that
//! almost no command arrives after its apply time. It starts at the
//! configured nominal delay and moves smoothly: up at `rise_rate`, down at
//! `fall_rate` (below 1 s/s, so apply times never go backwards).
//!
//! Also here: [`DelayHistogram`], the per-direction one-way delay
//! percentiles the metrics report.

use crate::error::{positive, within, ConfigError};
use crate::order_window::OrderWindow;
use serde::{Deserialize, Serialize};
use teleop_protocol::Time;

/// `[ground.playout]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlayoutConfig {
    /// Follow the measured forward delays; false keeps the nominal delay
    /// for the whole run (the thesis's constant `tau_f`). Default true.
    pub adaptive: bool,
    /// The quantile of the forward delays tracked, in (0, 1). Default 0.995.
    pub quantile: f64,
    /// Added to the quantile [s]. Default 0: the clock estimate's error
    /// cancels (the measured delays and the apply times go through the same
    /// estimate), apply times are put on the vehicle's step grid, and a
    /// constant-delay link then keeps exactly its delay (the thesis's runs).
    pub margin_s: f64,
    /// Also added: this fraction of the spread between the median and the
    /// tracked quantile. Delays that come in correlated runs (a FIFO link,
    /// a queue building up) are late together; the spread says how wide
    /// such runs swing. Default 0.5.
    pub spread_margin: f64,
    /// Also added: this many control periods, so that a command whose
    /// packet is lost still arrives on time inside the next ones' repeats
    /// (each command repeats the twelve before it; the next arrives one
    /// period later). Default 2 (a burst of two lost packets).
    pub repeat_margin_periods: f64,
    /// Forward-delay samples the quantile is taken over (the newest). Default 2000.
    pub window_samples: usize,
    /// Samples needed before the delay moves from its nominal start. Default 20.
    pub min_samples: usize,
    /// Fastest rise [s per s]. Default 1.0: a delay step is followed within
    /// its own size in time.
    pub rise_rate: f64,
    /// Fastest fall [s per s], below 1 so apply times never go backwards.
    /// Default 0.02.
    pub fall_rate: f64,
    /// Largest playout delay [s]. Default 5.
    pub max_s: f64,
}

impl Default for PlayoutConfig {
    fn default() -> Self {
        PlayoutConfig {
            adaptive: true,
            quantile: 0.995,
            margin_s: 0.0,
            spread_margin: 0.5,
            repeat_margin_periods: 2.0,
            window_samples: 2000,
            min_samples: 20,
            rise_rate: 1.0,
            fall_rate: 0.02,
            max_s: 5.0,
        }
    }
}

impl PlayoutConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        within("quantile", self.quantile, 1e-6, 1.0 - 1e-9)?;
        within("margin_s", self.margin_s, 0.0, 10.0)?;
        within("spread_margin", self.spread_margin, 0.0, 10.0)?;
        within("repeat_margin_periods", self.repeat_margin_periods, 0.0, 100.0)?;
        if self.window_samples == 0 || self.window_samples > 1_000_000 {
            return Err(ConfigError::invalid(
                "window_samples",
                format!("must be in 1..=1000000, got {}", self.window_samples),
            ));
        }
        if self.min_samples == 0 || self.min_samples > self.window_samples {
            return Err(ConfigError::invalid(
                "min_samples",
                format!("must be in 1..=window_samples ({}), got {}", self.window_samples, self.min_samples),
            ));
        }
        positive("rise_rate", self.rise_rate)?;
        within("fall_rate", self.fall_rate, 1e-9, 0.999)?;
        positive("max_s", self.max_s)
    }
}

/// Recompute the quantile after this many new samples (once an O(n) select;
/// kept since, so the delays, and every run's numbers, stay as they were).
const RECOMPUTE_EVERY: usize = 4;

/// One vehicle's playout delay.
#[derive(Debug, Clone)]
pub struct PlayoutDelay {
    config: PlayoutConfig,
    current: Time,
    target: Time,
    /// Upper bound imposed from outside (the chapter-5 certificate), if any.
    cap: Option<Time>,
    samples: OrderWindow,
    /// `margin_s` plus `repeat_margin_periods` control periods.
    margin: Time,
    since_recompute: usize,
    last_update: Option<Time>,
    start: Time,
    max: Time,
}

impl PlayoutDelay {
    pub fn new(config: &PlayoutConfig, nominal: Time) -> PlayoutDelay {
        PlayoutDelay {
            config: config.clone(),
            current: nominal,
            target: nominal,
            cap: None,
            samples: OrderWindow::new(config.window_samples),
            margin: Time::from_secs_f64(config.margin_s),
            since_recompute: 0,
            last_update: None,
            start: nominal,
            max: nominal,
        }
    }

    /// The control period of the commands it stamps (for `repeat_margin_periods`).
    pub fn with_control_period(mut self, period: Time) -> PlayoutDelay {
        let repeats = Time::from_secs_f64(period.as_secs_f64() * self.config.repeat_margin_periods);
        self.margin = Time::from_secs_f64(self.config.margin_s).saturating_add(repeats);
        self
    }

    /// One measured forward delay (command or ping, issue to arrival, ground clock).
    /// Non-positive delays (a clock estimate still settling) are kept: they
    /// are part of what the quantile must cover, and only lower it.
    pub fn on_forward_delay(&mut self, delay: Time) {
        if !self.config.adaptive {
            return;
        }
        self.samples.push(delay);
        self.since_recompute += 1;
        if self.samples.len() < self.config.min_samples {
            // Too few for a quantile: cover the largest delay seen so far
            // (never below the nominal start), so the first commands are
            // not late on a link slower than configured.
            let wanted = delay.saturating_add(self.margin);
            self.target = self.target.max(wanted.min(Time::from_secs_f64(self.config.max_s)));
        }
        if self.samples.len() >= self.config.min_samples && self.since_recompute >= RECOMPUTE_EVERY {
            self.since_recompute = 0;
            let last = self.samples.len() - 1;
            let rank = ((last as f64 * self.config.quantile).ceil() as usize).min(last);
            let Some((q, median)) = self.samples.order_stats(rank, last / 2) else { return };
            // Zero for a quantile below the median.
            let spread = q.saturating_sub(median).max(Time::ZERO);
            let wanted = q
                .saturating_add(self.margin)
                .saturating_add(Time::from_secs_f64(spread.as_secs_f64() * self.config.spread_margin));
            self.target = wanted.clamp(Time::ZERO, Time::from_secs_f64(self.config.max_s));
        }
    }

    /// Enough samples for the quantile (always true when not adaptive).
    pub fn has_estimate(&self) -> bool {
        !self.config.adaptive || self.samples.len() >= self.config.min_samples
    }

    /// Caps the delay (e.g. at the chapter-5 certified bound); `None` lifts it.
    pub fn set_cap(&mut self, cap: Option<Time>) {
        self.cap = cap;
    }

    /// The delay the target would have without the cap.
    pub fn uncapped_target(&self) -> Time {
        self.target
    }

    /// Whether the cap holds the delay below what the measurements ask for.
    pub fn capped(&self) -> bool {
        self.cap.is_some_and(|c| self.target > c)
    }

    /// Moves the delay toward its target, rate-limited, and returns it.
    /// The first call (the first command) starts at the goal itself: no
    /// command was stamped before, so there is nothing to move smoothly from.
    pub fn advance(&mut self, now: Time) -> Time {
        let goal = match self.cap {
            Some(cap) => self.target.min(cap),
            None => self.target,
        };
        let Some(last) = self.last_update.replace(now) else {
            self.current = goal;
            self.max = self.max.max(goal);
            return goal;
        };
        let dt_s = (now - last).as_secs_f64().max(0.0);
        let current_s = self.current.as_secs_f64();
        let goal_s = goal.as_secs_f64();
        let next_s = if goal_s > current_s {
            (current_s + self.config.rise_rate * dt_s).min(goal_s)
        } else {
            (current_s - self.config.fall_rate * dt_s).max(goal_s)
        };
        self.current = Time::from_secs_f64(next_s);
        self.max = self.max.max(self.current);
        self.current
    }

    pub fn current(&self) -> Time {
        self.current
    }

    pub fn start(&self) -> Time {
        self.start
    }

    pub fn max(&self) -> Time {
        self.max
    }
}

/// Log-spaced histogram of one-way delays: 1 % wide buckets from 10 us to
/// 100 s (about 1,600 counters), so percentiles of a whole run cost fixed
/// memory; values are reported at their bucket's upper edge (within 1 %).
#[derive(Debug, Clone, PartialEq)]
pub struct DelayHistogram {
    counts: Vec<u64>,
    below: u64,
    total: u64,
    max: Time,
}

const HIST_MIN_S: f64 = 1e-5;
const HIST_RATIO: f64 = 1.01;
const HIST_BUCKETS: usize = 1620; // 1.01^1620 * 1e-5 s = 100 s

impl Default for DelayHistogram {
    fn default() -> Self {
        DelayHistogram { counts: vec![0; HIST_BUCKETS], below: 0, total: 0, max: Time::ZERO }
    }
}

impl DelayHistogram {
    pub fn record(&mut self, delay: Time) {
        self.total += 1;
        self.max = self.max.max(delay);
        let s = delay.as_secs_f64();
        if s < HIST_MIN_S {
            self.below += 1;
            return;
        }
        let i = ((s / HIST_MIN_S).ln() / HIST_RATIO.ln()).floor() as usize;
        self.counts[i.min(HIST_BUCKETS - 1)] += 1;
    }

    pub fn count(&self) -> u64 {
        self.total
    }

    pub fn max(&self) -> Time {
        self.max
    }

    /// The percentiles the metrics report, as the wire carries them.
    pub fn summary(&self) -> teleop_protocol::DelaySummary {
        let q = |q: f64| self.quantile(q).unwrap_or(Time::ZERO);
        teleop_protocol::DelaySummary {
            samples: self.total,
            p50: q(0.5),
            p90: q(0.9),
            p99: q(0.99),
            p99_5: q(0.995),
            max: self.max,
        }
    }

    /// The delay below which a fraction `q` of the samples lie (`None` when empty).
    pub fn quantile(&self, q: f64) -> Option<Time> {
        if self.total == 0 {
            return None;
        }
        let rank = ((self.total as f64 * q.clamp(0.0, 1.0)).ceil() as u64).max(1);
        let mut seen = self.below;
        if seen >= rank {
            return Some(Time::from_secs_f64(HIST_MIN_S).min(self.max));
        }
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                let edge = Time::from_secs_f64(HIST_MIN_S * HIST_RATIO.powi(i as i32 + 1));
                return Some(edge.min(self.max));
            }
        }
        Some(self.max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(v: f64) -> Time {
        Time::from_secs_f64(v * 1e-3)
    }

    #[test]
    fn tracks_the_quantile_plus_margin_rising_fast_falling_slowly() {
        let config = PlayoutConfig {
            window_samples: 1000,
            margin_s: 0.005,
            spread_margin: 0.0,
            ..PlayoutConfig::default()
        };
        let mut p = PlayoutDelay::new(&config, ms(100.0));
        // Delays 100..=199 ms, uniformly: p99.5 is 199 ms; plus 5 ms margin.
        for i in 0..1000 {
            p.on_forward_delay(ms(100.0 + (i % 100) as f64));
        }
        let mut now = Time::ZERO;
        p.advance(now);
        // Rises at 1 s/s: 104 ms to go takes 104 ms (10 ms steps, 11 of them).
        for _ in 0..11 {
            now += ms(10.0);
            p.advance(now);
        }
        assert!((p.current().as_secs_f64() - 0.204).abs() < 1e-6, "{:?}", p.current());
        // The link calms down to a constant 50 ms: the target falls to 55 ms,
        // the delay follows at 0.02 s/s and never faster.
        for _ in 0..2000 {
            p.on_forward_delay(ms(50.0));
        }
        let before = p.current();
        now += Time::from_secs_f64(1.0);
        p.advance(now);
        let fell = (before - p.current()).as_secs_f64();
        assert!((fell - 0.02).abs() < 1e-6, "fell {fell} s in 1 s");
        for _ in 0..20 {
            now += Time::from_secs_f64(1.0);
            p.advance(now);
        }
        assert!((p.current().as_secs_f64() - 0.055).abs() < 1e-6, "{:?}", p.current());
        assert!((p.max().as_secs_f64() - 0.204).abs() < 1e-6);
        assert_eq!(p.start(), ms(100.0));
    }

    #[test]
    fn a_cap_holds_the_delay_and_says_so() {
        let config = PlayoutConfig { margin_s: 0.005, spread_margin: 0.0, ..PlayoutConfig::default() };
        let mut p = PlayoutDelay::new(&config, ms(100.0));
        for _ in 0..100 {
            p.on_forward_delay(ms(300.0));
        }
        p.set_cap(Some(ms(150.0)));
        p.advance(Time::ZERO);
        p.advance(Time::from_secs_f64(1.0));
        assert_eq!(p.current(), ms(150.0));
        assert!(p.capped());
        p.set_cap(None);
        p.advance(Time::from_secs_f64(2.0));
        assert_eq!(p.current(), ms(305.0));
        assert!(!p.capped());
    }

    #[test]
    fn the_spread_between_median_and_quantile_widens_the_margin() {
        let config = PlayoutConfig { margin_s: 0.005, ..PlayoutConfig::default() };
        let mut p = PlayoutDelay::new(&config, ms(100.0));
        // 100..=199 ms: median ~149.5, p99.5 199: spread ~49.5 ms, half of it added.
        for i in 0..2000 {
            p.on_forward_delay(ms(100.0 + (i % 100) as f64));
        }
        p.advance(Time::ZERO);
        p.advance(Time::from_secs_f64(1.0));
        let want = 0.199 + 0.005 + 0.5 * (0.199 - 0.149);
        assert!((p.current().as_secs_f64() - want).abs() < 1.5e-3, "{:?} vs {want}", p.current());
    }

    #[test]
    fn before_enough_samples_the_largest_delay_seen_is_covered() {
        let config = PlayoutConfig { margin_s: 0.0, min_samples: 20, ..PlayoutConfig::default() };
        let mut p = PlayoutDelay::new(&config, ms(100.0));
        for d in [90.0, 140.0, 120.0] {
            p.on_forward_delay(ms(d));
        }
        p.advance(Time::ZERO);
        assert_eq!(p.advance(Time::from_secs_f64(1.0)), ms(140.0), "the largest of three");
        // Lower samples alone never take it below the nominal start.
        let mut q = PlayoutDelay::new(&config, ms(100.0));
        q.on_forward_delay(ms(50.0));
        q.advance(Time::ZERO);
        assert_eq!(q.advance(Time::from_secs_f64(1.0)), ms(100.0));
    }

    #[test]
    fn fixed_playout_ignores_measurements() {
        let config = PlayoutConfig { adaptive: false, ..PlayoutConfig::default() };
        let mut p = PlayoutDelay::new(&config, ms(100.0));
        for _ in 0..500 {
            p.on_forward_delay(ms(400.0));
        }
        p.advance(Time::ZERO);
        assert_eq!(p.advance(Time::from_secs_f64(5.0)), ms(100.0));
    }

    #[test]
    fn histogram_percentiles_within_one_percent() {
        let mut h = DelayHistogram::default();
        assert_eq!(h.quantile(0.5), None);
        for i in 1..=1000 {
            h.record(ms(i as f64));
        }
        for (q, want_ms) in [(0.5, 500.0), (0.9, 900.0), (0.99, 990.0)] {
            let got = h.quantile(q).unwrap().as_secs_f64() * 1e3;
            // 1 % buckets, reported at the upper edge: within [want, 1.01 want].
            assert!(got >= want_ms * 0.999 && got <= want_ms * 1.0101, "q{q}: {got} ms");
        }
        assert_eq!(h.quantile(1.0), Some(ms(1000.0)));
        assert_eq!(h.count(), 1000);
    }
}
