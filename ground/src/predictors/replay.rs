//! The model-replay predictor (SPEC 5.2): from the latest measurement,
//! integrate the nominal rigid-body model (r_G = 0) over the commands already
//! sent, each from its own apply time, up to the target apply time. This is
//! chapter 6's predictor generalised to the full SE(3) state.
//!
//! Model mismatch and disturbances (issue 18): a residual observer compares
//! each measurement with the previous one carried forward by the model
//! (when the vehicle confirms the command that acted) and estimates the
//! force and torque the model is missing, which the replay then includes; a controller that estimates mass, inertia and CG (chapter
//! 4's adaptive law) hands its estimate over after each command
//! ([`Predictor::on_model_estimate`]), low-passed ([`EstimateFilter`]). A
//! controller's disturbance observer (chapter 3's NDOB) runs on the
//! predictions, so its estimate cannot be fed back: the loop it closes
//! through the prediction diverged at 1 s each way.
//!
//! Before the first command acts, the vehicle applies its idle law
//! (`teleop_model::IdleHold`, from its info): the replay integrates that
//! law on the replayed state, step by step, as the vehicle's motor loop
//! applies it on its sensed state; and the residuals of that phase count,
//! so a disturbance is learnt during the dead time too.

use super::anchor::{self, Anchor};
use super::{Acting, EstimateFilter, Predictor};
use crate::controllers::ModelEstimate;
use crate::error::{positive, ConfigError};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel};
use teleop_model::frames::GRAVITY_M_S2;
use teleop_model::{IdleHold, RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// `[ground.predictor] kind = "replay"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayPredictorConfig {
    /// Nominal integration step [s]. Default 0.001.
    pub step_s: f64,
    /// Most RK4 steps per full replay: longer horizons use coarser steps
    /// (`horizon / max_steps`), which bounds the cost. Default 500 (2 ms
    /// steps at a 1 s horizon, about 0.4 ms per full replay). A replay that
    /// reuses its anchor (`reuse`) steps at `step_s` whatever the horizon.
    pub max_steps: u32,
    /// Reuse one replay across ticks (`ground/src/predictors/anchor.rs`):
    /// a new measurement is carried over the commands already integrated
    /// by an exact change of frame plus its deviation from the anchor,
    /// which is smooth and integrated in `reuse_step_s` steps, so a tick
    /// costs a few dozen small steps, not one per command in the horizon.
    /// Used with a model whose CG is at O (otherwise every tick replays
    /// in full). Default true.
    pub reuse: bool,
    /// Longest step of the deviation's integration when reusing [s] (a
    /// step also ends where the anchor has turned 0.02 rad). Default 0.1:
    /// within 3e-5 m of a fresh 1 ms replay at 2 s horizons in the tests,
    /// against issue 15's 1 mm.
    pub reuse_step_s: f64,
    /// Replay with the controller's model estimate (mass, inertia, CG) when
    /// it has one (the chapter-4 adaptive law), instead of the nominal
    /// model. Default true.
    pub use_controller_model: bool,
    /// Rate at which the residual observer's force and torque estimate
    /// follows the measurements' residuals against the replayed model
    /// [1/s]; 0 turns it off. Default 2 (a 0.5 s time constant): faster
    /// rates follow a disturbance sooner but read more of a transient's
    /// unexplained residuals into it (the waypoint flight at 0.5 s each
    /// way with 40 ms jitter: 2.5 m worst error with the observer off, 4.4
    /// m at 2 1/s, diverging at 5).
    pub disturbance_rate_per_s: f64,
    /// Model the residual observer's torque as proportional to the thrust
    /// (`tau = f k`, body frame) instead of constant: what a CG off the
    /// rotors' centre does (the thrust's lever about the CG, `-f r_G x
    /// e3`, chapter 4's (4.1)), and rotor imbalance too, so the estimate
    /// holds when the thrust moves. A constant torque (a steady wind's)
    /// is then read at the current thrust only. Such a replay integrates in
    /// full each tick (no `reuse`). Default false.
    pub torque_per_thrust: bool,
    /// How far past its latest update the residual observer's estimate is
    /// extrapolated along its estimated rate of change [s]; 0 holds it
    /// constant over the horizon. With a rate, the observer is a
    /// second-order one (an alpha-beta filter, both poles at
    /// `-disturbance_rate_per_s`) tracking the disturbance and its slope,
    /// which a disturbance that ramps while the commands are in flight
    /// needs: the thesis's chapter-3 `atan` ramp moves its torque by 0.1 N m
    /// in its first second, a 0.7 rad/s^2 error on the chapter's inertia
    /// if it is held. The torque's slope is used without
    /// `torque_per_thrust` only. Such a replay integrates in full each
    /// tick (no `reuse`). Default 0.
    pub disturbance_trend_s: f64,
    /// With a vehicle that holds level while it waits for its first
    /// command (`vehicle.idle_hold = "hold_level"`, said in its info), the
    /// first prediction waits until the residual observer has followed this
    /// much of the idle phase's residuals [s], so the first commands act on
    /// a learnt disturbance rather than on none. A vehicle that does not
    /// hold itself (the open-loop hover wrench) or is not idle is predicted
    /// at once. 0: never wait. Default 0.5.
    pub idle_learning_s: f64,
}

