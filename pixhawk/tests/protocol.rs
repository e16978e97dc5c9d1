//! The offboard entry sequence, refusals and timeouts, stale-link
//! behaviour, and malformed or flooding traffic.

use mavlink::dialects::common::*;
use mavlink::MavHeader;
use nalgebra::Vector3;
use teleop_pixhawk::codec::encode_into;
use teleop_pixhawk::*;
use teleop_protocol::{Command, CommandMode, Time};
use teleop_vehicle::{PlantBackend, PlantInput, Preset, VehicleConfig, VehicleCore, Wrench};

const MS: i64 = 1_000_000;

fn autopilot() -> MavHeader {
    MavHeader { system_id: 1, component_id: 1, sequence: 0 }
}

fn heartbeat(armed: bool, main_mode: u32) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: main_mode << 16,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: MavState::MAV_STATE_STANDBY,
        mavlink_version: 3,
    })
}

fn ack(command: MavCmd, result: MavResult) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA { command, result, ..Default::default() })
}

fn hover() -> Setpoint {
    Setpoint::ActuatorControls(NormalizedControls { roll_pitch_yaw_frd: [0.0; 3], throttle: 0.3 })
}

/// Polls every millisecond from `from` to `to` and returns the COMMAND_LONGs sent, with their times.
fn run(core: &mut OffboardCore, from: i64, to: i64) -> Vec<(i64, COMMAND_LONG_DATA)> {
    run_with(core, from, to, false)
}

/// As [`run`], with the autopilot's 1 Hz heartbeat (disarmed, manual) when `beat`.
fn run_with(core: &mut OffboardCore, from: i64, to: i64, beat: bool) -> Vec<(i64, COMMAND_LONG_DATA)> {
    let mut sent = Vec::new();
    let mut out = Vec::new();
    for ms in from..to {
        if beat && ms % 1000 == 0 {
            core.on_message(Time(ms * MS), &autopilot(), &heartbeat(false, 1));
        }
        out.clear();
        core.poll(Time(ms * MS), Some(hover()), &mut out);
        for m in &out {
            if let MavMessage::COMMAND_LONG(c) = m {
                sent.push((ms, c.clone()));
            }
        }
    }
    sent
}

#[test]
fn entry_sequence_runs_in_order_intervals_then_offboard_then_arm() {
    let config = PixhawkConfig::default();
    let mut core = OffboardCore::new(&config);
    // Nothing but heartbeats and setpoints before the autopilot is heard.
    assert!(run(&mut core, 0, 100).is_empty());
    assert_eq!(core.phase(), OffboardPhase::WaitingForAutopilot);
    assert!(core.stats().heartbeats_sent == 1 && core.stats().setpoints_sent == 100);
    core.on_message(Time(100 * MS), &autopilot(), &heartbeat(false, 1));
    let mut order = Vec::new();
    let mut t = 100;
    // Answer each command 1 ms after it leaves, until armed.
    while core.phase() != OffboardPhase::Active && t < 5000 {
        let sent = run(&mut core, t, t + 1);
        t += 1;
        for (_, c) in sent {
            order.push((t, c.command, c.param1));
            core.on_message(Time(t * MS), &autopilot(), &ack(c.command, MavResult::MAV_RESULT_ACCEPTED));
        }
    }
    assert_eq!(core.phase(), OffboardPhase::Active);
    let kinds: Vec<MavCmd> = order.iter().map(|o| o.1).collect();
    assert_eq!(
        kinds,
        [
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            MavCmd::MAV_CMD_DO_SET_MODE,
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        ]
    );
    let ids: Vec<u32> = order[..3].iter().map(|o| o.2 as u32).collect();
    assert_eq!(ids, [31, 32, 105], "ATTITUDE_QUATERNION, LOCAL_POSITION_NED, HIGHRES_IMU");
    // Offboard is asked only after 1.2 s of streaming (streaming began at t = 0).
    assert!(order[3].0 >= 1200, "offboard requested at {} ms", order[3].0);
    assert_eq!(order[4].2, 1.0, "arm");
}

