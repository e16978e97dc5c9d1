//! Backend and emulator over real TCP on loopback: the test binds the
//! server (the emulator's side) on port 0, the backend connects with
//! `tcpout:` through [`open_transport`], and the two reach offboard and
//! armed as over UDP.

use nalgebra::Vector3;
use std::net::TcpListener;
use std::time::{Duration, Instant};
use teleop_live::mavlink_link::*;
use teleop_pixhawk::*;
use teleop_vehicle::{PlantBackend, PlantInput, Preset, VehicleConfig, Wrench};

#[test]
fn backend_and_emulator_over_tcp_reach_offboard_and_armed() {
    let mut config = VehicleConfig { preset: Preset::F4501kg, ground_plane: true, ..Default::default() };
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    config.pixhawk.connection = format!("tcpout:{}", listener.local_addr().unwrap());
    config.validate().unwrap();
    let link = open_transport(&config.pixhawk.connection, None).unwrap();
    let mut backend = PixhawkBackend::new(&config, link).unwrap();
    let input = PlantInput::Wrench(Wrench { thrust_n: 9.81, torque_body_nm: Vector3::zeros() });
    // The first step starts the (threaded) connect and returns at once.
    backend.step(0.001, &input);
    let (stream, _) = listener.accept().unwrap();
    let mut emu_link = TcpTransport::from_stream(stream).unwrap();
    let mut emulator = Px4Emulator::new(&config, 1).unwrap();
    let (mut rx, mut tx) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut steps = 0;
    while !(emulator.armed() && backend.offboard().phase() == OffboardPhase::Active) {
        assert!(Instant::now() < deadline, "not armed after {steps} steps: {:?}", backend.offboard().phase());
        backend.step(0.001, &input);
        rx.clear();
        emu_link.recv(&mut rx, 1 << 16).unwrap();
        emulator.receive(&rx);
        emulator.step(0.001);
        tx.clear();
        emulator.take_output(&mut tx);
        emu_link.send(&tx).unwrap();
        steps += 1;
        if steps % 50 == 0 {
            std::thread::sleep(Duration::from_millis(1));
        }
    }
    assert_eq!(emulator.mode(), EmulatorMode::Offboard);
    // At least the 1.2 s setpoint warm-up (1 ms steps).
    assert!(steps >= 1200, "{steps}");
    assert!(backend.stats().attitude_messages > 0 && backend.stats().position_messages > 0);
    assert_eq!(backend.stats().transport_errors, 0);
    // A stream never tears frames: the emulator's framer saw no bad frame.
    assert_eq!(emulator.framer_stats().bad_frames, 0);
}
