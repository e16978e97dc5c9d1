//! Test support for the ground crate: the thesis-ch5 vehicle and a minimal
//! lockstep loop (plant + fixed delay queues) around a [`StationCore`]. The
//! lead's full runner comes later; this one has ideal actuation, equal
//! clocks, no loss and no jitter.

#![allow(dead_code)]

use nalgebra::Vector3;
use std::collections::VecDeque;
use teleop_ground::station::{GroundConfig, Outgoing, StationCore};
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel};
use teleop_model::frames::world_from_body_from_euler_zyx;
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{Capabilities, Command, NominalParams, State, Time, VehicleInfo, VehicleMode};

/// SPEC section 4 preset `thesis-ch5`.
pub fn thesis_ch5() -> NominalParams {
    NominalParams {
        mass_kg: 0.468,
        inertia_diag_kg_m2: [4.1e-3, 4.1e-3, 8.8e-3],
        arm_m: 0.225,
        thrust_coeff_n_s2: 2.98e-6,
        drag_coeff_nm_s2: 1.14e-7,
        motor_speed_min_rad_s: 0.0,
        motor_speed_max_rad_s: 1000.0,
    }
}

pub fn info(id: u32) -> VehicleInfo {
    VehicleInfo {
        id,
        nominal: thesis_ch5(),
        capabilities: Capabilities(Capabilities::SIMULATED),
        state_rate_hz: 200.0,
        plant_step: Time::from_millis(1),
        geofence: teleop_protocol::Geofence::default(),
    }
}

pub fn model() -> RigidBodyModel {
    let n = thesis_ch5();
    RigidBodyModel::centred(n.mass_kg, n.inertia_diag_kg_m2)
}

/// The ch5-regulation start: at the origin, at rest, all angles pi/4.
pub fn ch5_start() -> RigidBodyState {
    let q = std::f64::consts::FRAC_PI_4;
    RigidBodyState {
        world_from_body: world_from_body_from_euler_zyx(&Vector3::new(q, q, q)),
        ..Default::default()
    }
}

pub fn wire_state(seq: u64, t: Time, s: &RigidBodyState) -> State {
    let (p, v, q, w) = s.to_wire_arrays();
    State {
        seq,
        sample_time_vehicle: t,
        position_m: p,
        velocity_m_s: v,
        world_from_body_wxyz: q,
        omega_body_rad_s: w,
        motor_speeds_rad_s: [0.0; 4],
        mode: VehicleMode::Remote,
        acting_cmd_seq: 0,
        acting_since_vehicle: Time::ZERO,
        arrival_cmd_seq: 0,
        arrival_vehicle: Time::ZERO,
        lease_ground_id: 0,
    }
}

/// What one run recorded, at every 1 ms plant step.
pub struct Run {
    /// Truth at each millisecond, index = ms since start.
    pub truth: Vec<RigidBodyState>,
    /// `(apply_at_ms, predicted state)` of every command.
    pub predictions: Vec<(usize, RigidBodyState)>,
    pub commands: usize,
}

impl Run {
    pub fn final_state(&self) -> &RigidBodyState {
        self.truth.last().expect("a run has at least one step")
    }

    /// Largest `|x - target|` per axis over `[from_s, end]`.
    pub fn max_error_after(&self, from_s: f64, target: Vector3<f64>) -> Vector3<f64> {
        let from = (from_s * 1000.0) as usize;
        self.truth[from..].iter().fold(Vector3::zeros(), |acc, s| {
            let e = s.position_m - target;
            Vector3::new(acc.x.max(e.x.abs()), acc.y.max(e.y.abs()), acc.z.max(e.z.abs()))
        })
    }
}

/// Runs `config` for `duration_s` against the exact nominal plant (1 kHz RK4,
/// ideal actuation), states sampled at 200 Hz and delivered `tau_b_s` later,
/// commands delivered `tau_f_s` after issue and applied at their apply time.
/// Clocks are equal, so the station does not wait for a clock estimate.
pub fn run_loop(
    config: &GroundConfig,
    start: RigidBodyState,
    tau_f_s: f64,
    tau_b_s: f64,
    duration_s: f64,
) -> Run {
    run_loop_with(config, start, tau_f_s, tau_b_s, duration_s, false)
}

/// As [`run_loop`]; with `initial_known` the t = 0 sample reaches the
/// station at once (the thesis initialises its predictor with the system's
/// initial condition), so commands act from `tau_f` rather than `tau`.
pub fn run_loop_with(
    config: &GroundConfig,
    start: RigidBodyState,
    tau_f_s: f64,
    tau_b_s: f64,
    duration_s: f64,
    initial_known: bool,
) -> Run {
    let mut config = config.clone();
    config.wait_for_clock_estimate = false;
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid config");
    station.attach(Time::ZERO, &info(1));
    let model = model();
    let dt = Time::from_millis(1);
    let tau_f = Time::from_secs_f64(tau_f_s);
    let tau_b = Time::from_secs_f64(tau_b_s);
    let steps = (duration_s * 1000.0).round() as usize;
    let mut state = start;
    let mut acting = Wrench::default(); // motors idle until the first command acts
    let mut cmd_queue: VecDeque<(Time, Command)> = VecDeque::new(); // (arrival, cmd)
    let mut pending: VecDeque<Command> = VecDeque::new(); // arrived, waiting for apply time
    let mut state_queue: VecDeque<(Time, State)> = VecDeque::new();
    let mut truth = Vec::with_capacity(steps + 1);
    let mut predictions = Vec::new();
    let mut commands = 0;
    let mut seq = 0;
    for i in 0..=steps {
        let now = Time::from_millis(i as i64);
        truth.push(state);
        if i % 5 == 0 {
            seq += 1;
            let arrival = if i == 0 && initial_known { now } else { now + tau_b };
            state_queue.push_back((arrival, wire_state(seq, now, &state)));
        }
        while state_queue.front().is_some_and(|(t, _)| *t <= now) {
            let (_, s) = state_queue.pop_front().expect("front exists");
            station.on_state(now, 1, &s);
        }
        if station.next_tick_time() <= now {
            for (_, out) in station.tick(now) {
                if let Outgoing::Command(c) = out {
                    commands += 1;
                    if let Some(r) = station.last_record(1) {
                        let ms = (r.apply_at_ground.as_nanos() / 1_000_000) as usize;
                        predictions.push((ms, r.predicted));
                    }
                    cmd_queue.push_back((now + tau_f, c));
                }
            }
        }
        while cmd_queue.front().is_some_and(|(t, _)| *t <= now) {
            pending.push_back(cmd_queue.pop_front().expect("front exists").1);
        }
        while pending.front().is_some_and(|c| c.apply_at_vehicle <= now) {
            let c = pending.pop_front().expect("front exists");
            acting = Wrench { thrust_n: c.thrust_n, torque_body_nm: Vector3::from(c.torque_body_nm) };
        }
        state = step_rigid_body(&model, &state, &acting, &ExternalWrench::default(), dt.as_secs_f64());
    }
    Run { truth, predictions, commands }
}