impl Default for ReplayPredictorConfig {
    fn default() -> Self {
        ReplayPredictorConfig {
            step_s: 0.001,
            max_steps: 500,
            reuse: true,
            reuse_step_s: 0.1,
            use_controller_model: true,
            disturbance_rate_per_s: 2.0,
            torque_per_thrust: false,
            disturbance_trend_s: 0.0,
            idle_learning_s: 0.5,
        }
    }
}

impl ReplayPredictorConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("step_s", self.step_s)?;
        if self.max_steps == 0 {
            return Err(ConfigError::invalid("max_steps", "must be at least 1, got 0"));
        }
        positive("reuse_step_s", self.reuse_step_s)?;
        if !(self.disturbance_rate_per_s.is_finite() && self.disturbance_rate_per_s >= 0.0) {
            return Err(ConfigError::invalid(
                "disturbance_rate_per_s",
                format!("must be finite and at least 0, got {}", self.disturbance_rate_per_s),
            ));
        }
        if !(self.disturbance_trend_s.is_finite()
            && (0.0..=MAX_HORIZON.as_secs_f64()).contains(&self.disturbance_trend_s))
        {
            return Err(ConfigError::invalid(
                "disturbance_trend_s",
                format!(
                    "must be within [0, {}] s, got {}",
                    MAX_HORIZON.as_secs_f64(),
                    self.disturbance_trend_s
                ),
            ));
        }
        if !(self.idle_learning_s.is_finite()
            && (0.0..=MAX_HORIZON.as_secs_f64()).contains(&self.idle_learning_s))
        {
            return Err(ConfigError::invalid(
                "idle_learning_s",
                format!("must be within [0, {}] s, got {}", MAX_HORIZON.as_secs_f64(), self.idle_learning_s),
            ));
        }
        Ok(())
    }
}

/// Longest horizon replayed; beyond it the estimate is the horizon's end
/// (a measurement minutes old is not worth integrating).
const MAX_HORIZON: Time = Time::from_millis(10_000);

/// Age of the anchor from which a successor is grown (`ReuseCounts::handed_over`).
const SUCCESSOR_AFTER: Time = Time::from_millis(2_000);

/// Command segments the successor grows per tick: it gains three on the
/// horizon's end each 2 ms tick, so it reaches a 2 s horizon in about 0.7 s,
/// well before the anchor is 5 s old; about 4 us per tick while it grows.
const SUCCESSOR_SEGMENTS_PER_TICK: usize = 4;

/// Longest gap between consecutive measurements the residual observer
/// bridges (a longer one, after loss or an outage, is skipped).
const OBSERVER_MAX_GAP: Time = Time::from_millis(100);

/// `ceil(a / b)` for `a >= 0`, `b > 0`.
fn ceil_div(a: i64, b: i64) -> i64 {
    (a + b - 1) / b
}

/// A residual of the observer, awaiting confirmation.
#[derive(Debug, Clone, Copy)]
struct PendingResidual {
    sample_time: Time,
    dt_s: f64,
    /// World frame, N.
    force: nalgebra::Vector3<f64>,
    /// Body frame, N m.
    torque: nalgebra::Vector3<f64>,
}

