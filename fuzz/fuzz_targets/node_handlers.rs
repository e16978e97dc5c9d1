//! Each node's packet handler: packets (2-byte length prefix each) decoded
//! as the nodes decode them and handed to the vehicle core's and the
//! station core's exhaustive `on_message` for their direction, with both
//! cores ticking after each packet that decodes and at the end of each
//! input, as an insecure link (`--insecure`) would
//! deliver anything that decodes. Never a panic, whatever arrives. The
//! cores live across inputs, as a node's do across packets (building them
//! costs 50 times a packet), and are rebuilt every 4,096 inputs; a crash
//! input then reproduces together with the inputs before it in the run.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use std::sync::{Mutex, OnceLock};
use teleop_ground::station::StationCore;
use teleop_protocol::{decode, GroundToVehicle, Time, VehicleToGround};
use teleop_scenarios::Scenario;
use teleop_vehicle::VehicleCore;

fn scenario() -> &'static Scenario {
    static SCENARIO: OnceLock<Scenario> = OnceLock::new();
    SCENARIO.get_or_init(|| {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/ch5-regulation.toml");
        Scenario::load(&path, &[]).expect("the chapter-5 scenario loads")
    })
}

struct Nodes {
    vehicle: VehicleCore,
    station: StationCore,
    now: Time,
    inputs: u32,
}

fn fresh() -> Nodes {
    let scenario = scenario();
    let member = scenario.members()[0].clone();
    let config = scenario.vehicle_config(&member);
    let vehicle = VehicleCore::new_simulated(member.id, &config, 1).expect("the vehicle starts");
    let mut station = StationCore::new(&scenario.ground, Time::ZERO).expect("the station starts");
    station.attach(Time::ZERO, &vehicle.info());
    Nodes { vehicle, station, now: Time::ZERO, inputs: 0 }
}

static NODES: Mutex<Option<Nodes>> = Mutex::new(None);

fuzz_target!(|data: &[u8]| {
    let mut guard = NODES.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    if guard.as_ref().is_none_or(|n| n.inputs >= 4096) {
        *guard = Some(fresh());
    }
    let Nodes { vehicle, station, now, inputs } = guard.as_mut().expect("just built");
    *inputs += 1;
    let mut rest = data;
    while rest.len() >= 2 {
        let len = usize::from(u16::from_le_bytes([rest[0], rest[1]])).min(rest.len() - 2);
        let (packet, tail) = rest[2..].split_at(len);
        rest = tail;
        // 0.1 ms a packet (the plant steps at 1 kHz, once every ten
        // packets), so executions go to the handlers, not to the physics.
        *now = *now + Time::from_secs_f64(0.000_1);
        let now = *now;
        // Most mutated packets do not decode: those cost no tick, so the
        // executions go to the handlers rather than to idle control periods.
        let Ok(decoded) = decode(packet, None) else { continue };
        let id = decoded.envelope.vehicle_id;
        let message = decoded.envelope.message;
        if let Ok(to_vehicle) = GroundToVehicle::try_from(message.clone()) {
            let _ = vehicle.on_message(now, &to_vehicle);
        }
        if let Ok(to_ground) = VehicleToGround::try_from(message) {
            let _ = station.on_message(now, id, &to_ground);
        }
        let _ = vehicle.tick(now);
        let _ = station.tick(now);
    }
    // And one ground control period (2 ms) per input: a core's 4,096
    // inputs run more than 8 s of simulated time, past the failsafe's 0.5 s
    // timeout and the control lease's 2 s.
    *now = *now + Time::from_secs_f64(0.002);
    let _ = vehicle.tick(*now);
    let _ = station.tick(*now);
});
