//! The chapter-5 Razumikhin state predictor (SPEC 5.1, thesis (5.6) with the
//! corrections of SPEC 9 item 4: `q_bar` is the predictor's own `q_hat`, and
//! the roll/pitch inputs act as `l U2 / Ix`, `l U3 / Iy`).
//!
//! `zeta_hat(t)` estimates `zeta(t + tau_f)`. The predictor runs along ground
//! time in fixed substeps; a measurement sampled at `t_m` (ground clock) is
//! compared with the predictor's own past value `zeta_hat(t_m - tau_f)`,
//! interpolated from a history, and the difference (yaw wrapped) drives the
//! correction `-k_i e_i` until the next measurement arrives.
//!
//! With an adaptive playout delay `tau_f` varies: each history entry keeps
//! the instant it estimates (`t + tau_f(t)`, the apply time of the command
//! issued at `t`), and a measurement is compared with the entry that
//! estimated its own sample time. With `gains = "auto"` the gains follow the
//! delay (`k tau = 1/e`).

use super::{EstimateFilter, Predictor};
use crate::controllers::ModelEstimate;
use crate::error::{positive, ConfigError};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::f64::consts::E;
use teleop_model::dynamics::{euler_accel_rigid_body_trig, euler_accel_thesis};
use teleop_model::frames::{
    body_rates_from_euler_rates, euler_rates_from_body_rates, euler_zyx_from_world_from_body,
    world_from_body_from_euler_zyx, wrap_angle_rad, RollPitchTrig, GRAVITY_M_S2,
};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// Predictor gains `k_1 .. k_12`, in the order of (5.6): `phi, q_phi, theta,
/// q_theta, psi, q_psi, x, q_x, y, q_y, z, q_z`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ch5Gains {
    /// `k_1 .. k_12` [1/s]. Default table 5.1: odd 4, even 2.
    pub k: [f64; 12],
}

impl Default for Ch5Gains {
    fn default() -> Self {
        Ch5Gains::table_5_1()
    }
}

impl Ch5Gains {
    /// Table 5.1: `k_i = 4` for odd `i`, 2 for even `i`.
    pub fn table_5_1() -> Ch5Gains {
        Ch5Gains { k: [4.0, 2.0, 4.0, 2.0, 4.0, 2.0, 4.0, 2.0, 4.0, 2.0, 4.0, 2.0] }
    }

    /// Gains for a total delay `tau_s`: every channel `e' = -k e(t - tau)` at
    /// `k tau = 1/e`, its best-damped point (non-oscillatory, fastest decay).
    /// `tau_s` below 1 ms is treated as 1 ms (gains capped at `1000/e`).
    pub fn auto(tau_s: f64) -> Ch5Gains {
        let tau = if tau_s.is_finite() { tau_s.max(1e-3) } else { 1e-3 };
        Ch5Gains { k: [1.0 / (E * tau); 12] }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        for (i, k) in self.k.iter().enumerate() {
            positive(&format!("k[{i}]"), *k)?;
        }
        Ok(())
    }
}

/// A keyword in place of a gain table.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ch5GainsKeyword {
    /// [`Ch5Gains::auto`] for the nominal total delay.
    Auto,
    /// [`Ch5Gains::table_5_1`].
    Table51,
}

/// `gains = "auto"`, `gains = "table51"` or `gains = { k = [...] }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Ch5GainsSetting {
    Keyword(Ch5GainsKeyword),
    Table(Ch5Gains),
}

impl Default for Ch5GainsSetting {
    fn default() -> Self {
        Ch5GainsSetting::Table(Ch5Gains::table_5_1())
    }
}

impl Ch5GainsSetting {
    /// The gains this setting means for a total delay `tau_s`.
    pub fn resolve(&self, tau_s: f64) -> Ch5Gains {
        match self {
            Ch5GainsSetting::Keyword(Ch5GainsKeyword::Auto) => Ch5Gains::auto(tau_s),
            Ch5GainsSetting::Keyword(Ch5GainsKeyword::Table51) => Ch5Gains::table_5_1(),
            Ch5GainsSetting::Table(g) => g.clone(),
        }
    }
}