/// The residual observer's estimate of the disturbance's rate of change
/// (`disturbance_trend_s`), as of `at`.
#[derive(Debug, Clone, Copy)]
struct DisturbanceTrend {
    /// When [`ReplayPredictor::disturbance`] was last brought up to date.
    at: Time,
    /// World frame, N/s.
    force_rate_n_s: Vector3<f64>,
    /// Body frame, N m/s (unused with `torque_per_thrust`).
    torque_rate_nm_s: Vector3<f64>,
    /// Longest extrapolation, either way of `at`.
    limit: Time,
}

impl DisturbanceTrend {
    /// `disturbance` (the estimate at `at`) extrapolated to `t`.
    fn at_time(&self, disturbance: &ExternalWrench, t: Time) -> ExternalWrench {
        let limit_s = self.limit.as_secs_f64();
        let dt_s = (t - self.at).as_secs_f64().clamp(-limit_s, limit_s);
        ExternalWrench {
            force_world_n: disturbance.force_world_n + self.force_rate_n_s * dt_s,
            torque_body_nm: disturbance.torque_body_nm + self.torque_rate_nm_s * dt_s,
        }
    }
}

/// The replay predictor for one vehicle.
#[derive(Debug, Clone)]
pub struct ReplayPredictor {
    model: RigidBodyModel,
    /// Disturbance estimate of the residual observer, held over the replay
    /// (its torque is unused with `torque_per_thrust`).
    disturbance: ExternalWrench,
    /// With `torque_per_thrust`: the torque per newton of thrust [N m / N].
    torque_per_newton: Option<Vector3<f64>>,
    /// With `disturbance_trend_s`: the estimate's rate of change.
    trend: Option<DisturbanceTrend>,
    /// The latest measurement's residual, awaiting the vehicle's report.
    pending_residual: Option<PendingResidual>,
    step: Time,
    max_steps: u32,
    use_controller_model: bool,
    disturbance_rate_per_s: f64,
    estimate_filter: EstimateFilter,
    /// Horizon of the latest replay (target - sample time).
    last_horizon: Time,
    latest: Option<(Time, RigidBodyState)>,
    /// Applied-command feedback of the latest measurement: what really
    /// acted at its sample time (`None`: as planned, the command list's).
    acting_at_latest: Option<Acting>,
    /// Commands by apply time (ground clock), oldest first; the first one is
    /// the one acting at the latest measurement's sample time.
    commands: VecDeque<(Time, Wrench)>,
    hover: Wrench,
    /// The vehicle's idle law with its nominal mass and inertia (what its
    /// motor loop uses, whatever model the replay integrates).
    idle: IdleHold,
    nominal_mass_kg: f64,
    nominal_inertia_diag_kg_m2: Vector3<f64>,
    /// Idle residuals to follow before the first prediction, and those
    /// followed so far.
    idle_learning: Time,
    idle_learnt: Time,
    last_steps: u32,
    /// `(target, state)` of the previous replay from the same measurement:
    /// the next target only extends it (new commands act at or after it).
    cache: Option<(Time, RigidBodyState)>,
    reuse: bool,
    reuse_step: Time,
    /// The replay reused across ticks (with `reuse`).
    anchor: Option<Anchor>,
    /// Its successor, growing in the background.
    successor: Option<Anchor>,
    reuse_counts: ReuseCounts,
}

/// How the replay predictor's predictions were made (with `reuse`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReuseCounts {
    /// Carried over an existing anchor (or, with no apply time before
    /// the target, integrated directly: one segment at most).
    pub reused: u64,
    /// A new anchor was integrated over the whole horizon: the first
    /// prediction, a changed model, a command replaced before the
    /// measurement's join, a measurement deviating too far from it, an
    /// anchor older than 5 s without a successor ready.
    pub new_anchors: u64,
    /// Anchors replaced by a successor grown in the background (every 2 s
    /// or so: the successor starts at an anchor age of 2 s).
    pub handed_over: u64,
    /// Replayed in full: reuse off or not possible (a model with its CG
    /// off O, `torque_per_thrust`, `disturbance_trend_s`).
    pub full: u64,
}

