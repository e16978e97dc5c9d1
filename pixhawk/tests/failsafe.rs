//! With a silent ground link the motor loop's failsafe acts
//! (`PlantInput::Failsafe`): the Pixhawk backend stops streaming setpoints
//! (and asks no disarm in the air), so the autopilot's own offboard-loss
//! failsafe (`COM_OF_LOSS_T`, here the emulator's 1 s default) acts too.

use std::sync::{Arc, Mutex};
use teleop_pixhawk::*;
use teleop_protocol::{Command, CommandMode, Time};
use teleop_vehicle::{
    ActuationReport, BackendInfo, PlantBackend, PlantInput, Preset, RigidBodyState, VehicleConfig,
    VehicleCore, Wrench,
};

const MS: i64 = 1_000_000;

/// What one step looked like from outside the motor loop.
#[derive(Debug, Clone, Copy)]
struct Record {
    failsafe_input: bool,
    setpoints_sent: u64,
    commands_sent: u64,
    emulator_mode: EmulatorMode,
    offboard_losses: u64,
}

/// The emulated Pixhawk, recording each step (the motor loop owns its backend).
struct Recorder {
    inner: EmulatedPixhawk,
    log: Arc<Mutex<Vec<Record>>>,
}

impl PlantBackend for Recorder {
    fn step(&mut self, dt_s: f64, input: &PlantInput) -> ActuationReport {
        let report = self.inner.step(dt_s, input);
        let core = self.inner.backend().offboard().stats();
        self.log.lock().unwrap().push(Record {
            failsafe_input: matches!(input, PlantInput::Failsafe(_)),
            setpoints_sent: core.setpoints_sent,
            commands_sent: core.commands_sent,
            emulator_mode: self.inner.emulator().mode(),
            offboard_losses: self.inner.emulator().stats().offboard_losses,
        });
        report
    }
    fn sample(&mut self) -> RigidBodyState {
        self.inner.sample()
    }
    fn truth(&self) -> Option<RigidBodyState> {
        self.inner.truth()
    }
    fn info(&self) -> BackendInfo {
        self.inner.info()
    }
    fn motor_speeds_rad_s(&self) -> [f64; 4] {
        self.inner.motor_speeds_rad_s()
    }
    fn applied_wrench(&self) -> Wrench {
        self.inner.applied_wrench()
    }
}

#[test]
fn silent_ground_link_stops_setpoints_and_px4_offboard_loss_acts() {
    let config = VehicleConfig {
        preset: Preset::F4501kg,
        ground_plane: true,
        plant: PlantKind::Px4Emu,
        state_rate_hz: 250.0,
        armed_at_start: true,
        ..Default::default()
    };
    let log = Arc::new(Mutex::new(Vec::new()));
    let plant = Recorder { inner: EmulatedPixhawk::new(&config, 1).unwrap(), log: log.clone() };
    let mut core = VehicleCore::new(1, &config, Box::new(plant)).unwrap();
    // The ground flies up for 4 s at 1.1 x hover, one command per 4 ms.
    let mut t = Time::ZERO;
    let mut seq = 0;
    while t < Time(4000 * MS) {
        if t.0 % (4 * MS) == 0 {
            seq += 1;
            let cmd = Command {
                seq,
                issue_time_ground: t,
                ground_id: 1,
                apply_at_vehicle: t,
                thrust_n: 1.1 * 9.81,
                torque_body_nm: [0.0; 3],
                mode: CommandMode::Fly,
                earlier: Default::default(),
            };
            core.on_command(t, &cmd);
        }
        core.tick(t);
        t += Time(MS);
    }
    // Then silence: the motor loop enters failsafe after 0.5 s; the
    // autopilot holds the last setpoint until COM_OF_LOSS_T, then lands
    // (0.5 m/s from about 10 m: about 20 s).
    while t < Time(40_000 * MS) {
        core.tick(t);
        t += Time(MS);
    }
    assert_eq!(core.stats().failsafe_events, 1);
    let log = log.lock().unwrap();
    let first = log.iter().position(|r| r.failsafe_input).expect("failsafe acted");
    let last = log.iter().rposition(|r| r.failsafe_input).unwrap();
    assert_eq!(log[first - 1].emulator_mode, EmulatorMode::Offboard, "flying offboard before the loss");
    // Every failsafe step is contiguous and sends no setpoint and no command (no disarm in the air).
    assert!(log[first..=last].iter().all(|r| r.failsafe_input));
    assert_eq!(log[last].setpoints_sent, log[first - 1].setpoints_sent);
    assert_eq!(log[last].commands_sent, log[first - 1].commands_sent);
    // PX4's COM_OF_LOSS_T (1 s) after the last setpoint, while the motor
    // loop's failsafe is still acting, the autopilot leaves offboard for its
    // COM_OBL_ACT (land). Steps are 1 ms; allow 10 ms for the emulator's step order.
    let lost = log.iter().position(|r| r.offboard_losses == 1).expect("PX4 offboard-loss failsafe acted");
    assert!(lost > first && lost <= last, "offboard lost at step {lost}, failsafe steps {first}..={last}");
    let after_last_setpoint_ms = (lost - (first - 1)) as i64;
    assert!((after_last_setpoint_ms - 1000).abs() <= 10, "{after_last_setpoint_ms} ms");
    assert_eq!(log[lost].emulator_mode, EmulatorMode::Land);
    // Both failsafes end on the ground (below 0.1 m), disarmed.
    assert!(core.truth().unwrap().position_m.z < 0.1);
    assert_eq!(core.mode(), teleop_protocol::VehicleMode::Disarmed);
}
