//! Backend and emulator over real UDP on loopback (ports chosen at run
//! time) reach offboard and armed.

use nalgebra::Vector3;
use std::time::{Duration, Instant};
use teleop_live::mavlink_link::*;
use teleop_pixhawk::*;
use teleop_vehicle::{PlantBackend, PlantInput, Preset, VehicleConfig, Wrench};

#[test]
fn backend_and_emulator_over_udp_reach_offboard_and_armed() {
    let mut config = VehicleConfig { preset: Preset::F4501kg, ground_plane: true, ..Default::default() };
    let mut emu_link = UdpTransport::open("udpin:127.0.0.1:0", None).unwrap();
    let port = emu_link.local_addr().unwrap().port();
    config.pixhawk.connection = format!("udpout:127.0.0.1:{port}");
    let link = UdpTransport::open(&config.pixhawk.connection, None).unwrap();
    let mut backend = PixhawkBackend::new(&config, link).unwrap();
    let mut emulator = Px4Emulator::new(&config, 1).unwrap();
    let input = PlantInput::Wrench(Wrench { thrust_n: 9.81, torque_body_nm: Vector3::zeros() });
    let (mut rx, mut tx) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(10);
    // Both sides step 1 ms of their clocks per iteration; UDP carries the bytes.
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
    // The entry sequence takes at least the 1.2 s setpoint warm-up.
    assert!(steps >= 1200, "{steps}");
    assert!(backend.stats().attitude_messages > 0 && backend.stats().position_messages > 0);
    assert!(backend.offboard().clock_offset().is_some(), "TIMESYNC answered");
    // The emulator's udpin link locked to the backend's socket and dropped nothing.
    let backend_port = backend.transport().local_addr().unwrap().port();
    assert_eq!(emu_link.peer().map(|a| a.port()), Some(backend_port));
    assert_eq!(emu_link.peer_lock_stats(), PeerLockStats::default());
}