/// The attitude model inside (5.6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Ch5Model {
    /// The thesis's (5.6) as written: body torques drive the Euler-angle
    /// rates directly (the small-angle model (1.3)).
    Thesis,
    /// The rigid body's exact Euler-angle dynamics:
    /// `eta'' = W^-1 (I^-1 (tau - Omega x I Omega) - W' eta')`. Against the
    /// full plant (1.3) is wrong
    /// by terms of the size of the tilt, a disturbance on the error dynamics
    /// that the delayed correction cannot reject near its bound (at 0.15 s
    /// each way with table 5.1's gains ch5-regulation diverges with
    /// `thesis`, settles with this).
    #[default]
    RigidBody,
}

/// `[ground.predictor] kind = "ch5"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ch5PredictorConfig {
    /// Predictor gains. Default table 5.1.
    pub gains: Ch5GainsSetting,
    /// Fixed integration substep along ground time [s], at most 1 ms. Default 0.001.
    pub substep_s: f64,
    /// History kept beyond the nominal total delay, for late and jittered
    /// measurements [s]. Default 0.5.
    pub history_margin_s: f64,
    /// Attitude model: `thesis` ((5.6) as written) or `rigid_body`. Default `rigid_body`.
    pub model: Ch5Model,
    /// Start from the first measurement carried forward by the model to the
    /// instant `zeta_hat` estimates (`true`), or from the measurement itself
    /// as the thesis does (`false`). Default `true`.
    pub propagate_start: bool,
}

impl Default for Ch5PredictorConfig {
    fn default() -> Self {
        Ch5PredictorConfig {
            gains: Ch5GainsSetting::default(),
            substep_s: 0.001,
            history_margin_s: 0.5,
            model: Ch5Model::RigidBody,
            propagate_start: true,
        }
    }
}

impl Ch5PredictorConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if let Ch5GainsSetting::Table(g) = &self.gains {
            g.validate().map_err(|e| e.within("gains"))?;
        }
        positive("substep_s", self.substep_s)?;
        if self.substep_s > 1e-3 {
            return Err(ConfigError::invalid(
                "substep_s",
                format!("must be at most 0.001, got {}", self.substep_s),
            ));
        }
        positive("history_margin_s", self.history_margin_s)
    }
}

/// The chapter-5 state `[phi, q_phi, theta, q_theta, psi, q_psi, x, q_x, y,
/// q_y, z, q_z]`: ZYX angles and their (Euler) rates, position and velocity.
/// `psi` is kept unwrapped inside the predictor so that it interpolates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ch5State(pub [f64; 12]);

impl Ch5State {
    /// From `R, Omega`: ZYX angles and Euler rates (not body rates).
    pub fn from_rigid_body(state: &RigidBodyState) -> Ch5State {
        let eta = euler_zyx_from_world_from_body(&state.world_from_body);
        let rates = euler_rates_from_body_rates(&eta, &state.omega_body_rad_s);
        let (p, v) = (state.position_m, state.velocity_m_s);
        Ch5State([eta.x, rates.x, eta.y, rates.y, eta.z, rates.z, p.x, v.x, p.y, v.y, p.z, v.z])
    }

    /// Back to `R` (from the angles) and `Omega` (from the Euler rates).
    pub fn to_rigid_body(&self) -> RigidBodyState {
        let z = &self.0;
        let eta = Vector3::new(z[0], z[2], z[4]);
        let rates = Vector3::new(z[1], z[3], z[5]);
        RigidBodyState {
            position_m: Vector3::new(z[6], z[8], z[10]),
            velocity_m_s: Vector3::new(z[7], z[9], z[11]),
            world_from_body: world_from_body_from_euler_zyx(&eta),
            omega_body_rad_s: body_rates_from_euler_rates(&eta, &rates),
        }
    }

    fn is_finite(&self) -> bool {
        self.0.iter().all(|v| v.is_finite())
    }
}

/// Longest stretch of ground time integrated in one call; a longer gap (no
/// calls for minutes) restarts the integration from the current estimate.
const MAX_GAP: Time = Time::from_millis(10_000);