impl ReplayPredictor {
    pub fn new(config: &ReplayPredictorConfig, nominal: &NominalParams, idle: IdleHold) -> ReplayPredictor {
        ReplayPredictor {
            model: RigidBodyModel::centred(nominal.mass_kg, nominal.inertia_diag_kg_m2),
            disturbance: ExternalWrench::default(),
            torque_per_newton: config.torque_per_thrust.then(Vector3::zeros),
            trend: (config.disturbance_trend_s > 0.0).then(|| DisturbanceTrend {
                at: Time::ZERO,
                force_rate_n_s: Vector3::zeros(),
                torque_rate_nm_s: Vector3::zeros(),
                limit: Time::from_secs_f64(config.disturbance_trend_s),
            }),
            pending_residual: None,
            step: Time::from_secs_f64(config.step_s.max(1e-6)),
            max_steps: config.max_steps.max(1),
            use_controller_model: config.use_controller_model,
            disturbance_rate_per_s: config.disturbance_rate_per_s,
            estimate_filter: EstimateFilter::default(),
            last_horizon: Time::ZERO,
            latest: None,
            acting_at_latest: None,
            commands: VecDeque::new(),
            hover: Wrench { thrust_n: nominal.mass_kg * GRAVITY_M_S2, ..Wrench::default() },
            idle,
            nominal_mass_kg: nominal.mass_kg,
            nominal_inertia_diag_kg_m2: Vector3::from(nominal.inertia_diag_kg_m2),
            idle_learning: Time::from_secs_f64(config.idle_learning_s),
            idle_learnt: Time::ZERO,
            last_steps: 0,
            cache: None,
            reuse: config.reuse,
            reuse_step: Time::from_secs_f64(config.reuse_step_s.max(1e-6)),
            anchor: None,
            successor: None,
            reuse_counts: ReuseCounts::default(),
        }
    }

    /// How the predictions so far were made.
    pub fn reuse_counts(&self) -> ReuseCounts {
        self.reuse_counts
    }

    /// RK4 steps taken by the latest prediction (its cost).
    pub fn last_step_count(&self) -> u32 {
        self.last_steps
    }

    /// Commands kept (those in flight plus the one acting at the latest sample).
    pub fn commands_in_flight(&self) -> usize {
        self.commands.len()
    }

    fn prune(&mut self) {
        let Some((t_m, _)) = self.latest else { return };
        while self.commands.len() > 1 && self.commands[1].0 <= t_m {
            self.commands.pop_front();
        }
    }

    /// The state at `target` from the latest measurement, replaying the
    /// commands piecewise (each segment between apply times integrated on its
    /// own, so a command's start is never smeared over a step).
    pub fn replay_to(&mut self, target: Time) -> Option<RigidBodyState> {
        let (t_m, measured) = self.latest?;
        let target = target.min(t_m + MAX_HORIZON);
        self.last_steps = 0;
        self.last_horizon = (target - t_m).max(Time::ZERO);
        if target <= t_m {
            return Some(measured);
        }
        if self.reuse
            && self.torque_per_newton.is_none()
            && self.trend.is_none()
            && anchor::reusable(&self.model)
        {
            if let Some(state) = self.carry_over_anchor(t_m, measured, target) {
                return Some(state);
            }
        }
        self.reuse_counts.full += 1;
        // Resume from the previous replay when it is on the way.
        let (from_t, from_state) = match self.cache {
            Some((t_c, s_c)) if t_c <= target => (t_c, s_c),
            _ => (t_m, measured),
        };
        let horizon = target - t_m;
        let step = if horizon.as_nanos() / self.step.as_nanos().max(1) > self.max_steps as i64 {
            Time::from_nanos(ceil_div(horizon.as_nanos(), self.max_steps as i64))
        } else {
            self.step
        };
        let (state, steps) = self.integrate(t_m, self.acting_at_latest, from_t, from_state, target, step);
        self.last_steps = steps;
        self.cache = Some((target, state));
        Some(state)
    }

