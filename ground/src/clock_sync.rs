//! Ground/vehicle clock offset from ping/pong (SPEC section 3), NTP style:
//! each pong gives `offset = ((t2 - t1) + (t3 - t4)) / 2` and
//! `rtt = (t4 - t1) - (t3 - t2)`; a low-RTT filter keeps the mean of each
//! window's fastest quarter of exchanges (queueing only ever adds delay, so
//! the fastest exchanges are the least biased; averaging them removes the
//! asymmetry of symmetric jitter, which no single exchange reveals: see
//! `low_rtt_fraction`), and a least-squares line through the windows'
//! points tracks drift. The residual error is bounded by half
//! the asymmetry of the fastest exchanges (NTP's limit: a constant asymmetry
//! between the two directions cannot be observed).

use crate::error::{positive, ConfigError};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use teleop_protocol::{Pong, Time, SEQ_MAX_STEP};

/// `[ground.clock_sync]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClockSyncConfig {
    /// Length of one minimum-RTT window [s]. Default 10.
    pub window_s: f64,
    /// Windows in the drift fit. Default 12 (two minutes at the defaults).
    pub fit_windows: u32,
    /// Accepted pongs before [`ClockSync::is_synced`]. Default 3.
    pub min_samples: u32,
    /// Pongs with a longer round trip are refused [s]. Default 10: the
    /// minimum-RTT filter already prefers the fast exchanges, and a link of
    /// 1 s each way with jitter has round trips above 2 s.
    pub max_rtt_s: f64,
    /// Largest drift believed, as a rate (1e-3 = 1000 ppm). Default 1e-3.
    pub max_drift: f64,
    /// Each window's offset is the mean over its exchanges with the
    /// shortest round trips, this fraction of them (at least one). Default
    /// 0.25. The minimum-RTT sample alone (NTP's filter, fraction 0) is
    /// right for one-sided queueing jitter, where the fastest exchange is
    /// fast both ways; under symmetric (normal) jitter a round trip's sum
    /// says nothing of its asymmetry (the sum and difference of two iid
    /// normal delays are independent), so one sample keeps an offset error
    /// of `sigma / sqrt 2` (21 ms at 30 ms each way) however many pings it
    /// is chosen from, and only averaging removes it.
    pub low_rtt_fraction: f64,
}

impl Default for ClockSyncConfig {
    fn default() -> Self {
        ClockSyncConfig {
            window_s: 10.0,
            fit_windows: 12,
            min_samples: 3,
            max_rtt_s: 10.0,
            max_drift: 1e-3,
            low_rtt_fraction: 0.25,
        }
    }
}

impl ClockSyncConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("window_s", self.window_s)?;
        if self.fit_windows == 0 {
            return Err(ConfigError::invalid("fit_windows", "must be at least 1, got 0"));
        }
        positive("max_rtt_s", self.max_rtt_s)?;
        positive("max_drift", self.max_drift)?;
        if !(0.0..=1.0).contains(&self.low_rtt_fraction) {
            return Err(ConfigError::invalid(
                "low_rtt_fraction",
                format!("must be within [0, 1], got {}", self.low_rtt_fraction),
            ));
        }
        Ok(())
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Sample {
    /// Midpoint of the exchange, ground clock.
    t_ground: Time,
    /// vehicle minus ground [ns].
    offset_ns: f64,
    rtt: Time,
}

/// Most exchanges one window keeps (at 5 Hz pings a 10 s window holds 50).
const WINDOW_SAMPLES_MAX: usize = 1024;

/// Offset/drift estimator for one vehicle.
#[derive(Debug, Clone)]
pub struct ClockSync {
    config: ClockSyncConfig,
    window_start: Option<Time>,
    /// The current window's exchanges (at most [`WINDOW_SAMPLES_MAX`]).
    window: Vec<Sample>,
    /// Its representative point: the mean of its fastest exchanges.
    window_best: Option<Sample>,
    points: VecDeque<Sample>,
    accepted: u64,
    rejected: u64,
    last_seq: Option<u64>,
    /// offset(t) = offset_ref_ns + drift (t - t_ref).
    t_ref: Time,
    offset_ref_ns: f64,
    drift: f64,
}