#[test]
fn a_refusal_waits_and_retries_and_a_timeout_resends_then_gives_up() {
    let config = PixhawkConfig::default();
    let mut core = OffboardCore::new(&config);
    core.on_message(Time(0), &autopilot(), &heartbeat(false, 1));
    let mut t = 0;
    let mut mode_requests = Vec::new();
    // Accept the intervals; refuse offboard twice, then accept.
    while t < 6000 && core.phase() != OffboardPhase::Arming {
        for (_, c) in run_with(&mut core, t, t + 1, true) {
            let result = if c.command == MavCmd::MAV_CMD_DO_SET_MODE {
                mode_requests.push(t);
                if mode_requests.len() <= 2 {
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                } else {
                    MavResult::MAV_RESULT_ACCEPTED
                }
            } else {
                MavResult::MAV_RESULT_ACCEPTED
            };
            core.on_message(Time(t * MS), &autopilot(), &ack(c.command, result));
            if result != MavResult::MAV_RESULT_ACCEPTED {
                assert!(matches!(core.last_error(), Some(OffboardError::Refused { .. })));
            }
        }
        t += 1;
    }
    assert_eq!(mode_requests.len(), 3);
    // Each retry after a refusal waits refusal_retry_delay_s (1 s).
    assert!(mode_requests[1] - mode_requests[0] >= 1000 && mode_requests[2] - mode_requests[1] >= 1000);
    assert_eq!(core.stats().refusals, 2);
    assert_eq!(core.last_error(), None, "an accepted command clears the error");
    // Now the arm command is never answered: resent every 0.5 s, then given up.
    let arms = run_with(&mut core, t, t + 5000, true);
    let times: Vec<i64> = arms.iter().map(|a| a.0).collect();
    assert_eq!(times.len(), config.command_attempts as usize, "{times:?}");
    for w in times.windows(2) {
        assert_eq!(w[1] - w[0], 500);
    }
    let confirmations: Vec<u8> = arms.iter().map(|a| a.1.confirmation).collect();
    assert_eq!(confirmations, [0, 1, 2, 3, 4]);
    assert_eq!(core.phase(), OffboardPhase::Failed);
    assert_eq!(
        core.last_error(),
        Some(&OffboardError::Timeout { command: "ARM", attempts: config.command_attempts })
    );
}

#[test]
fn traffic_from_another_system_is_ignored() {
    let mut core = OffboardCore::new(&PixhawkConfig::default());
    let stranger = MavHeader { system_id: 7, component_id: 1, sequence: 0 };
    core.on_message(Time(0), &stranger, &heartbeat(true, 6));
    assert_eq!(core.phase(), OffboardPhase::WaitingForAutopilot);
    assert_eq!(core.stats().foreign_ignored, 1);
}

/// Armed at start (these tests are about the offboard link once flying;
/// arming through the ground's Arm is tested in the motor loop's tests).
fn f450_config() -> VehicleConfig {
    VehicleConfig {
        preset: Preset::F4501kg,
        ground_plane: true,
        plant: PlantKind::Px4Emu,
        state_rate_hz: 250.0,
        armed_at_start: true,
        ..Default::default()
    }
}

fn thrust_cmd(seq: u64, now: Time, thrust_n: f64) -> Command {
    Command {
        seq,
        issue_time_ground: now,
        ground_id: 1,
        apply_at_vehicle: now,
        thrust_n,
        torque_body_nm: [0.0; 3],
        mode: CommandMode::Fly,
        earlier: Default::default(),
    }
}

#[test]
fn emulated_pixhawk_reaches_offboard_armed_and_flies_up() {
    let mut plant = EmulatedPixhawk::new(&f450_config(), 1).unwrap();
    // 3 s at 1 kHz with 1.2 x hover thrust.
    for _ in 0..3000 {
        plant.step(
            0.001,
            &PlantInput::Wrench(Wrench { thrust_n: 1.2 * 9.81, torque_body_nm: Vector3::zeros() }),
        );
        plant.sample();
    }
    assert_eq!(plant.backend().offboard().phase(), OffboardPhase::Active);
    assert!(plant.emulator().armed());
    assert_eq!(plant.emulator().mode(), EmulatorMode::Offboard);
    let z = plant.truth().unwrap().position_m.z;
    // Armed at about 1.25 s, then 0.2 g up for about 1.75 s: z ~ 0.5 * 1.962 * 1.75^2 = 3.0 m.
    // Motor lag is off (ideal actuation); 20 % tolerance for the arming instant.
    assert!((z - 3.0).abs() < 0.6, "z = {z}");
    // The sample is the latest state message (f32, at most one 4 ms period
    // old at about 3.4 m/s, so about 0.014 m behind): within 0.05 m.
    let sensed = plant.sample();
    assert!((sensed.position_m - plant.truth().unwrap().position_m).norm() < 0.05);
}