/// The chapter-5 predictor for one vehicle.
#[derive(Debug, Clone)]
pub struct Ch5Predictor {
    gains: Ch5Gains,
    /// Retune the gains when the delays move (`gains = "auto"`).
    auto_gains: bool,
    history_margin: Time,
    substep: Time,
    forward_delay: Time,
    history_span: Time,
    mass_kg: f64,
    inertia: [f64; 3],
    model: Ch5Model,
    propagate_start: bool,
    estimate_filter: EstimateFilter,
    /// Ground time of `zeta`.
    t: Time,
    zeta: Option<Ch5State>,
    /// `(t, t + tau_f(t), zeta_hat(t))`: ground time, the instant it estimates, the estimate.
    history: VecDeque<(Time, Time, [f64; 12])>,
    /// `zeta_hat(t_m - tau_f) - zeta_meas` of the latest measurement.
    error: [f64; 12],
    latest_sample: Option<Time>,
    /// `U1` [N] and body torque `[l U2, l U3, U4]` [N m] of the command in force.
    thrust_n: f64,
    torque_nm: [f64; 3],
}

impl Ch5Predictor {
    /// `forward_delay_s`, `backward_delay_s` are the nominal delays; the
    /// gains resolve for their sum.
    pub fn new(
        config: &Ch5PredictorConfig,
        nominal: &NominalParams,
        forward_delay_s: f64,
        backward_delay_s: f64,
    ) -> Ch5Predictor {
        let tau_s = forward_delay_s + backward_delay_s;
        Ch5Predictor {
            gains: config.gains.resolve(tau_s),
            auto_gains: config.gains == Ch5GainsSetting::Keyword(Ch5GainsKeyword::Auto),
            history_margin: Time::from_secs_f64(config.history_margin_s.max(0.01)),
            substep: Time::from_secs_f64(config.substep_s.clamp(1e-6, 1e-3)),
            forward_delay: Time::from_secs_f64(forward_delay_s.max(0.0)),
            history_span: Time::from_secs_f64(tau_s.max(0.0) + config.history_margin_s.max(0.01)),
            mass_kg: nominal.mass_kg,
            inertia: nominal.inertia_diag_kg_m2,
            model: config.model,
            propagate_start: config.propagate_start,
            estimate_filter: EstimateFilter::default(),
            t: Time::ZERO,
            zeta: None,
            history: VecDeque::new(),
            error: [0.0; 12],
            latest_sample: None,
            thrust_n: nominal.mass_kg * GRAVITY_M_S2,
            torque_nm: [0.0; 3],
        }
    }

    pub fn gains(&self) -> &Ch5Gains {
        &self.gains
    }

    /// The current estimate and its ground time (`zeta_hat(t)`, the estimate of
    /// the state at `t + tau_f`).
    pub fn current(&self) -> Option<(Time, Ch5State)> {
        self.zeta.map(|z| (self.t, z))
    }

    /// `zeta_hat(t)` from the history, linearly interpolated between substeps
    /// and clamped to the history's ends; `None` before the first measurement.
    pub fn estimate_at(&self, t: Time) -> Option<Ch5State> {
        self.interpolate(t, |entry| entry.0)
    }

    /// The estimate of the state at instant `target` (ground clock): the
    /// history entry whose estimated instant `t + tau_f(t)` is `target`,
    /// interpolated; clamped to the history's ends.
    pub fn estimate_for(&self, target: Time) -> Option<Ch5State> {
        self.interpolate(target, |entry| entry.1)
    }

    fn interpolate(&self, t: Time, key: impl Fn(&(Time, Time, [f64; 12])) -> Time) -> Option<Ch5State> {
        let (first, last) = (self.history.front()?, self.history.back()?);
        if t <= key(first) {
            return Some(Ch5State(first.2));
        }
        if t >= key(last) {
            return Some(Ch5State(last.2));
        }
        let i = self.first_after(t, &key);
        let (t0, z0) = (key(&self.history[i - 1]), &self.history[i - 1].2);
        let (t1, z1) = (key(&self.history[i]), &self.history[i].2);
        let span = (t1 - t0).as_secs_f64();
        let w = if span > 0.0 { (t - t0).as_secs_f64() / span } else { 1.0 };
        let mut out = [0.0; 12];
        for j in 0..12 {
            out[j] = z0[j] + w * (z1[j] - z0[j]);
        }
        Some(Ch5State(out))
    }