impl ClockSync {
    pub fn new(config: &ClockSyncConfig) -> ClockSync {
        ClockSync {
            config: config.clone(),
            window_start: None,
            window: Vec::new(),
            window_best: None,
            points: VecDeque::new(),
            accepted: 0,
            rejected: 0,
            last_seq: None,
            t_ref: Time::ZERO,
            offset_ref_ns: 0.0,
            drift: 0.0,
        }
    }

    /// A pong received at `now_ground`; returns whether it was used (pongs
    /// with impossible or too long round trips, not newer than the last used
    /// one, or more than [`SEQ_MAX_STEP`] above it, are refused).
    pub fn on_pong(&mut self, now_ground: Time, pong: &Pong) -> bool {
        let (t1, t2, t3, t4) = (pong.sent_ground, pong.received_vehicle, pong.sent_vehicle, now_ground);
        // Exact or refused: a saturated difference of absurd stamps (i64::MIN,
        // i64::MAX) could pass for a short round trip.
        let Some(rtt) =
            t4.checked_sub(t1).zip(t3.checked_sub(t2)).and_then(|(total, held)| total.checked_sub(held))
        else {
            self.rejected += 1;
            return false;
        };
        // Newer than the last used, by a sane step: one absurd sequence
        // (u64::MAX) would otherwise leave every later pong "not newer".
        let fresh =
            self.last_seq.map_or(pong.seq <= SEQ_MAX_STEP, |s| pong.seq > s && pong.seq - s <= SEQ_MAX_STEP);
        if !fresh || t4 < t1 || t3 < t2 || rtt < Time::ZERO || rtt.as_secs_f64() > self.config.max_rtt_s {
            self.rejected += 1;
            return false;
        }
        self.last_seq = Some(pong.seq);
        self.accepted += 1;
        let offset_ns = ((t2.as_nanos() as f64 - t1.as_nanos() as f64)
            + (t3.as_nanos() as f64 - t4.as_nanos() as f64))
            / 2.0;
        let t_ground = Time::from_nanos(t1.as_nanos() / 2 + t4.as_nanos() / 2);
        let sample = Sample { t_ground, offset_ns, rtt };
        let window = Time::from_secs_f64(self.config.window_s);
        match self.window_start {
            Some(start) if now_ground - start < window => {}
            Some(_) => {
                if let Some(best) = self.window_best.take() {
                    self.points.push_back(best);
                    while self.points.len() > self.config.fit_windows as usize {
                        self.points.pop_front();
                    }
                }
                self.window.clear();
                self.window_start = Some(now_ground);
            }
            None => self.window_start = Some(now_ground),
        }
        if self.window.len() < WINDOW_SAMPLES_MAX {
            self.window.push(sample);
        } else if let Some(slowest) = self.window.iter_mut().max_by_key(|s| s.rtt) {
            // Full (pings far faster than the window): keep the fast ones.
            if rtt < slowest.rtt {
                *slowest = sample;
            }
        }
        self.window_best = self.window_point();
        self.refit();
        true
    }

    /// The mean over the current window's `low_rtt_fraction` fastest
    /// exchanges (at least one); its round trip is the fastest one's.
    fn window_point(&self) -> Option<Sample> {
        let mut by_rtt: Vec<&Sample> = self.window.iter().collect();
        by_rtt.sort_by_key(|s| s.rtt);
        let fastest = **by_rtt.first()?;
        let n =
            ((by_rtt.len() as f64 * self.config.low_rtt_fraction).floor() as usize).clamp(1, by_rtt.len());
        let used = &by_rtt[..n];
        let t0 = fastest.t_ground;
        let mean_dt_ns = used.iter().map(|s| (s.t_ground - t0).as_nanos() as f64).sum::<f64>() / n as f64;
        let mean_offset_ns = used.iter().map(|s| s.offset_ns).sum::<f64>() / n as f64;
        Some(Sample {
            t_ground: t0 + Time::from_nanos(mean_dt_ns.round() as i64),
            offset_ns: mean_offset_ns,
            rtt: fastest.rtt,
        })
    }