    /// [`Self::replay_to`] over the anchor: the measurement carried to the
    /// first apply time after its sample (`join`, with what the vehicle
    /// reported acting), from there to the last apply time before
    /// `target` by the anchor, then to `target`. `None` when the command
    /// list does not reach past the join with a command (the vehicle
    /// still idle), so the full replay applies.
    fn carry_over_anchor(
        &mut self,
        t_m: Time,
        measured: RigidBodyState,
        target: Time,
    ) -> Option<RigidBodyState> {
        let first_after = self.commands.partition_point(|(a, _)| *a <= t_m);
        let last_by = self.commands.partition_point(|(a, _)| *a <= target);
        let join = self.commands.get(first_after).map(|(a, _)| *a).filter(|a| *a <= target);
        let Some(join) = join else {
            // No apply time before the target: one segment at most.
            let (state, steps) = self.integrate(t_m, self.acting_at_latest, t_m, measured, target, self.step);
            self.last_steps = steps;
            self.reuse_counts.reused += 1;
            return Some(state);
        };
        let end = self.commands[last_by - 1].0;
        let (at_join, head_steps) =
            self.integrate(t_m, self.acting_at_latest, t_m, measured, join, self.step);
        let mut steps = head_steps;
        let new_anchor =
            |p: &Self| Anchor::new(&p.model, &p.disturbance.torque_body_nm, join, &at_join.omega_body_rad_s);
        let (mut anchor, mut fresh) = match self.anchor.take() {
            Some(a) if a.serves(&self.model, join) => (a, false),
            _ => (new_anchor(self), true),
        };
        anchor.drop_before(join);
        steps = steps.saturating_add(self.extend_anchor(&mut anchor, end));
        let mut at_end = anchor.carry(join, &at_join, end, &self.disturbance, self.reuse_step);
        if at_end.is_err() && !fresh {
            // No node at the join or the end any more (a command replaced),
            // or the measurement too far from the anchor: a new one through it.
            (anchor, fresh) = (new_anchor(self), true);
            steps = steps.saturating_add(self.extend_anchor(&mut anchor, end));
            at_end = anchor.carry(join, &at_join, end, &self.disturbance, self.reuse_step);
        }
        // Still refused: the plan has no command to the end (never, as `end`
        // is an apply time), or a torque estimate that alone deviates too
        // far; the full replay then answers.
        let Ok(at_end) = at_end else { return None };
        if fresh {
            self.reuse_counts.new_anchors += 1;
        } else {
            self.reuse_counts.reused += 1;
        }
        if fresh {
            self.successor = None;
        } else if anchor.age_at(join) >= SUCCESSOR_AFTER {
            // Grown a few segments per tick from a recent measurement, the
            // successor takes over once it reaches the end: no tick pays a
            // whole horizon because the anchor grew old.
            let mut next = match self.successor.take() {
                Some(n) if n.serves(&self.model, join) => n,
                _ => new_anchor(self),
            };
            next.drop_before(join);
            steps = steps.saturating_add(self.extend_anchor_by(&mut next, end, SUCCESSOR_SEGMENTS_PER_TICK));
            if next.end() >= end {
                anchor = next;
                self.reuse_counts.handed_over += 1;
            } else {
                self.successor = Some(next);
            }
        }
        self.anchor = Some(anchor);
        let (state, tail_steps) = self.integrate(t_m, self.acting_at_latest, end, at_end, target, self.step);
        self.last_steps = steps.saturating_add(tail_steps);
        Some(state)
    }

    /// Extends `anchor` over the planned commands up to `end` (an apply
    /// time), one node per apply time. Returns the RK4 steps taken.
    fn extend_anchor(&self, anchor: &mut Anchor, end: Time) -> u32 {
        self.extend_anchor_by(anchor, end, usize::MAX)
    }

    /// [`Self::extend_anchor`] by at most `segments` command segments.
    fn extend_anchor_by(&self, anchor: &mut Anchor, end: Time, segments: usize) -> u32 {
        let mut steps = 0u32;
        for _ in 0..segments {
            if anchor.end() >= end {
                break;
            }
            let from = anchor.end();
            let next = self.commands.partition_point(|(a, _)| *a <= from);
            let seg_end = self.commands.get(next).map_or(end, |(a, _)| (*a).min(end));
            let Acting::Wrench(wrench) = self.planned_at(from) else { break };
            steps = steps.saturating_add(anchor.extend(&wrench, seg_end, self.step));
        }
        steps
    }

