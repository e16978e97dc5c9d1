//! The measurement hold: the backward path's twin of the playout delay
//! (SPEC section 3). The station holds each state until it is a high
//! quantile of the measured backward delays old (ground clock) and only then
//! gives it to the predictor, oldest first.
//!
//! Why: without it the predictor starts each tick from the newest state
//! that happens to have arrived, whose age swings with the backward jitter
//! (20 ms normal jitter at 1 kHz: most states arrive out of order, and the
//! newest is anywhere from 0 to 80 ms younger than the one before it). Any
//! model error then reaches the prediction over a horizon that changes
//! every tick, so the prediction jumps from tick to tick, and a controller
//! that adapts or filters on it reads the jumps as motion (chapter 4's
//! adaptive law at 0.5 s each way: the predicted position's second
//! difference was 50 to 100 times rougher with backward jitter than with
//! forward jitter only). Held to a constant age, the measurements reach the
//! predictor one per sample period over a constant horizon, reordered ones
//! included, for the price of the quantile's margin over the median delay.

use crate::error::{positive, within, ConfigError};
use crate::playout::{PlayoutConfig, PlayoutDelay};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use teleop_protocol::{State, Time};

/// `[ground.measurement_hold]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MeasurementHoldConfig {
    /// Hold the states; false gives each to the predictor as it arrives
    /// (the newest by sequence only). Default false. Only with the replay
    /// predictor: the chapter-5 predictor and its certificate take the
    /// nominal backward delay `tau_b` as the measurements' age.
    pub enabled: bool,
    /// The quantile of the backward delays held to, in (0, 1). Default 0.99.
    pub quantile: f64,
    /// Backward-delay samples the quantile is taken over (the newest).
    /// Default 2000.
    pub window_samples: usize,
    /// Samples needed before the hold moves from its start, the nominal
    /// backward delay. Default 20.
    pub min_samples: usize,
    /// Fastest rise of the hold [s per s]. Default 1.0.
    pub rise_rate: f64,
    /// Fastest fall [s per s]. Default 0.02: the horizon shortens slowly.
    pub fall_rate: f64,
    /// Longest hold [s]. Default 5.
    pub max_s: f64,
}

impl Default for MeasurementHoldConfig {
    fn default() -> Self {
        MeasurementHoldConfig {
            enabled: false,
            quantile: 0.99,
            window_samples: 2000,
            min_samples: 20,
            rise_rate: 1.0,
            fall_rate: 0.02,
            max_s: 5.0,
        }
    }
}

impl MeasurementHoldConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.playout().validate()?;
        within("quantile", self.quantile, 1e-6, 1.0 - 1e-9)?;
        positive("max_s", self.max_s)
    }

    /// The same tracker as the forward playout delay, without its margins:
    /// a state that comes after its hold is given at once, late, and costs
    /// nothing but that tick's horizon.
    fn playout(&self) -> PlayoutConfig {
        PlayoutConfig {
            adaptive: true,
            quantile: self.quantile,
            margin_s: 0.0,
            spread_margin: 0.0,
            repeat_margin_periods: 0.0,
            window_samples: self.window_samples,
            min_samples: self.min_samples,
            rise_rate: self.rise_rate,
            fall_rate: self.fall_rate,
            max_s: self.max_s,
        }
    }
}

/// Most states held per vehicle (5 s of hold at 1 kHz is 5,000): past it the
/// oldest is superseded by the newer ones and never given, as the unheld
/// station supersedes the states that arrive before the clock is known. It
/// bounds the memory a vehicle's states take while the station cannot
/// release them (waiting for a clock estimate that never comes).
const MAX_HELD: usize = 8192;

/// One vehicle's held states, sorted by sample time (vehicle clock).
#[derive(Debug, Clone)]
pub struct MeasurementHold {
    delay: PlayoutDelay,
    held: VecDeque<State>,
    /// Sample time (vehicle clock) of the last state given to the predictor.
    released_up_to: Option<Time>,
}

impl MeasurementHold {
    /// A hold starting at `nominal` (the nominal backward delay).
    pub fn new(config: &MeasurementHoldConfig, nominal: Time) -> MeasurementHold {
        MeasurementHold {
            delay: PlayoutDelay::new(&config.playout(), nominal),
            held: VecDeque::new(),
            released_up_to: None,
        }
    }

    /// One measured backward delay (sample to receipt, ground clock).
    pub fn on_backward_delay(&mut self, delay: Time) {
        self.delay.on_forward_delay(delay);
    }

    /// Holds `state`; false (not held) when it was sampled at or before the
    /// last state given to the predictor: it came after its hold, too late
    /// to be used.
    pub fn push(&mut self, state: State) -> bool {
        let t = state.sample_time_vehicle;
        if self.released_up_to.is_some_and(|r| t <= r) {
            return false;
        }
        let i = self.held.partition_point(|s| s.sample_time_vehicle <= t);
        self.held.insert(i, state);
        if self.held.len() > MAX_HELD {
            self.held.pop_front();
        }
        true
    }

    /// Moves the hold toward its target (rate-limited) and returns it.
    pub fn advance(&mut self, now_ground: Time) -> Time {
        self.delay.advance(now_ground)
    }

    /// The hold as last advanced.
    pub fn current(&self) -> Time {
        self.delay.current()
    }

