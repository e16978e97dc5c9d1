//! One station tick for one vehicle (predictor + controller + command), at
//! 0.1 to 2 s total delay (both ways), for the ch5 and replay predictors. Each
//! iteration delivers one fresh measurement and runs one 2 ms control tick.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::hint::black_box;
use teleop_ground::predictors::{Ch5GainsKeyword, Ch5GainsSetting, Ch5PredictorConfig, PredictorConfig};
use teleop_ground::reference::{HoverReference, ReferenceConfig};
use teleop_ground::station::{GroundConfig, StationCore};
use teleop_model::frames::world_from_body_from_euler_zyx;
use teleop_model::RigidBodyState;
use teleop_protocol::{Capabilities, NominalParams, State, Time, VehicleInfo, VehicleMode};

fn info() -> VehicleInfo {
    VehicleInfo {
        id: 1,
        nominal: NominalParams {
            mass_kg: 0.468,
            inertia_diag_kg_m2: [4.1e-3, 4.1e-3, 8.8e-3],
            arm_m: 0.225,
            thrust_coeff_n_s2: 2.98e-6,
            drag_coeff_nm_s2: 1.14e-7,
            motor_speed_min_rad_s: 0.0,
            motor_speed_max_rad_s: 1000.0,
        },
        capabilities: Capabilities(Capabilities::SIMULATED),
        state_rate_hz: 200.0,
        plant_step: Time::from_millis(1),
        geofence: teleop_protocol::Geofence::default(),
    }
}

fn state(seq: u64, t: Time) -> State {
    let s = RigidBodyState {
        position_m: Vector3::new(0.1, -0.2, 1.0),
        velocity_m_s: Vector3::new(0.3, 0.0, -0.1),
        world_from_body: world_from_body_from_euler_zyx(&Vector3::new(0.05, -0.03, 0.4)),
        omega_body_rad_s: Vector3::new(0.1, 0.2, -0.1),
    };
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

fn bench_tick(c: &mut Criterion) {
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
            ("replay", PredictorConfig::Replay(Default::default())),
        ];
        for (name, predictor) in predictors {
            let config = GroundConfig {
                forward_delay_nominal_s: half,
                backward_delay_nominal_s: half,
                wait_for_clock_estimate: false,
                predictor,
                reference: ReferenceConfig::Hover(HoverReference {
                    position_m: [0.0, 0.0, 1.0],
                    yaw_rad: 0.0,
                }),
                ..GroundConfig::default()
            };
            let mut station = StationCore::new(&config, Time::ZERO).expect("valid config");
            station.attach(Time::ZERO, &info());
            let tau_b = Time::from_secs_f64(half);
            let mut now = Time::ZERO;
            let mut seq = 0;
            let mut step = |station: &mut StationCore| {
                now += Time::from_millis(2);
                seq += 1;
                station.on_state(now, 1, &state(seq, now - tau_b));
                station.tick(now)
            };
            // Warm up: fill the history and the commands in flight.
            for _ in 0..(2.0 * total_delay_s / 0.002) as usize + 10 {
                step(&mut station);
            }
            c.bench_function(&format!("tick_{name}_{total_delay_s}s"), |b| {
                b.iter(|| black_box(step(&mut station)))
            });
        }
    }
}

criterion_group!(benches, bench_tick);
criterion_main!(benches);