    /// What acts at `t` by the plan: the latest command applied by then,
    /// the vehicle's idle law before the first.
    fn planned_at(&self, t: Time) -> Acting {
        let idx = self.commands.partition_point(|(a, _)| *a <= t);
        if idx == 0 {
            Acting::Idle
        } else {
            Acting::Wrench(self.commands[idx - 1].1)
        }
    }

    /// The wrench `acting` applies at `state`: the idle law is state
    /// feedback; the failsafe's descent is not modelled (hover).
    fn wrench_of(&self, acting: &Acting, state: &RigidBodyState) -> Wrench {
        match acting {
            Acting::Wrench(w) => *w,
            Acting::Idle => self.idle.wrench(self.nominal_mass_kg, &self.nominal_inertia_diag_kg_m2, state),
            Acting::Failsafe => self.hover,
        }
    }

    /// `state` at `from` carried to `to` over the command list, in steps of
    /// at most `step`, with the disturbance estimate held; `acting` (the
    /// vehicle's report at sample time `sample`) replaces the planned
    /// command until the first apply time after `sample`. Returns the state
    /// and the RK4 steps taken.
    fn integrate(
        &self,
        sample: Time,
        acting: Option<Acting>,
        from: Time,
        mut state: RigidBodyState,
        to: Time,
        step: Time,
    ) -> (RigidBodyState, u32) {
        let (mut t, mut steps) = (from, 0u32);
        while t < to {
            // The command acting at t and when the next one starts; until the
            // first apply time after the sample, what the vehicle reported.
            let idx = self.commands.partition_point(|(a, _)| *a <= t);
            let planned = self.planned_at(t);
            let before_next_apply = idx == 0 || self.commands[idx - 1].0 <= sample;
            let input = acting.filter(|_| before_next_apply).unwrap_or(planned);
            let seg_end = self.commands.get(idx).map_or(to, |(a, _)| (*a).min(to));
            let seg = seg_end - t;
            let n = ceil_div(seg.as_nanos(), step.as_nanos().max(1)).max(1);
            let h = seg.as_secs_f64() / n as f64;
            for k in 0..n {
                // Held over the step, as the motor loop holds its input;
                // a trending disturbance as at the step's middle.
                let wrench = self.wrench_of(&input, &state);
                let mid = || t + Time::from_secs_f64((k as f64 + 0.5) * h);
                let external = self.external_under(&wrench, mid);
                state = step_rigid_body(&self.model, &state, &wrench, &external, h);
            }
            steps = steps.saturating_add(n as u32);
            t = seg_end;
        }
        (state, steps)
    }

    /// The disturbance estimate under `wrench` at the time `at` gives
    /// (asked for with `disturbance_trend_s` only): its torque proportional
    /// to the thrust with `torque_per_thrust`.
    fn external_under(&self, wrench: &Wrench, at: impl FnOnce() -> Time) -> ExternalWrench {
        let held = match &self.trend {
            Some(trend) => trend.at_time(&self.disturbance, at()),
            None => self.disturbance,
        };
        match self.torque_per_newton {
            Some(k) => ExternalWrench { torque_body_nm: k * wrench.thrust_n, ..held },
            None => held,
        }
    }

