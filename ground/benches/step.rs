//! One station tick for one vehicle (measurements in, predictor,
//! controller, command out) at 0.1 to 2 s total delay (both ways), for the
//! ch5 predictor and the replay predictor with and without reuse (issue 15,
//! item 2; the full replay is the baseline, in the same run).
//!
//! The vehicle is simulated alongside (1 kHz RK4 with a small force and
//! torque disturbance, states at 200 Hz delivered half the delay late,
//! commands applied at their apply times), so every measurement is one the
//! commands produced, as in flight. Only the station's calls are timed.
//! Before criterion runs, each case prints the mean / p50 / p99 / max of
//! 5,000 single ticks (the reuse's worst tick is one that starts a new
//! anchor), also written to `target/replay-cost.csv` for
//! `docs/tools/plot-performance.py`.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::collections::VecDeque;
use std::hint::black_box;
use std::time::{Duration, Instant};
use teleop_ground::predictors::{
    Ch5GainsKeyword, Ch5GainsSetting, Ch5PredictorConfig, PredictorConfig, ReplayPredictorConfig,
};
use teleop_ground::reference::{HoverReference, ReferenceConfig};
use teleop_ground::station::{GroundConfig, Outgoing, StationCore};
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{Capabilities, Command, NominalParams, State, Time, VehicleInfo, VehicleMode};

const NOMINAL: NominalParams = NominalParams {
    mass_kg: 0.468,
    inertia_diag_kg_m2: [4.1e-3, 4.1e-3, 8.8e-3],
    arm_m: 0.225,
    thrust_coeff_n_s2: 2.98e-6,
    drag_coeff_nm_s2: 1.14e-7,
    motor_speed_min_rad_s: 0.0,
    motor_speed_max_rad_s: 1000.0,
};

fn info() -> VehicleInfo {
    VehicleInfo {
        id: 1,
        nominal: NOMINAL,
        capabilities: Capabilities(Capabilities::SIMULATED),
        state_rate_hz: 200.0,
        plant_step: Time::from_millis(1),
        geofence: teleop_protocol::Geofence::default(),
    }
}

/// A state sample; `acting` is the command acting at `t` and `arrived` the
/// latest to arrive (seq, since / arrival time).
fn wire_state(seq: u64, t: Time, s: &RigidBodyState, acting: (u64, Time), arrived: (u64, Time)) -> State {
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
        acting_cmd_seq: acting.0,
        acting_since_vehicle: acting.1,
        arrival_cmd_seq: arrived.0,
        arrival_vehicle: arrived.1,
        lease_ground_id: 0,
    }
}

/// The station and the simulated vehicle it flies.
struct Flight {
    station: StationCore,
    model: RigidBodyModel,
    disturbance: ExternalWrench,
    now: Time,
    tau_f: Time,
    tau_b: Time,
    state: RigidBodyState,
    acting: Wrench,
    /// Sequence number and apply time of the acting command.
    acting_since: (u64, Time),
    /// Sequence number and arrival time of the latest command to arrive.
    arrived: (u64, Time),
    seq: u64,
    /// States in flight, by arrival at the ground.
    states: VecDeque<(Time, State)>,
    /// Commands in flight, by arrival at the vehicle.
    in_flight: VecDeque<(Time, Command)>,
    /// Commands arrived, waiting for their apply time.
    commands: VecDeque<Command>,
}

const REFERENCE_M: [f64; 3] = [0.0, 0.0, 1.0];

impl Flight {
    fn new(predictor: PredictorConfig, half_delay_s: f64) -> Flight {
        let config = GroundConfig {
            forward_delay_nominal_s: half_delay_s,
            backward_delay_nominal_s: half_delay_s,
            wait_for_clock_estimate: false,
            predictor,
            reference: ReferenceConfig::Hover(HoverReference { position_m: REFERENCE_M, yaw_rad: 0.0 }),
            ..GroundConfig::default()
        };
        let mut station = StationCore::new(&config, Time::ZERO).expect("valid config");
        station.attach(Time::ZERO, &info());
        Flight {
            station,
            model: RigidBodyModel::centred(NOMINAL.mass_kg, NOMINAL.inertia_diag_kg_m2),
            disturbance: ExternalWrench {
                force_world_n: Vector3::new(0.02, -0.01, 0.0),
                torque_body_nm: Vector3::new(5e-5, -3e-5, 0.0),
            },
            now: Time::ZERO,
            tau_f: Time::from_secs_f64(half_delay_s),
            tau_b: Time::from_secs_f64(half_delay_s),
            state: RigidBodyState { position_m: Vector3::from(REFERENCE_M), ..Default::default() },
            acting: Wrench {
                thrust_n: NOMINAL.mass_kg * teleop_model::frames::GRAVITY_M_S2,
                ..Wrench::default()
            },
            acting_since: (0, Time::ZERO),
            arrived: (0, Time::ZERO),
            seq: 0,
            states: VecDeque::new(),
            in_flight: VecDeque::new(),
            commands: VecDeque::new(),
        }
    }