    /// The index of the first history entry whose `key` is after `t`, as
    /// `partition_point(|e| key(e) <= t)` gives it (keys never decrease), for
    /// a `t` strictly inside the history.
    ///
    /// Entries are one substep apart almost everywhere, so the index is
    /// guessed from the spacing and checked against its neighbours: one or
    /// two cache lines instead of a binary search's ten scattered probes
    /// over the history (0.6 s, 67 KB per vehicle, which a fleet's
    /// predictors do not keep in cache). A guess that misses by more than a
    /// few entries (a playout-delay jump, the last partial substep) falls
    /// back to the binary search, so the answer is the same either way.
    fn first_after(&self, t: Time, key: &impl Fn(&(Time, Time, [f64; 12])) -> Time) -> usize {
        const MAX_WALK: usize = 4;
        let len = self.history.len();
        let Some(last) = self.history.back() else { return 0 };
        let behind = (key(last) - t).as_nanos() / self.substep.as_nanos().max(1);
        let mut i = (len - 1).saturating_sub(usize::try_from(behind).unwrap_or(usize::MAX)).clamp(1, len - 1);
        for _ in 0..MAX_WALK {
            if key(&self.history[i - 1]) > t {
                i -= 1;
                if i == 0 {
                    break;
                }
            } else if key(&self.history[i]) <= t {
                i += 1;
                if i == len {
                    break;
                }
            } else {
                return i;
            }
        }
        self.history.partition_point(|e| key(e) <= t)
    }

    /// The right-hand side of (5.6) with the held correction.
    fn rhs(&self, z: &[f64; 12]) -> [f64; 12] {
        let eta = Vector3::new(z[0], z[2], z[4]);
        let rates = Vector3::new(z[1], z[3], z[5]);
        let torque = Vector3::from(self.torque_nm);
        // Roll's and pitch's sines and cosines, once for the model and the
        // thrust direction below.
        let trig = RollPitchTrig::of(&eta);
        let eta_ddot = match self.model {
            Ch5Model::Thesis => euler_accel_thesis(self.inertia, &rates, &torque),
            Ch5Model::RigidBody => euler_accel_rigid_body_trig(self.inertia, &trig, &rates, &torque),
        };
        let k = &self.gains.k;
        let e = &self.error;
        let (sphi, cphi) = (trig.sin_phi, trig.cos_phi);
        let (sth, cth) = (trig.sin_theta, trig.cos_theta);
        let (spsi, cpsi) = z[4].sin_cos();
        let u1_m = self.thrust_n / self.mass_kg;
        let model = [
            z[1],
            eta_ddot.x,
            z[3],
            eta_ddot.y,
            z[5],
            eta_ddot.z,
            z[7],
            (cphi * sth * cpsi + sphi * spsi) * u1_m,
            z[9],
            (cphi * sth * spsi - sphi * cpsi) * u1_m,
            z[11],
            -GRAVITY_M_S2 + cphi * cth * u1_m,
        ];
        let mut out = [0.0; 12];
        for i in 0..12 {
            out[i] = model[i] - k[i] * e[i];
        }
        out
    }