    /// The residual observer, first half: the new measurement against the
    /// previous one carried to its sample time by the model (with the
    /// disturbance estimate), over the commands planned between them. The
    /// velocity and rate residuals over `dt` are the force (world) and
    /// torque (body) the model is missing. They are held until the
    /// vehicle's report of what acted at the new sample
    /// ([`Self::confirm_residual`]). Measurements are what really happened,
    /// so unlike an estimate made from the predictions (the controllers'
    /// observers) this one closes no loop through the prediction.
    fn observe_residual(&mut self, sample_time: Time, state: &RigidBodyState) {
        self.pending_residual = None;
        let Some((t_prev, s_prev)) = self.latest else { return };
        let dt = sample_time - t_prev;
        if self.disturbance_rate_per_s <= 0.0 || dt <= Time::ZERO || dt > OBSERVER_MAX_GAP {
            return;
        }
        let (model_state, _) =
            self.integrate(t_prev, self.acting_at_latest, t_prev, s_prev, sample_time, self.step);
        let dt_s = dt.as_secs_f64();
        let force = self.model.mass_kg * (state.velocity_m_s - model_state.velocity_m_s) / dt_s;
        let torque =
            self.model.inertia_kg_m2 * (state.omega_body_rad_s - model_state.omega_body_rad_s) / dt_s;
        if force.iter().chain(torque.iter()).all(|v| v.is_finite()) {
            self.pending_residual = Some(PendingResidual { sample_time, dt_s, force, torque });
        }
    }

    /// The residual observer, second half: the vehicle reports `acting` at
    /// `sample_time`. Only when it is what the replay planned there (the
    /// command, or the idle law before the first) does the residual measure
    /// the model; otherwise (a lost or late command, the vehicle's own
    /// failsafe) it measures the plan's error and is dropped. The estimate
    /// then moves toward the residual at `disturbance_rate_per_s`.
    fn confirm_residual(&mut self, sample_time: Time, acting: &Acting) {
        let Some(r) = self.pending_residual.take() else { return };
        // Idle residuals count with a vehicle that holds level only: with
        // the open-loop hover wrench they made the NDOB jitter study at
        // 0.25 s each way slightly worse (y RMS 0.302 m against 0.287 m).
        let idle_unused = *acting == Acting::Idle && self.idle != IdleHold::HoldLevel;
        if r.sample_time != sample_time
            || idle_unused
            || *acting == Acting::Failsafe
            || *acting != self.planned_at(sample_time)
        {
            return;
        }
        if *acting == Acting::Idle {
            self.idle_learnt = self.idle_learnt.saturating_add(Time::from_secs_f64(r.dt_s));
        }
        let gain = match self.trend.as_mut() {
            Some(trend) => {
                // The alpha-beta filter with its double pole at
                // exp(-rate dt): the estimate brought to the sample, then
                // both it and its slope corrected by the residual (measured
                // against the extrapolated estimate, so an innovation).
                let pole = (-self.disturbance_rate_per_s * r.dt_s).exp();
                let (alpha, beta) = (1.0 - pole * pole, (1.0 - pole) * (1.0 - pole));
                self.disturbance = trend.at_time(&self.disturbance, sample_time);
                trend.at = sample_time;
                trend.force_rate_n_s += beta / r.dt_s * r.force;
                if self.torque_per_newton.is_none() {
                    trend.torque_rate_nm_s += beta / r.dt_s * r.torque;
                }
                alpha
            }
            None => -(-self.disturbance_rate_per_s * r.dt_s).exp_m1(),
        };
        self.disturbance.force_world_n += gain * r.force;
        match self.torque_per_newton.as_mut() {
            // The thrust that acted (the idle laws keep hover thrust); too
            // little of it says nothing of a lever.
            Some(k) => {
                let thrust_n = match acting {
                    Acting::Wrench(w) => w.thrust_n,
                    _ => self.hover.thrust_n,
                };
                if thrust_n > 0.1 * self.hover.thrust_n {
                    *k += gain * r.torque / thrust_n;
                }
            }
            None => self.disturbance.torque_body_nm += gain * r.torque,
        }
        self.cache = None;
    }

    /// No command yet, the vehicle holding itself level and last seen idle,
    /// and the observer (when on: a rate of 0 learns nothing, so nothing
    /// is waited for) has not yet followed `idle_learning_s` of it.
    fn learning_while_idle(&self) -> bool {
        self.idle == IdleHold::HoldLevel
            && self.disturbance_rate_per_s > 0.0
            && self.commands.is_empty()
            && self.acting_at_latest == Some(Acting::Idle)
            && self.idle_learnt < self.idle_learning
    }

    /// The disturbance the residual observer estimates: force (world
    /// frame) and torque (body frame; with `torque_per_thrust`, at hover
    /// thrust).
    pub fn disturbance_estimate(&self) -> ExternalWrench {
        self.external_under(&self.hover, || self.trend.map_or(Time::ZERO, |t| t.at))
    }