#[test]
fn stale_link_stops_streaming_and_the_autopilot_failsafe_lands() {
    let mut config = f450_config();
    config.initial.position_m = [0.0, 0.0, 0.0];
    let backend = EmulatedPixhawk::new(&config, 1).unwrap();
    let mut core = VehicleCore::new(1, &config, Box::new(backend)).unwrap();
    // The ground flies the vehicle up for 4 s at 1.1 x hover, one command per 4 ms.
    let mut seq = 0;
    let mut t = Time::ZERO;
    while t < Time(4000 * MS) {
        if t.0 % (4 * MS) == 0 {
            seq += 1;
            core.on_command(t, &thrust_cmd(seq, t, 1.1 * 9.81));
        }
        core.tick(t);
        t += Time(MS);
    }
    let z_at_loss = core.truth().unwrap().position_m.z;
    assert!(z_at_loss > 1.0, "climbed to {z_at_loss}");
    // Then the link goes silent for 36 s: the motor loop's failsafe stops
    // the setpoint stream (PlantInput::Failsafe), PX4 holds the last
    // setpoint for COM_OF_LOSS_T (1 s), then lands at 0.5 m/s from about
    // 10 m; the motor loop sees the touchdown and turns the motors off.
    while t < Time(40_000 * MS) {
        core.tick(t);
        t += Time(MS);
    }
    let stats = core.stats();
    assert_eq!(stats.failsafe_events, 1);
    assert!(core.truth().unwrap().position_m.z < 0.1);
    // Vehicle-side touchdown or PX4's land (whichever came first) ended the flight.
    assert_eq!(core.mode(), teleop_protocol::VehicleMode::Disarmed);
}

#[test]
fn motors_off_stops_setpoints_and_px4_offboard_loss_lands_after_com_of_loss_t() {
    let mut plant = EmulatedPixhawk::new(&f450_config(), 1).unwrap();
    let up = PlantInput::Wrench(Wrench { thrust_n: 1.1 * 9.81, torque_body_nm: Vector3::zeros() });
    for _ in 0..3000 {
        plant.step(0.001, &up);
    }
    assert_eq!(plant.emulator().mode(), EmulatorMode::Offboard);
    let sent = plant.backend().offboard().stats().setpoints_sent;
    // The motor loop says motors off (disarm or failsafe touchdown): nothing more is streamed.
    for _ in 0..900 {
        plant.step(0.001, &PlantInput::MotorsOff);
    }
    assert_eq!(plant.backend().offboard().stats().setpoints_sent, sent);
    // The backend asked to disarm; PX4 refuses that in the air.
    assert!(plant.emulator().stats().refusals >= 1);
    assert!(plant.emulator().armed());
    // Before COM_OF_LOSS_T (1 s) PX4 still holds offboard on the last setpoint.
    assert_eq!(plant.emulator().mode(), EmulatorMode::Offboard);
    for _ in 0..200 {
        plant.step(0.001, &PlantInput::MotorsOff);
    }
    assert_eq!(plant.emulator().mode(), EmulatorMode::Land);
    assert_eq!(plant.emulator().stats().offboard_losses, 1);
    for _ in 0..20_000 {
        plant.step(0.001, &PlantInput::MotorsOff);
    }
    assert!(!plant.emulator().armed(), "landed and disarmed");
    assert!(plant.truth().unwrap().position_m.z < 0.06);
    // And the backend noticed the autopilot left offboard.
    assert_ne!(plant.backend().offboard().phase(), OffboardPhase::Active);
}

#[test]
fn malformed_and_flooding_traffic_never_stalls_a_step() {
    let mut config = f450_config();
    config.pixhawk.max_messages_per_step = 64;
    let mut plant = EmulatedPixhawk::new(&config, 1).unwrap();
    let hover = PlantInput::Wrench(Wrench { thrust_n: 9.81, torque_body_nm: Vector3::zeros() });
    for _ in 0..2000 {
        plant.step(0.001, &hover);
    }
    let mut junk = Vec::new();
    // 10 000 messages at once: wrong system id, bad CRC, garbage, unknown ids, valid floods.
    let stranger = MavHeader { system_id: 42, component_id: 1, sequence: 0 };
    for i in 0..10_000u32 {
        let start = junk.len();
        match i % 4 {
            0 => encode_into(&mut junk, stranger, &heartbeat(true, 6)),
            1 => {
                encode_into(&mut junk, autopilot(), &heartbeat(false, 1));
                let last = junk.len() - 1;
                junk[last] ^= 0x5A;
            }
            2 => {
                encode_into(&mut junk, autopilot(), &MavMessage::PARAM_VALUE(PARAM_VALUE_DATA::default()));
                junk[start + 7] = 0xEE; // a message id outside the dialect
                junk[start + 8] = 0xEE;
            }
            _ => junk.extend_from_slice(&[0xFD, 0x03, 0x00, 0x11, 0x22]),
        }
    }
    plant.emulator_link().send(&junk).unwrap();
    let before = plant.backend().stats().messages_total;
    plant.step(0.001, &hover);
    let s = plant.backend().stats();
    assert!(s.messages_last_pump <= 64, "{}", s.messages_last_pump);
    assert!(s.max_messages_per_pump <= 64);
    // Over the next 2 s the flood drains in bounded steps and control carries on.
    for _ in 0..2000 {
        plant.step(0.001, &hover);
        assert!(plant.backend().stats().messages_last_pump <= 64);
    }
    assert!(plant.backend().stats().messages_total > before);
    assert_eq!(plant.backend().offboard().phase(), OffboardPhase::Active);
    assert!(plant.emulator().armed());
    assert!(plant.backend().offboard().stats().foreign_ignored > 0);
}

