//! MAVLink 2 signing (`vehicle.pixhawk.signing_key_path`): the backend
//! signs every frame and the emulator (like PX4 with `MAV_SIGN_CFG`)
//! accepts only frames signed with its key.

use nalgebra::Vector3;
use std::path::PathBuf;
use teleop_pixhawk::*;
use teleop_vehicle::{PlantBackend, PlantInput, Preset, VehicleConfig, Wrench};

const KEY_A: &str = "# test key\n00112233445566778899aabbccddeeff00112233445566778899aabbccddeeff\n";
const KEY_B: &str = "ffeeddccbbaa99887766554433221100ffeeddccbbaa99887766554433221100\n";

fn key_file(name: &str, contents: &str) -> PathBuf {
    let path = std::env::temp_dir().join(format!("teleop-mav-signing-{}-{name}.key", std::process::id()));
    std::fs::write(&path, contents).unwrap();
    path
}

fn config(key: Option<PathBuf>) -> VehicleConfig {
    let mut c = VehicleConfig { preset: Preset::F4501kg, ground_plane: true, ..Default::default() };
    c.pixhawk.signing_key_path = key;
    c
}

/// Backend (configured by `backend_config`) and an emulator with `emulator_key`, 3 s of 1 ms steps.
fn fly(
    backend_config: &VehicleConfig,
    emulator_key: Option<&MavSigningKey>,
) -> (PixhawkBackend<MemoryTransport>, Px4Emulator) {
    let (a, mut b) = memory_pair();
    let mut backend = PixhawkBackend::new(backend_config, a).unwrap();
    let mut emulator = Px4Emulator::new(&config(None), 1).unwrap();
    emulator.set_signing_key(emulator_key);
    let input = PlantInput::Wrench(Wrench { thrust_n: 9.81, torque_body_nm: Vector3::zeros() });
    let mut bytes = Vec::new();
    for _ in 0..3000 {
        backend.step(0.001, &input);
        bytes.clear();
        b.recv(&mut bytes, usize::MAX).unwrap();
        emulator.receive(&bytes);
        emulator.step(0.001);
        bytes.clear();
        emulator.take_output(&mut bytes);
        b.send(&bytes).unwrap();
    }
    (backend, emulator)
}

#[test]
fn signed_traffic_is_accepted_both_ways() {
    let path = key_file("a-ok", KEY_A);
    let key = MavSigningKey::load(&path).unwrap();
    let (backend, emulator) = fly(&config(Some(path.clone())), Some(&key));
    assert!(emulator.armed());
    assert_eq!(emulator.mode(), EmulatorMode::Offboard);
    assert_eq!(backend.offboard().phase(), OffboardPhase::Active);
    let (e, b) = (emulator.framer_stats(), backend.framer_stats());
    assert_eq!((e.unsigned_refused, e.bad_signatures), (0, 0), "{e:?}");
    assert_eq!((b.unsigned_refused, b.bad_signatures), (0, 0), "{b:?}");
    // The lockstep px4-emu plant gives its emulator the same key.
    let mut plant = EmulatedPixhawk::new(&config(Some(path.clone())), 1).unwrap();
    for _ in 0..3000 {
        plant.step(0.001, &PlantInput::Wrench(Wrench { thrust_n: 9.81, torque_body_nm: Vector3::zeros() }));
    }
    assert!(plant.emulator().armed());
    assert_eq!(plant.emulator().framer_stats().unsigned_refused, 0);
    let _ = std::fs::remove_file(path);
}

#[test]
fn unsigned_traffic_is_refused_by_a_signing_emulator() {
    let key = MavSigningKey::from_key_file_contents(KEY_A).unwrap();
    let (backend, emulator) = fly(&config(None), Some(&key));
    assert!(!emulator.armed());
    assert_eq!(emulator.mode(), EmulatorMode::Manual);
    // Every frame the backend sent (at least one per step) was refused.
    let e = emulator.framer_stats();
    assert!(e.unsigned_refused >= 3000, "{e:?}");
    assert_eq!(emulator.stats().messages, 0);
    assert_ne!(backend.offboard().phase(), OffboardPhase::Active);
}

#[test]
fn wrongly_signed_traffic_is_refused() {
    let path = key_file("b-wrong", KEY_B);
    let key_a = MavSigningKey::from_key_file_contents(KEY_A).unwrap();
    let (backend, emulator) = fly(&config(Some(path.clone())), Some(&key_a));
    assert!(!emulator.armed());
    let e = emulator.framer_stats();
    assert!(e.bad_signatures >= 3000, "{e:?}");
    assert_eq!(emulator.stats().messages, 0);
    // And the backend refuses the emulator's frames, signed with the other key.
    assert!(backend.framer_stats().bad_signatures > 0);
    assert_eq!(backend.stats().attitude_messages, 0);
    let _ = std::fs::remove_file(path);
}

#[test]
fn key_file_errors_name_the_field_and_the_problem() {
    let missing = std::env::temp_dir().join("teleop-no-such-signing.key");
    let err = PixhawkBackend::new(&config(Some(missing)), memory_pair().0).err().unwrap().to_string();
    assert!(err.contains("pixhawk.signing_key_path") && err.contains("cannot read"), "{err}");
    let short = key_file("short", "0011");
    let err = PixhawkBackend::new(&config(Some(short.clone())), memory_pair().0).err().unwrap().to_string();
    assert!(err.contains("pixhawk.signing_key_path") && err.contains("64 hexadecimal digits"), "{err}");
    let _ = std::fs::remove_file(short);
    // Same format as `teleop keygen`: a key written by the protocol crate loads.
    let k = teleop_protocol::Key::from_bytes([7; 32]).to_key_file_contents();
    assert_eq!(MavSigningKey::from_key_file_contents(&k).unwrap(), MavSigningKey::from_bytes([7; 32]));
}
