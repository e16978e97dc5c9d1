//! Plant cost: one RK4 rigid-body step, one full simulated-plant step with
//! motors, and one simulated second of a vehicle (motors, 1 kHz) through the
//! motor loop, from which simulated seconds per wall-clock second follow.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::hint::black_box;
use teleop_protocol::{Command, CommandMode, Time};
use teleop_vehicle::frames::GRAVITY_M_S2;
use teleop_vehicle::{
    step_rigid_body, ActuationConfig, ActuationKind, ExternalWrench, InitialStateConfig, PlantBackend,
    PlantInput, RigidBodyModel, RigidBodyState, SimulatedPlant, VehicleConfig, VehicleCore, Wrench,
};

fn motors_config() -> VehicleConfig {
    VehicleConfig {
        actuation: ActuationConfig {
            kind: ActuationKind::Motors,
            rotor_inertia_kg_m2: 3e-5,
            ..Default::default()
        },
        initial: InitialStateConfig { position_m: [0.0, 0.0, 5.0], ..Default::default() },
        ..Default::default()
    }
}

fn benches(c: &mut Criterion) {
    let mut model = RigidBodyModel::centred(1.0, [0.006, 0.008, 0.015]);
    model.r_g_body_m = Vector3::new(0.02, 0.02, 0.01);
    let state = RigidBodyState { omega_body_rad_s: Vector3::new(1.0, -2.0, 0.5), ..Default::default() };
    let wrench = Wrench { thrust_n: 9.81, torque_body_nm: Vector3::new(0.01, 0.0, -0.002) };
    c.bench_function("step_rigid_body (RK4 + SO(3) projection)", |b| {
        b.iter(|| {
            step_rigid_body(black_box(&model), black_box(&state), &wrench, &ExternalWrench::default(), 1e-3)
        })
    });

    let mut plant = SimulatedPlant::new(&motors_config(), 1).unwrap();
    let hover =
        PlantInput::Wrench(Wrench { thrust_n: 0.468 * GRAVITY_M_S2, torque_body_nm: Vector3::zeros() });
    c.bench_function("simulated plant step (motors, mixer, gyro)", |b| {
        b.iter(|| plant.step(black_box(1e-3), black_box(&hover)))
    });

    let mut core = VehicleCore::new_simulated(1, &motors_config(), 1).unwrap();
    let mut now = Time::ZERO;
    let mut seq = 0;
    core.tick(now);
    c.bench_function("vehicle core: 1 simulated second (motors, 1 kHz, 100 Hz commands)", |b| {
        b.iter(|| {
            for _ in 0..100 {
                seq += 1;
                let cmd = Command {
                    seq,
                    issue_time_ground: now,
                    ground_id: 1,
                    apply_at_vehicle: now + Time::from_millis(20),
                    thrust_n: 0.468 * GRAVITY_M_S2,
                    torque_body_nm: [0.0; 3],
                    mode: CommandMode::Fly,
                    earlier: Default::default(),
                };
                core.on_command(now, &cmd);
                for _ in 0..10 {
                    now += Time::from_millis(1);
                    black_box(core.tick(now));
                }
            }
        })
    });
}

criterion_group!(plant, benches);
criterion_main!(plant);