    fn rk4(&self, z: &[f64; 12], h: f64) -> [f64; 12] {
        let add = |base: &[f64; 12], d: &[f64; 12], s: f64| {
            let mut o = *base;
            for i in 0..12 {
                o[i] += s * d[i];
            }
            o
        };
        let k1 = self.rhs(z);
        let k2 = self.rhs(&add(z, &k1, 0.5 * h));
        let k3 = self.rhs(&add(z, &k2, 0.5 * h));
        let k4 = self.rhs(&add(z, &k3, h));
        let mut o = *z;
        for i in 0..12 {
            o[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        o
    }

    /// `zeta` carried `span` (at most [`MAX_GAP`]) ahead by the model with
    /// the command in force and the held correction, in fixed substeps; the
    /// history is left alone.
    fn integrate_open_loop(&self, mut zeta: Ch5State, span: Time) -> Ch5State {
        let mut left = span.min(MAX_GAP);
        while left > Time::ZERO {
            let step = self.substep.min(left);
            let next = Ch5State(self.rk4(&zeta.0, step.as_secs_f64()));
            // A non-finite step (only from absurd inputs) keeps the last finite estimate.
            if next.is_finite() {
                zeta = next;
            }
            left -= step;
        }
        zeta
    }

    /// Integrates `zeta_hat` up to ground time `t` in fixed substeps.
    fn advance_to(&mut self, t: Time) {
        let Some(mut zeta) = self.zeta else { return };
        if t - self.t > MAX_GAP {
            self.t = t - MAX_GAP;
        }
        while self.t < t {
            let step = self.substep.min(t - self.t);
            let next = Ch5State(self.rk4(&zeta.0, step.as_secs_f64()));
            // A non-finite step (only from absurd inputs) keeps the last
            // finite estimate rather than poisoning the history.
            if next.is_finite() {
                zeta = next;
            }
            self.t += step;
            let last_target = self.history.back().map_or(Time::ZERO, |e| e.1);
            self.history.push_back((self.t, (self.t + self.forward_delay).max(last_target), zeta.0));
        }
        while self.history.len() > 2 && self.history[1].0 < self.t - self.history_span {
            self.history.pop_front();
        }
        self.zeta = Some(zeta);
    }
}

impl Predictor for Ch5Predictor {
    fn on_measurement(&mut self, now_ground: Time, sample_time_ground: Time, state: &RigidBodyState) {
        if !state.is_finite() || self.latest_sample.is_some_and(|t| sample_time_ground <= t) {
            return;
        }
        self.latest_sample = Some(sample_time_ground);
        let meas = Ch5State::from_rigid_body(state);
        if self.zeta.is_none() {
            // Thesis 5.6 starts from the measured state itself, which is the
            // state `tau` before the one `zeta_hat` estimates: an initial
            // error of the whole motion over `tau`, which the delayed
            // correction then has to work off (with the pi/4 start of
            // ch5-regulation, metres at 0.5 s each way). Starting instead
            // from the measurement carried forward by the model, with the
            // input in force (hover thrust until a command acts), leaves
            // only the model's own error.
            let ahead = (now_ground - sample_time_ground).max(Time::ZERO).saturating_add(self.forward_delay);
            let start = if self.propagate_start { self.integrate_open_loop(meas, ahead) } else { meas };
            self.t = now_ground;
            self.zeta = Some(start);
            self.history.clear();
            self.history.push_back((now_ground, now_ground + self.forward_delay, start.0));
            return;
        }
        self.advance_to(now_ground);
        let Some(past) = self.estimate_for(sample_time_ground) else { return };
        for i in 0..12 {
            self.error[i] = past.0[i] - meas.0[i];
        }
        self.error[4] = wrap_angle_rad(self.error[4]);
    }

    /// `zeta_hat(now)`: the estimate for `now + tau_f` (nominal), which is the
    /// apply time the station stamps on the command.
    fn predict(&mut self, now_ground: Time, _apply_at_ground: Time) -> Option<RigidBodyState> {
        self.advance_to(now_ground);
        self.zeta.map(|z| z.to_rigid_body())
    }

    /// `U(t)` issued at ground time `t` (acting at `t + tau_f`) drives (5.6) from `t`.
    fn on_command(&mut self, now_ground: Time, _apply_at_ground: Time, wrench: &Wrench) {
        self.advance_to(now_ground);
        if wrench.is_finite() {
            self.thrust_n = wrench.thrust_n;
            self.torque_nm = wrench.torque_body_nm.into();
        }
    }

    /// A new playout delay: later history entries estimate `t + forward_delay`;
    /// automatic gains retune for the new total delay.
    /// A longer delay moves the estimate ahead by the difference (the model
    /// integrated open-loop over it, with the command in force and the held
    /// correction), so `zeta_hat(t)` estimates `t + tau_f` at once; a shorter
    /// one (the delay falls slowly, a few ms at a time) is left to the
    /// correction. Estimated instants in the history never go backwards.
    fn on_delays(&mut self, forward_delay: Time, backward_delay: Time) {
        let forward_delay = forward_delay.max(Time::ZERO);
        if let (Some(zeta), true) = (self.zeta, forward_delay > self.forward_delay) {
            let zeta = self.integrate_open_loop(zeta, forward_delay - self.forward_delay);
            self.zeta = Some(zeta);
            self.history.push_back((self.t, self.t + forward_delay, zeta.0));
        }
        self.forward_delay = forward_delay;
        let tau = self.forward_delay.saturating_add(backward_delay.max(Time::ZERO));
        self.history_span = tau.saturating_add(self.history_margin);
        if self.auto_gains {
            self.gains = Ch5Gains::auto(tau.as_secs_f64());
        }
    }

    /// The instants the history estimates move; its ground times do not.
    fn on_clock_shift(&mut self, delta: Time) {
        for entry in self.history.iter_mut() {
            entry.1 = entry.1.saturating_add(delta);
        }
        if let Some(t) = self.latest_sample.as_mut() {
            *t = t.saturating_add(delta);
        }
    }

    /// The controller's mass and the diagonal of its inertia enter (5.6),
    /// low-passed ([`EstimateFilter`]); a CG offset does not (the model has
    /// no place for it).
    fn on_model_estimate(&mut self, now_ground: Time, estimate: &ModelEstimate) {
        let horizon = self.history_span.saturating_sub(self.history_margin);
        let filtered = self.estimate_filter.update(now_ground, horizon, estimate);
        let i = &filtered.model.inertia_kg_m2;
        self.mass_kg = filtered.model.mass_kg;
        self.inertia = [i[(0, 0)], i[(1, 1)], i[(2, 2)]];
    }

    fn name(&self) -> &'static str {
        "ch5"
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_model::params::Preset;

    /// The guessed lookup must give the binary search's index everywhere,
    /// over a history with uneven spacing: partial substeps (ticks off the
    /// 1 ms grid), playout-delay jumps up (an extra entry, estimated
    /// instants moving ahead) and down (held instants, equal keys).
    #[test]
    fn the_guessed_lookup_finds_the_binary_searchs_entry() {
        let nominal = Preset::ThesisCh5.params().nominal();
        let mut p = Ch5Predictor::new(&Ch5PredictorConfig::default(), &nominal, 0.1, 0.1);
        p.on_measurement(Time::ZERO, Time::ZERO, &RigidBodyState::default());
        let mut now = Time::ZERO;
        for k in 1..2_000_i64 {
            // 0.7 to 2.9 ms apart: off the substep grid.
            now += Time::from_micros(700 + (k * 733) % 2_200);
            p.predict(now, now);
            match k % 250 {
                100 => p.on_delays(Time::from_millis(140), Time::from_millis(100)),
                200 => p.on_delays(Time::from_millis(90), Time::from_millis(100)),
                _ => {}
            }
        }
        let (first, last) = (p.history.front().unwrap().0, p.history.back().unwrap().1);
        let span_ns = (last - first).as_nanos();
        let mut checked = 0;
        for j in 0..5_000_i64 {
            let t = first + Time::from_nanos(span_ns * j / 5_000 + (j * 7_919) % 1_000);
            for key in [|e: &(Time, Time, [f64; 12])| e.0, |e: &(Time, Time, [f64; 12])| e.1] {
                let (lo, hi) = (key(p.history.front().unwrap()), key(p.history.back().unwrap()));
                if t <= lo || t >= hi {
                    continue;
                }
                assert_eq!(p.first_after(t, &key), p.history.partition_point(|e| key(e) <= t), "t = {t:?}");
                checked += 1;
            }
        }
        assert!(checked > 8_000, "only {checked} instants inside the history");
    }
}