    /// With `disturbance_trend_s`: the residual observer's estimate of the
    /// disturbance's rate of change, force (world frame, N/s) and torque
    /// (body frame, N m/s; zero with `torque_per_thrust`).
    pub fn disturbance_rate_estimate(&self) -> Option<ExternalWrench> {
        self.trend
            .map(|t| ExternalWrench { force_world_n: t.force_rate_n_s, torque_body_nm: t.torque_rate_nm_s })
    }
}

impl Predictor for ReplayPredictor {
    fn on_measurement(&mut self, _now_ground: Time, sample_time_ground: Time, state: &RigidBodyState) {
        if !state.is_finite() || self.latest.is_some_and(|(t, _)| sample_time_ground <= t) {
            return;
        }
        self.observe_residual(sample_time_ground, state);
        self.latest = Some((sample_time_ground, *state));
        self.acting_at_latest = None;
        self.cache = None;
        self.prune();
    }

    /// The vehicle's own report of what acted at the sample: it replaces the
    /// planned command from the sample time to the next apply time.
    fn on_acting(&mut self, sample_time_ground: Time, acting: &Acting) {
        if self.latest.is_none_or(|(t, _)| t != sample_time_ground) {
            return;
        }
        self.confirm_residual(sample_time_ground, acting);
        self.acting_at_latest = Some(match acting {
            Acting::Wrench(w) if !w.is_finite() => Acting::Failsafe,
            a => *a,
        });
        self.cache = None;
    }

    fn predict(&mut self, _now_ground: Time, apply_at_ground: Time) -> Option<RigidBodyState> {
        if self.learning_while_idle() {
            return None;
        }
        self.replay_to(apply_at_ground)
    }

    fn on_command(&mut self, _now_ground: Time, apply_at_ground: Time, wrench: &Wrench) {
        if !wrench.is_finite() {
            return;
        }
        // Apply times are non-decreasing; one that is not replaces the tail
        // (the newer command supersedes what it overtakes).
        while self.commands.back().is_some_and(|(a, _)| *a >= apply_at_ground) {
            self.commands.pop_back();
        }
        // A command acting before the cached target invalidates the cache,
        // and the anchor past its apply time.
        if self.cache.is_some_and(|(t_c, _)| apply_at_ground < t_c) {
            self.cache = None;
        }
        if self.anchor.as_mut().is_some_and(|a| !a.truncate_after(apply_at_ground)) {
            self.anchor = None;
        }
        if self.successor.as_mut().is_some_and(|a| !a.truncate_after(apply_at_ground)) {
            self.successor = None;
        }
        self.commands.push_back((apply_at_ground, *wrench));
        // Bound memory when no measurement arrives for a long time.
        while self.commands.len() > 1 && apply_at_ground - self.commands[0].0 > MAX_HORIZON {
            self.commands.pop_front();
        }
        self.prune();
    }

    fn on_clock_shift(&mut self, delta: Time) {
        if let Some((t, _)) = self.latest.as_mut() {
            *t = t.saturating_add(delta);
        }
        for (t, _) in self.commands.iter_mut() {
            *t = t.saturating_add(delta);
        }
        if let Some((t, _)) = self.cache.as_mut() {
            *t = t.saturating_add(delta);
        }
        for a in self.anchor.iter_mut().chain(self.successor.iter_mut()) {
            a.shift(delta);
        }
        if let Some(trend) = self.trend.as_mut() {
            trend.at = trend.at.saturating_add(delta);
        }
    }

    /// Replays with the controller's model from now on: mass, inertia, CG
    /// and translational equation, and the disturbance held constant over
    /// the horizon.
    fn on_model_estimate(&mut self, now_ground: Time, estimate: &ModelEstimate) {
        if !self.use_controller_model {
            return;
        }
        let filtered = self.estimate_filter.update(now_ground, self.last_horizon, estimate);
        if filtered.model != self.model {
            self.model = filtered.model;
            self.cache = None;
        }
    }

    fn name(&self) -> &'static str {
        "replay"
    }
}
