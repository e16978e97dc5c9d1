//! The Pixhawk path's per-step cost: one backend step with a setpoint
//! (pump the link, normalise the wrench, encode and frame the MAVLink
//! messages, send) and one PX4 emulator step (frame and handle one
//! setpoint, run its mode logic, step the simulated plant, emit its
//! streams). Both run once per 1 kHz motor-loop step.

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::Vector3;
use std::hint::black_box;
use teleop_pixhawk::codec::common::{MavMessage, SET_ACTUATOR_CONTROL_TARGET_DATA};
use teleop_pixhawk::codec::encode_into;
use teleop_pixhawk::*;
use teleop_vehicle::{PlantBackend, PlantInput, Preset, VehicleConfig, Wrench};

fn config() -> VehicleConfig {
    VehicleConfig { preset: Preset::F4501kg, ground_plane: true, ..Default::default() }
}

fn backend_step(c: &mut Criterion) {
    let (link, mut far) = memory_pair();
    let mut backend = PixhawkBackend::new(&config(), link).unwrap();
    let input = PlantInput::Wrench(Wrench { thrust_n: 9.81, torque_body_nm: Vector3::new(0.01, -0.02, 0.0) });
    let mut sink = Vec::new();
    c.bench_function("pixhawk backend step (setpoint encode + frame)", |b| {
        b.iter(|| {
            backend.step(0.001, black_box(&input));
            sink.clear();
            let _ = far.recv(&mut sink, usize::MAX);
        })
    });
}

fn emulator_step(c: &mut Criterion) {
    let mut emulator = Px4Emulator::new(&config(), 1).unwrap();
    let mut frame = Vec::new();
    let header = mavlink::MavHeader { system_id: 245, component_id: 191, sequence: 0 };
    let setpoint = MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
        controls: [0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0],
        target_system: 1,
        target_component: 1,
        ..Default::default()
    });
    encode_into(&mut frame, header, &setpoint);
    let mut out = Vec::new();
    c.bench_function("px4 emulator step (one setpoint in)", |b| {
        b.iter(|| {
            emulator.receive(black_box(&frame));
            emulator.step(0.001);
            out.clear();
            emulator.take_output(&mut out);
        })
    });
}

criterion_group!(benches, backend_step, emulator_step);
criterion_main!(benches);