    /// The vehicle's 2 ms: plant steps, samples, commands taking effect.
    fn fly(&mut self) {
        for _ in 0..2 {
            // What arrives and takes effect at `now`, then the step to now + 1 ms.
            while self.in_flight.front().is_some_and(|(t, _)| *t <= self.now) {
                let (t, c) = self.in_flight.pop_front().expect("front exists");
                self.arrived = (c.seq, t);
                self.commands.push_back(c);
            }
            while self.commands.front().is_some_and(|c| c.apply_at_vehicle <= self.now) {
                let c = self.commands.pop_front().expect("front exists");
                self.acting =
                    Wrench { thrust_n: c.thrust_n, torque_body_nm: Vector3::from(c.torque_body_nm) };
                self.acting_since = (c.seq, c.apply_at_vehicle);
            }
            if self.now.as_nanos() % 5_000_000 == 0 {
                self.seq += 1;
                let sample = wire_state(self.seq, self.now, &self.state, self.acting_since, self.arrived);
                self.states.push_back((self.now + self.tau_b, sample));
            }
            self.state = step_rigid_body(&self.model, &self.state, &self.acting, &self.disturbance, 1e-3);
            self.now += Time::from_millis(1);
        }
    }

    /// The station's part, timed: measurements that arrived, one tick.
    fn tick(&mut self) -> Duration {
        let start = Instant::now();
        while self.states.front().is_some_and(|(t, _)| *t <= self.now) {
            let (_, s) = self.states.pop_front().expect("front exists");
            self.station.on_state(self.now, 1, &s);
        }
        let out = self.station.tick(self.now);
        let spent = start.elapsed();
        // Commands reach the vehicle half the delay later.
        for (_, o) in black_box(out) {
            if let Outgoing::Command(c) = o {
                self.in_flight.push_back((self.now + self.tau_f, c));
            }
        }
        spent
    }

    fn position_error_m(&self) -> f64 {
        (self.state.position_m - Vector3::from(REFERENCE_M)).norm()
    }
}

fn bench_tick(c: &mut Criterion) {
    let mut csv = String::from("predictor,total_delay_s,mean_us,p50_us,p99_us,max_us\n");
    for total_delay_s in [0.1, 0.2, 0.5, 1.0, 2.0] {
        let half = total_delay_s / 2.0;
        let predictors = [
            (
                "ch5",
                PredictorConfig::Ch5(Ch5PredictorConfig {
                    gains: Ch5GainsSetting::Keyword(Ch5GainsKeyword::Auto),
                    ..Default::default()
                }),
            ),
            ("replay", PredictorConfig::Replay(ReplayPredictorConfig::default())),
            (
                "replay_full",
                PredictorConfig::Replay(ReplayPredictorConfig { reuse: false, ..Default::default() }),
            ),
        ];
        for (name, predictor) in predictors {
            let mut flight = Flight::new(predictor, half);
            // Warm up: fill the history and the commands in flight, and fly
            // long enough for the loop to settle.
            for _ in 0..((2.0 * total_delay_s + 2.0) / 0.002) as usize {
                flight.fly();
                flight.tick();
            }
            let mut ticks: Vec<Duration> = (0..5_000)
                .map(|_| {
                    flight.fly();
                    flight.tick()
                })
                .collect();
            ticks.sort();
            let us = |q: f64| ticks[((ticks.len() - 1) as f64 * q) as usize].as_secs_f64() * 1e6;
            let mean_us = ticks.iter().sum::<Duration>().as_secs_f64() * 1e6 / ticks.len() as f64;
            csv += &format!(
                "{name},{total_delay_s},{mean_us:.3},{:.3},{:.3},{:.3}\n",
                us(0.5),
                us(0.99),
                us(1.0)
            );
            println!(
                "tick_{name}_{total_delay_s}s: mean {mean_us:.1} us, p50 {:.1} us, p99 {:.1} us, max {:.1} us over {} \
                 ticks; position error {:.3} m",
                us(0.5),
                us(0.99),
                us(1.0),
                ticks.len(),
                flight.position_error_m()
            );
            // The replay learns the disturbance and holds the hover; the
            // chapter-5 predictor does not know it and drifts off from 1 s
            // total delay (its cost does not depend on the state).
            if name != "ch5" {
                assert!(flight.position_error_m() < 0.1, "the flight diverged: {name} at {total_delay_s} s");
            }
            c.bench_function(&format!("tick_{name}_{total_delay_s}s"), |b| {
                b.iter_custom(|iters| {
                    (0..iters)
                        .map(|_| {
                            flight.fly();
                            flight.tick()
                        })
                        .sum()
                })
            });
        }
    }
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../target/replay-cost.csv");
    match std::fs::write(path, csv) {
        Ok(()) => println!("wrote {path}"),
        Err(e) => eprintln!("could not write {path}: {e}"),
    }
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