#[test]
fn offboard_loss_with_hold_hovers_in_place() {
    let mut config = f450_config();
    config.pixhawk.emulator.offboard_loss_action = OffboardLossAction::Hold;
    let mut plant = EmulatedPixhawk::new(&config, 1).unwrap();
    let up = PlantInput::Wrench(Wrench { thrust_n: 1.1 * 9.81, torque_body_nm: Vector3::zeros() });
    for _ in 0..3000 {
        plant.step(0.001, &up);
    }
    for _ in 0..1100 {
        plant.step(0.001, &PlantInput::MotorsOff);
    }
    assert_eq!(plant.emulator().mode(), EmulatorMode::Hold);
    let held = plant.truth().unwrap().position_m;
    for _ in 0..10_000 {
        plant.step(0.001, &PlantInput::MotorsOff);
    }
    let s = plant.truth().unwrap();
    assert!(plant.emulator().armed());
    // The hold point is where offboard was lost, while still climbing at
    // ~1 m/s: the PD (kp 1.5, kv 2.5) overshoots it by a few decimetres and
    // settles within 10 s; 0.5 m and 0.1 m/s allow for that.
    assert!((s.position_m - held).norm() < 0.5, "{:?} vs {held:?}", s.position_m);
    assert!(s.velocity_m_s.norm() < 0.1);
    // The real-autopilot kind belongs to the live runtime only.
    config.plant = PlantKind::Pixhawk;
    let err = lockstep_plant(&config, 1).err().unwrap().to_string();
    assert!(err.starts_with("plant"), "{err}");
}

#[test]
fn the_pixhawk_section_parses_and_validation_names_the_field() {
    let text = r#"
        plant = "px4-emu"
        [pixhawk]
        command_path = "attitude-target"
        connection = "udpin:0.0.0.0:14540"
        [pixhawk.emulator]
        offboard_loss_action = "hold"
    "#;
    let c: VehicleConfig = toml::from_str(text).unwrap();
    c.validate().unwrap();
    assert_eq!(c.plant, PlantKind::Px4Emu);
    assert_eq!(c.pixhawk.command_path, CommandPath::AttitudeTarget);
    assert_eq!(c.pixhawk.emulator.offboard_loss_action, OffboardLossAction::Hold);
    assert_eq!(c.pixhawk.emulator.offboard_loss_timeout_s, 1.0);
    let back: VehicleConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
    assert!(toml::from_str::<VehicleConfig>(
        "[pixhawk]
command_pth = 1"
    )
    .is_err());
    let mut bad = c.clone();
    bad.pixhawk.command_attempts = 0;
    assert!(bad
        .validate()
        .unwrap_err()
        .to_string()
        .starts_with("pixhawk.command_attempts must be at least 1"));
    let mut bad = c.clone();
    bad.pixhawk.connection = "tcpout:127.0.0.1:0".into();
    assert!(bad.validate().unwrap_err().to_string().starts_with("pixhawk.connection"));
    let mut bad = c;
    bad.pixhawk.emulator.offboard_loss_timeout_s = -1.0;
    assert!(bad.validate().unwrap_err().to_string().starts_with("pixhawk.emulator.offboard_loss_timeout_s"));
}

#[test]
fn a_timesync_answer_with_an_extreme_autopilot_clock_saturates_instead_of_panicking() {
    let mut core = OffboardCore::new(&PixhawkConfig::default());
    let now = Time(5_000 * MS);
    for tc1 in [i64::MIN, i64::MIN + 1, i64::MAX] {
        let answer = TIMESYNC_DATA { tc1, ts1: 4_000 * MS, ..Default::default() };
        core.on_message(now, &autopilot(), &MavMessage::TIMESYNC(answer));
    }
    // Equal round trips replace: the last answer (tc1 = i64::MAX) is kept,
    // minus our half-way stamp.
    let (offset, rtt) = core.clock_offset().expect("the answers were taken");
    assert_eq!(rtt, Time(1_000 * MS));
    assert_eq!(offset, Time(i64::MAX - 4_500 * MS));
    let low = TIMESYNC_DATA { tc1: i64::MIN, ts1: 4_999 * MS, ..Default::default() };
    core.on_message(now, &autopilot(), &MavMessage::TIMESYNC(low));
    assert_eq!(core.clock_offset(), Some((Time::MIN, Time(MS))), "saturated at the bottom");
}