    /// Pops the next state due at `now_ground` with hold `hold`: sampled
    /// (mapped to the ground clock by `ground_from_vehicle`) at least `hold`
    /// before, oldest first. The
    /// first state is due at once: the predictor has nothing to start from,
    /// and no earlier horizon to keep level with (a ground that knows the
    /// initial state is given it at the start, not a hold later).
    pub fn pop_due(
        &mut self,
        now_ground: Time,
        hold: Time,
        ground_from_vehicle: impl Fn(Time) -> Time,
    ) -> Option<State> {
        let front = self.held.front()?;
        let due = self.released_up_to.is_none()
            || ground_from_vehicle(front.sample_time_vehicle).saturating_add(hold) <= now_ground;
        if !due {
            return None;
        }
        let state = self.held.pop_front()?;
        self.released_up_to = Some(state.sample_time_vehicle);
        Some(state)
    }

    /// Drops the held states sampled after `limit_vehicle` (vehicle clock),
    /// returning how many: a sample time after its receipt is refused once
    /// the clock mapping is known.
    pub fn drop_sampled_after(&mut self, limit_vehicle: Time) -> usize {
        let keep = self.held.partition_point(|s| s.sample_time_vehicle <= limit_vehicle);
        let dropped = self.held.len() - keep;
        self.held.truncate(keep);
        dropped
    }

    /// States held now.
    pub fn len(&self) -> usize {
        self.held.len()
    }

    pub fn is_empty(&self) -> bool {
        self.held.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(sample_ms: i64) -> State {
        State {
            seq: sample_ms as u64,
            sample_time_vehicle: Time::from_millis(sample_ms),
            position_m: [0.0; 3],
            velocity_m_s: [0.0; 3],
            world_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_body_rad_s: [0.0; 3],
            motor_speeds_rad_s: [0.0; 4],
            mode: teleop_protocol::VehicleMode::Remote,
            acting_cmd_seq: 0,
            acting_since_vehicle: Time::ZERO,
            arrival_cmd_seq: 0,
            arrival_vehicle: Time::ZERO,
            lease_ground_id: 0,
        }
    }

    fn ms(v: i64) -> Time {
        Time::from_millis(v)
    }

    #[test]
    fn states_come_out_in_sample_order_once_they_are_as_old_as_the_hold() {
        let mut hold = MeasurementHold::new(&MeasurementHoldConfig::default(), ms(50));
        // Arrival order 3, 1, 2 (reordered by jitter).
        for t in [3, 1, 2] {
            assert!(hold.push(state(t)));
        }
        let h = hold.advance(ms(0));
        assert_eq!(h, ms(50));
        let same = |t: Time| t;
        // The first is given at once; then each when it is 50 ms old.
        assert_eq!(hold.pop_due(ms(10), h, same).map(|s| s.sample_time_vehicle), Some(ms(1)));
        assert!(hold.pop_due(ms(51), h, same).is_none(), "sample 2 is 49 ms old");
        let got: Vec<Time> =
            std::iter::from_fn(|| hold.pop_due(ms(52), h, same)).map(|s| s.sample_time_vehicle).collect();
        assert_eq!(got, vec![ms(2)]);
        assert_eq!(hold.len(), 1);
        // A state sampled before the last given is too late for the hold.
        assert!(!hold.push(state(2)));
        assert!(!hold.push(state(0)));
        assert!(hold.push(state(4)));
    }

    #[test]
    fn the_hold_follows_the_quantile_of_the_backward_delays_rate_limited() {
        let mut falling = MeasurementHold::new(&MeasurementHoldConfig::default(), ms(100));
        assert_eq!(falling.advance(ms(0)), ms(100));
        // Delays of 1 to 50 ms: the 0.99 quantile is 50 ms, and the hold
        // falls toward it at 0.02 s/s, 20 ms in 1 s.
        for d in 0..200 {
            falling.on_backward_delay(ms(1 + d % 50));
        }
        let f = falling.advance(ms(1000));
        assert!((f.as_secs_f64() - 0.080).abs() < 1e-6, "{f:?}");
        assert_eq!(falling.advance(ms(10_000)), ms(50));
        let mut rising = MeasurementHold::new(&MeasurementHoldConfig::default(), ms(10));
        assert_eq!(rising.advance(ms(0)), ms(10));
        for d in 0..200 {
            rising.on_backward_delay(ms(200 + d % 7));
        }
        // Rises at 1 s/s: 100 ms later it is 110 ms, and then the quantile.
        let r = rising.advance(ms(100));
        assert!((r.as_secs_f64() - 0.110).abs() < 1e-6, "{r:?}");
        assert_eq!(rising.advance(ms(1000)), ms(206));
        assert_eq!(rising.current(), ms(206));
    }

    #[test]
    fn states_sampled_after_a_limit_are_dropped_and_counted() {
        let mut hold = MeasurementHold::new(&MeasurementHoldConfig::default(), ms(0));
        for t in [1, 5, 9, i64::MAX / 2_000_000] {
            hold.push(state(t));
        }
        assert_eq!(hold.drop_sampled_after(ms(5)), 2);
        assert_eq!(hold.len(), 2);
    }

    #[test]
    fn a_hold_never_keeps_more_than_its_bound() {
        // Never released (a station waiting for a clock estimate): the
        // newest MAX_HELD are kept, the oldest superseded.
        let mut hold = MeasurementHold::new(&MeasurementHoldConfig::default(), ms(1_000_000));
        for t in 0..(MAX_HELD as i64 + 10) {
            assert!(hold.push(state(t)));
        }
        assert_eq!(hold.len(), MAX_HELD);
        let h = hold.advance(ms(0));
        // The first given is the oldest kept.
        assert_eq!(hold.pop_due(ms(0), h, |t| t).map(|s| s.sample_time_vehicle), Some(ms(10)));
        assert!(hold.pop_due(ms(0), h, |t| t).is_none());
    }

    #[test]
    fn bad_settings_are_refused_by_name() {
        let bad = MeasurementHoldConfig { quantile: 1.5, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("quantile"));
        let bad = MeasurementHoldConfig { min_samples: 0, ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("min_samples"));
    }
}