    fn refit(&mut self) {
        // Completed windows only: a window still filling holds few samples
        // and its best may be a slow exchange. Before the first window
        // completes, its best sample so far is the estimate.
        let pts: Vec<Sample> = if self.points.is_empty() {
            self.window_best.into_iter().collect()
        } else {
            self.points.iter().copied().collect()
        };
        let Some(last) = pts.last() else { return };
        // A slope from two or three noisy points extrapolates worse than no
        // slope at all (0.5 ms noise over 10 s is 50 ppm): fit from three.
        if pts.len() < 3 {
            self.t_ref = last.t_ground;
            self.offset_ref_ns = last.offset_ns;
            self.drift = 0.0;
            return;
        }
        let t_ref = pts[0].t_ground;
        let n = pts.len() as f64;
        let xs: Vec<f64> = pts.iter().map(|p| (p.t_ground - t_ref).as_nanos() as f64).collect();
        let mean_x = xs.iter().sum::<f64>() / n;
        let mean_y = pts.iter().map(|p| p.offset_ns).sum::<f64>() / n;
        let sxx: f64 = xs.iter().map(|x| (x - mean_x) * (x - mean_x)).sum();
        let sxy: f64 = xs.iter().zip(&pts).map(|(x, p)| (x - mean_x) * (p.offset_ns - mean_y)).sum();
        let drift = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        self.drift = drift.clamp(-self.config.max_drift, self.config.max_drift);
        self.t_ref = t_ref + Time::from_nanos(mean_x as i64);
        self.offset_ref_ns = mean_y;
    }

    /// Estimated `vehicle - ground` offset at ground time `t` [ns].
    fn offset_ns_at(&self, t_ground: Time) -> f64 {
        self.offset_ref_ns + self.drift * (t_ground - self.t_ref).as_nanos() as f64
    }

    /// Estimated offset (vehicle minus ground) at ground time `t`.
    pub fn offset_at(&self, t_ground: Time) -> Time {
        Time::from_nanos(self.offset_ns_at(t_ground).round() as i64)
    }

    /// Estimated drift rate (vehicle seconds gained per ground second).
    pub fn drift(&self) -> f64 {
        self.drift
    }

    pub fn vehicle_from_ground(&self, t_ground: Time) -> Time {
        t_ground.saturating_add(self.offset_at(t_ground))
    }

    pub fn ground_from_vehicle(&self, t_vehicle: Time) -> Time {
        // offset is evaluated at the ground time; one fixed-point pass is
        // exact to drift^2 (1e-6 of the 1e-3 worst case), far below 1 ns.
        let guess = t_vehicle.saturating_sub(self.offset_at(t_vehicle));
        t_vehicle.saturating_sub(self.offset_at(guess))
    }

    /// Whether enough pongs were used to trust the estimate.
    pub fn is_synced(&self) -> bool {
        self.accepted >= self.config.min_samples as u64
    }

    /// Whether at least one pong was used (an estimate exists).
    pub fn has_estimate(&self) -> bool {
        self.accepted > 0
    }

    /// Half the best round trip of the current window: NTP's bound on the
    /// offset error (`None` before the first pong).
    pub fn uncertainty(&self) -> Option<Time> {
        self.window_best.map(|b| Time::from_nanos(b.rtt.as_nanos() / 2))
    }

    pub fn accepted(&self) -> u64 {
        self.accepted
    }

    pub fn rejected(&self) -> u64 {
        self.rejected
    }
}
