//! Station core: configuration, start-up policy, clocks, packet hygiene.

mod ch5_support;

use ch5_support::{info, wire_state};
use nalgebra::Vector3;
use teleop_ground::controller_config::ControllerConfig;
use teleop_ground::controllers::backstepping::BacksteppingConfig;
use teleop_ground::gcs_config::GcsConfig;
use teleop_ground::predictors::{Ch5GainsKeyword, Ch5GainsSetting, PredictorConfig};
use teleop_ground::reference::ReferenceConfig;
use teleop_ground::station::{GroundConfig, Outgoing, StationCore};
use teleop_ground::ConfigError;
use teleop_model::RigidBodyState;
use teleop_protocol::{CommandMode, PilotRequest, Pong, Setpoint, Time, VehicleMode, SEQ_MAX_STEP};

fn ms(v: i64) -> Time {
    Time::from_millis(v)
}

#[test]
fn toml_section_parses_round_trips_and_refuses_unknown_fields() {
    let text = r#"
        control_rate_hz = 250.0
        forward_delay_nominal_s = 0.5
        backward_delay_nominal_s = 0.5
        [predictor]
        kind = "ch5"
        gains = "auto"
        [controller]
        kind = "backstepping"
        c = [5.0, 2.0, 5.0, 2.0, 5.0, 2.0, 5.0, 2.0, 5.0, 2.0, 5.0, 3.0]
        [reference]
        kind = "helix"
        radius_m = 3.0
    "#;
    let config: GroundConfig = toml::from_str(text).expect("valid section");
    assert_eq!(config.control_rate_hz, 250.0);
    assert!(
        matches!(&config.predictor, PredictorConfig::Ch5(c) if c.gains == Ch5GainsSetting::Keyword(Ch5GainsKeyword::Auto))
    );
    assert!(
        matches!(&config.controller, ControllerConfig::Backstepping(b) if b.c[11] == 3.0 && b.tilt_limit_rad == 1.0)
    );
    assert!(
        matches!(&config.reference, ReferenceConfig::Helix(h) if h.radius_m == 3.0 && h.climb_rate_m_s == 0.5)
    );
    config.validate().expect("valid");
    let again: GroundConfig = toml::from_str(&toml::to_string(&config).expect("serialises")).expect("parses");
    assert_eq!(again, config);
    // A gain table and the other kinds.
    let table: GroundConfig =
        toml::from_str("[predictor]\nkind = \"ch5\"\ngains = { k = [1.0,1,1,1,1,1,1,1,1,1,1,1] }\n")
            .expect("table");
    assert!(
        matches!(&table.predictor, PredictorConfig::Ch5(c) if matches!(&c.gains, Ch5GainsSetting::Table(g) if g.k[5] == 1.0))
    );
    let none: GroundConfig = toml::from_str("[predictor]\nkind = \"none\"\n").expect("none");
    assert_eq!(none.predictor, PredictorConfig::None);
    let replay: GroundConfig =
        toml::from_str("[predictor]\nkind = \"replay\"\nmax_steps = 50\n").expect("replay");
    assert!(matches!(&replay.predictor, PredictorConfig::Replay(r) if r.max_steps == 50));
    for bad in [
        "bogus = 1\n",
        "[predictor]\nkind = \"ch5\"\nbogus = 1\n",
        "[controller]\nkind = \"backstepping\"\ntilt = 1\n",
        "[reference]\nkind = \"hover\"\nposition = [0.0, 0.0, 1.0]\n",
        "[predictor]\nkind = \"kalman\"\n",
    ] {
        assert!(toml::from_str::<GroundConfig>(bad).is_err(), "accepted: {bad}");
    }
}

#[test]
fn validation_errors_name_the_field_path() {
    let mut c = BacksteppingConfig::default();
    c.c[3] = -1.0;
    let config = GroundConfig { controller: ControllerConfig::Backstepping(c), ..GroundConfig::default() };
    let err = config.validate().expect_err("negative gain").to_string();
    assert!(err.starts_with("controller.c[3] must be"), "{err}");
    let config = GroundConfig { control_rate_hz: 0.0, ..GroundConfig::default() };
    assert!(config.validate().expect_err("zero rate").to_string().starts_with("control_rate_hz"));
}

/// A GCS may command the fleet only over signed MAVLink: commands without
/// a key are refused at configuration, with the reason.
#[test]
fn gcs_commands_without_a_signing_key_are_refused() {
    let gcs = GcsConfig {
        connection: "udpout:127.0.0.1:14550".into(),
        accept_commands: true,
        ..Default::default()
    };
    let config = GroundConfig { gcs: gcs.clone(), ..GroundConfig::default() };
    let err = config.validate().expect_err("unsigned commands").to_string();
    assert!(err.starts_with("gcs.accept_commands") && err.contains("signing_key_path"), "{err}");
    let signed = GcsConfig { signing_key_path: "fleet.key".into(), ..gcs.clone() };
    assert!(GroundConfig { gcs: signed, ..GroundConfig::default() }.validate().is_ok());
    let shown_only = GcsConfig { accept_commands: false, ..gcs };
    assert!(GroundConfig { gcs: shown_only, ..GroundConfig::default() }.validate().is_ok());
}

#[test]
fn uncertified_gains_are_refused_and_auto_gains_accepted() {
    let long = GroundConfig {
        forward_delay_nominal_s: 1.0,
        backward_delay_nominal_s: 1.0,
        ..GroundConfig::default()
    };
    let err = StationCore::new(&long, Time::ZERO).err().expect("table 5.1 at 1+1 s breaks k tau < pi/2");
    assert!(matches!(err, ConfigError::Uncertified(_)), "{err}");
    assert!(err.to_string().contains("predictor.gains.k[0]"), "{err}");
    let mut auto = long.clone();
    auto.predictor = PredictorConfig::Ch5(teleop_ground::predictors::Ch5PredictorConfig {
        gains: Ch5GainsSetting::Keyword(Ch5GainsKeyword::Auto),
        ..Default::default()
    });
    let mut station = StationCore::new(&auto, Time::ZERO).expect("auto gains certify");
    station.attach(Time::ZERO, &info(3));
    let cert = station.certificate(3).expect("ch5 has a certificate");
    assert!(cert.ok() && !cert.prop52_ok());
}

#[test]
fn start_up_waits_for_a_measurement_and_a_clock_estimate() {
    let offset = Time::from_secs_f64(3.2);
    // The clock half of the start-up policy; the playout half (which would
    // wait for 20 samples) is the next test's.
    let config = GroundConfig {
        playout: teleop_ground::PlayoutConfig { adaptive: false, ..Default::default() },
        ..GroundConfig::default()
    };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid config");
    station.attach(Time::ZERO, &info(1));
    // t = 0: a ping, no command (nothing measured yet).
    let out = station.tick(ms(0));
    let ping = match out.as_slice() {
        [(1, Outgoing::Ping(p))] => *p,
        other => panic!("expected one ping, got {other:?}"),
    };
    assert_eq!(station.next_tick_time(), ms(2), "500 Hz");
    // A measurement, but no clock estimate yet: still no command.
    station.on_state(ms(3), 1, &wire_state(1, ms(3) - ms(100) + offset, &RigidBodyState::default()));
    assert!(station.tick(ms(4)).is_empty());
    // The pong: the vehicle received the ping at 50 ms ground and answered at once.
    let pong = Pong {
        seq: ping.seq,
        sent_ground: ping.sent_ground,
        received_vehicle: ms(50) + offset,
        sent_vehicle: ms(50) + offset,
    };
    station.on_pong(ms(100), 1, &pong);
    let out = station.tick(ms(100));
    // Not synced yet (1 of 3 pongs): the ping burst goes on beside the command.
    let cmd = match out.as_slice() {
        [(1, Outgoing::Ping(p)), (1, Outgoing::Command(c))] if p.seq == 2 => *c,
        other => panic!("expected a ping and a command, got {other:?}"),
    };
    assert_eq!(cmd.seq, 1);
    assert_eq!(cmd.issue_time_ground, ms(100));
    assert_eq!(cmd.mode, CommandMode::Fly);
    // apply_at = vehicle_from_ground(now) + tau_f; the symmetric exchange
    // gives the offset exactly (integer nanoseconds: allow 1 ns).
    assert!(
        (cmd.apply_at_vehicle - (ms(200) + offset)).abs() <= Time::from_nanos(1),
        "{:?}",
        cmd.apply_at_vehicle
    );
    let record = station.last_record(1).expect("a command was sent");
    assert_eq!(record.apply_at_ground, ms(200));
    assert!((record.measurement_sample_time_ground - ms(-97)).abs() <= Time::from_nanos(1));
    let stats = station.vehicle_stats(1).expect("attached");
    assert_eq!((stats.commands_sent, stats.pings_sent, stats.pongs_received), (1, 2, 1));
    assert_eq!(stats.ticks_without_command, 2);
}

#[test]
fn reordered_and_duplicate_states_are_counted_apart_and_the_newest_wins() {
    let config = GroundConfig { wait_for_clock_estimate: false, ..GroundConfig::default() };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    let at = |x: f64| RigidBodyState { position_m: Vector3::new(x, 0.0, 1.0), ..Default::default() };
    station.on_state(ms(10), 1, &wire_state(5, ms(5), &at(5.0)));
    station.on_state(ms(11), 1, &wire_state(3, ms(3), &at(3.0)));
    station.on_state(ms(12), 1, &wire_state(5, ms(5), &at(5.0)));
    station.tick(ms(12));
    let stats = station.vehicle_stats(1).expect("attached");
    assert_eq!(stats.states_received, 3);
    // Sequence 3 arrived behind 5: reordered (not lost); 5 again: a duplicate.
    assert_eq!((stats.states_reordered, stats.states_duplicate), (1, 1));
    assert_eq!(station.last_record(1).expect("commanded").measurement.seq, 5);
}

#[test]
fn setpoint_overrides_the_reference_and_vehicles_run_independently() {
    let config = GroundConfig { wait_for_clock_estimate: false, ..GroundConfig::default() };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(2));
    station.attach_with_reference(Time::ZERO, &info(1), ReferenceConfig::Helix(Default::default()));
    for id in [1, 2] {
        station.on_state(ms(1), id, &wire_state(1, ms(0), &RigidBodyState::default()));
    }
    let ids: Vec<u32> = station
        .tick(ms(2))
        .iter()
        .filter_map(|(id, o)| matches!(o, Outgoing::Command(_)).then_some(*id))
        .collect();
    assert_eq!(ids, vec![1, 2], "one command each, in id order");
    // Helix at apply time 0.102 s: x = 2 cos(pi 0.102 / 10).
    let x = station.last_record(1).expect("commanded").reference.position_m.x;
    assert!((x - 2.0 * (std::f64::consts::PI * 0.102 / 10.0).cos()).abs() < 1e-12);
    let setpoint =
        |seq, position_m, yaw_rad| Setpoint { seq, position_m, yaw_rad, request: PilotRequest::None };
    station.set_setpoint(Time::ZERO, 1, &setpoint(1, [4.0, 5.0, 6.0], 0.3)).unwrap();
    station.set_setpoint(Time::ZERO, 1, &setpoint(1, [9.0, 9.0, 9.0], 0.0)).unwrap(); // not newer: ignored
                                                                                      // Outside the vehicle's geofence (default: 1000 m radius, 500 m ceiling): refused, counted.
    let far = station.set_setpoint(Time::ZERO, 1, &setpoint(2, [1e6, 0.0, 1.0], 0.0)).unwrap_err();
    assert!(far.to_string().contains("outside vehicle 1's geofence"), "{far}");
    assert!(
        station.set_setpoint(Time::ZERO, 1, &setpoint(3, [0.0, 0.0, 600.0], 0.0)).is_err(),
        "above the ceiling"
    );
    assert_eq!(station.vehicle_stats(1).unwrap().setpoints_refused, 2);
    station.tick(ms(4));
    let r = station.last_record(1).expect("commanded").reference;
    assert_eq!(r.position_m, Vector3::new(4.0, 5.0, 6.0));
    assert_eq!(r.yaw_rad, 0.3);
    assert_eq!(r.velocity_m_s, Vector3::zeros());
    // Vehicle 2 still follows the default hover at [0, 0, 1].
    assert_eq!(station.last_record(2).expect("commanded").reference.position_m, Vector3::new(0.0, 0.0, 1.0));
    station.detach(2);
    assert_eq!(station.vehicle_ids(), vec![1]);
}

#[test]
fn unusable_vehicle_info_is_refused() {
    let mut station = StationCore::new(&GroundConfig::default(), Time::ZERO).expect("valid");
    let mut bad = info(7);
    bad.nominal.mass_kg = 0.0;
    station.attach(Time::ZERO, &bad);
    assert!(station.vehicle_ids().is_empty());
    assert_eq!(station.rejected_infos(), 1);
    assert_eq!(station.next_tick_time(), Time::MAX);
}

#[test]
fn past_max_vehicles_a_new_vehicle_is_refused_and_counted_and_the_attached_keep_flying() {
    let config = GroundConfig { max_vehicles: 2, ..GroundConfig::default() };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    for id in [1, 2, 3, 4] {
        station.attach(Time::ZERO, &info(id));
    }
    assert_eq!(station.vehicle_ids(), vec![1, 2]);
    assert_eq!(station.attaches_refused(), 2);
    // An attached vehicle's info again changes nothing and is not refused.
    station.attach(Time::ZERO, &info(2));
    assert_eq!(station.attaches_refused(), 2);
    // Once one detaches, a new one fits.
    station.detach(1);
    station.attach(Time::ZERO, &info(3));
    assert_eq!(station.vehicle_ids(), vec![2, 3]);
    assert_eq!(station.attaches_refused(), 2);
    let zero = GroundConfig { max_vehicles: 0, ..GroundConfig::default() };
    assert!(zero.validate().unwrap_err().to_string().contains("max_vehicles"));
}

#[test]
fn no_command_flies_before_the_playout_delay_has_its_samples() {
    // Default policy: a measurement and pongs every 20 ms (50 ms each way,
    // the vehicle's clock equal to the ground's). Commands start once 20
    // pings have come back, stamped with the delay they measured (50 ms),
    // not the nominal 100 ms.
    let mut station = StationCore::new(&GroundConfig::default(), Time::ZERO).expect("default config");
    station.attach(Time::ZERO, &info(1));
    station.on_state(ms(1), 1, &wire_state(1, ms(0), &RigidBodyState::default()));
    let mut in_flight: Vec<(Time, Pong)> = Vec::new();
    let mut first_command = None;
    for now_ms in 0..1000 {
        let now = ms(now_ms);
        for (_, pong) in in_flight.iter().filter(|(at, _)| *at == now) {
            station.on_pong(now, 1, pong);
        }
        for (_, out) in station.tick(now) {
            match out {
                Outgoing::Ping(ping) => in_flight.push((
                    now + ms(100),
                    Pong {
                        seq: ping.seq,
                        sent_ground: now,
                        received_vehicle: now + ms(50),
                        sent_vehicle: now + ms(50),
                    },
                )),
                Outgoing::Command(cmd) if first_command.is_none() => first_command = Some((now_ms, cmd)),
                Outgoing::Command(_) => {}
            }
        }
    }
    let (at_ms, cmd) = first_command.expect("commands once the playout delay is measured");
    // The 20th pong (ping sent at 380 ms) is back at 480 ms.
    assert_eq!(at_ms, 480, "first command at {at_ms} ms");
    // 50 ms each way, measured exactly: the playout delay is 50 ms plus two
    // 2 ms control periods for the repeats (no spread), on the vehicle's
    // 1 ms grid (samples at whole ms).
    assert_eq!(cmd.apply_at_vehicle, ms(534));
    assert!(station.vehicle_stats(1).expect("attached").ticks_without_command > 200);
}

#[test]
fn pings_come_in_a_burst_until_the_clock_is_synced_then_five_a_second() {
    let config = GroundConfig::default();
    let (burst, slow) = (ms(20), ms(200));
    assert_eq!(Time::from_secs_f64(config.sync_ping_interval_s), burst);
    assert_eq!(Time::from_secs_f64(config.ping_interval_s), slow);
    let mut station = StationCore::new(&config, Time::ZERO).expect("default config");
    station.attach(Time::ZERO, &info(1));
    // The vehicle's clock equals the ground's; each ping is answered at
    // once and its pong arrives 100 ms after it left.
    let mut in_flight = Vec::new();
    let mut ping_times = Vec::new();
    for now_ms in 0..3000 {
        let now = ms(now_ms);
        in_flight.retain(|&(arrives, pong): &(Time, Pong)| {
            if arrives > now {
                return true;
            }
            station.on_pong(now, 1, &pong);
            false
        });
        for (_, out) in station.tick(now) {
            if let Outgoing::Ping(ping) = out {
                ping_times.push(now_ms);
                let at_vehicle = now + ms(50);
                let pong = Pong {
                    seq: ping.seq,
                    sent_ground: ping.sent_ground,
                    received_vehicle: at_vehicle,
                    sent_vehicle: at_vehicle,
                };
                in_flight.push((now + ms(100), pong));
            }
        }
    }
    // Every 20 ms until the clock is synced (3 pongs) and the playout delay
    // has its 20 samples (the 20th pong: sent at 380 ms, back at 480 ms),
    // so the last burst ping leaves at 480 ms; then every 200 ms.
    let expected: Vec<i64> = (0..=480).step_by(20).chain((680..3000).step_by(200)).collect();
    assert_eq!(ping_times, expected);
    assert!(station.clock(1).expect("attached").is_synced());
}

/// The state a vehicle would send at `sample` (its clock = the ground's),
/// reporting that command `arrived_seq` arrived at `arrived` and that
/// `acting_seq` acts.
fn feedback_state(
    seq: u64,
    sample: Time,
    acting_seq: u64,
    arrived_seq: u64,
    arrived: Time,
) -> teleop_protocol::State {
    let mut s = wire_state(
        seq,
        sample,
        &RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() },
    );
    s.mode = teleop_protocol::VehicleMode::Remote;
    s.acting_cmd_seq = acting_seq;
    s.arrival_cmd_seq = arrived_seq;
    s.arrival_vehicle = arrived;
    s
}

/// A clock estimate of zero offset from one symmetric exchange (the first
/// ping, sent by a tick at `at`: a pong must answer a ping sent).
fn sync_clock(station: &mut StationCore, at: Time) {
    station.tick(at);
    sync_clock_answering(station, at);
}

/// The answer to ping 1 sent at `at`, symmetric, zero offset.
fn sync_clock_answering(station: &mut StationCore, at: Time) {
    let pong = Pong { seq: 1, sent_ground: at, received_vehicle: at + ms(1), sent_vehicle: at + ms(1) };
    station.on_pong(at + ms(2), 1, &pong);
}

#[test]
fn the_playout_delay_follows_the_measured_forward_delays_and_apply_times_never_go_back() {
    // Nominal 100 ms each way, replay predictor (no certificate cap); the
    // link really takes 180-199 ms forward.
    let config = GroundConfig {
        wait_for_clock_estimate: false,
        control_rate_hz: 100.0,
        predictor: PredictorConfig::Replay(Default::default()),
        playout: teleop_ground::PlayoutConfig {
            margin_s: 0.005,
            spread_margin: 0.0,
            repeat_margin_periods: 0.0,
            ..Default::default()
        },
        ..GroundConfig::default()
    };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    sync_clock(&mut station, Time::ZERO);
    let mut last_apply = None;
    let mut issued = std::collections::BTreeMap::new();
    let mut state_seq = 0;
    for step in 0..400i64 {
        let now = ms(10 * step);
        // Each command arrives 180 + (seq % 20) ms after issue (so some
        // overtake others); the latest arrival so far is reported.
        let arrived = issued
            .iter()
            .map(|(seq, t): (&u64, &Time)| (*seq, *t + ms(180 + (*seq as i64 % 20))))
            .filter(|(_, at)| *at <= now)
            .max_by_key(|(_, at)| *at);
        state_seq += 1;
        let (arrived_seq, arrived_at) = arrived.unwrap_or((0, Time::ZERO));
        station.on_state(
            now,
            1,
            &feedback_state(state_seq, now - ms(100), arrived_seq, arrived_seq, arrived_at),
        );
        for (_, out) in station.tick(now) {
            if let Outgoing::Command(cmd) = out {
                if let Some(last) = last_apply {
                    assert!(cmd.apply_at_vehicle > last, "apply times went backwards at {now:?}");
                }
                last_apply = Some(cmd.apply_at_vehicle);
                issued.insert(cmd.seq, now);
            }
        }
    }
    let playout = station.playout(1).expect("attached");
    assert_eq!(playout.start, ms(100));
    // p99.5 of 180..=199 ms is 199 ms, plus the 5 ms margin (clock
    // estimate exact here): the delay ends there, 1 ms tolerance for the
    // estimate's rounding.
    assert!((playout.current - ms(204)).abs() <= ms(1), "{:?}", playout.current);
    assert!(!playout.capped);
    let (forward, _) = station.delay_histograms(1).expect("attached");
    assert!(forward.count() > 300, "{} forward delays measured", forward.count());
    let stats = station.vehicle_stats(1).expect("attached");
    assert_eq!(stats.forward_delay_samples, forward.count());
}

#[test]
fn fixed_ch5_gains_cap_the_playout_delay_at_their_certified_bound_and_say_so() {
    // Table 5.1 (k = 4): k tau < pi/2 allows tau < 0.393 s; with 0.1 s back,
    // the cap is 0.95 pi/8 - 0.1 = 0.273 s forward. The link takes 0.4 s.
    let config =
        GroundConfig { wait_for_clock_estimate: false, control_rate_hz: 100.0, ..GroundConfig::default() };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    sync_clock(&mut station, Time::ZERO);
    let mut issued = Vec::new();
    for step in 0..600i64 {
        let now = ms(10 * step);
        let arrived = issued.iter().rev().find(|(_, t): &&(u64, Time)| *t + ms(400) <= now).copied();
        let (seq, at) = arrived.map_or((0, Time::ZERO), |(s, t)| (s, t + ms(400)));
        station.on_state(now, 1, &feedback_state(step as u64 + 1, now - ms(100), seq, seq, at));
        for (_, out) in station.tick(now) {
            if let Outgoing::Command(cmd) = out {
                issued.push((cmd.seq, now));
            }
        }
    }
    let playout = station.playout(1).expect("attached");
    let cap = 0.95 * std::f64::consts::PI / 8.0 - 0.1;
    assert!((playout.current.as_secs_f64() - cap).abs() < 1e-6, "{:?}", playout.current);
    assert!(playout.capped);
    assert_eq!(station.vehicle_stats(1).expect("attached").playout_cap_events, 1);
    let certificate = station.certificate(1).expect("ch5 has one");
    assert!(certificate.ok(), "the capped delay stays certified: {certificate:?}");
}

#[test]
fn apply_times_land_on_the_vehicles_step_grid_and_commands_repeat_the_earlier_ones() {
    // The vehicle steps every 1 ms from 0.3 ms (its samples say so): every
    // apply time is 0.3 ms past a whole millisecond, so the command acts
    // exactly when the ground plans it to.
    let config =
        GroundConfig { wait_for_clock_estimate: false, control_rate_hz: 300.0, ..GroundConfig::default() };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    let phase = Time::from_micros(300);
    let at = RigidBodyState { position_m: Vector3::new(0.0, 0.0, 1.0), ..Default::default() };
    let mut sent = Vec::new();
    for step in 0..40i64 {
        let now = Time::from_micros(3_333 * step);
        station.on_state(now, 1, &wire_state(step as u64 + 1, phase + ms(step), &at));
        for (_, out) in station.tick(now) {
            if let Outgoing::Command(cmd) = out {
                sent.push(cmd);
            }
        }
    }
    assert!(sent.len() > 30);
    for cmd in &sent {
        assert_eq!(
            cmd.apply_at_vehicle.as_nanos().rem_euclid(1_000_000),
            300_000,
            "{:?}",
            cmd.apply_at_vehicle
        );
    }
    // Each command repeats up to four before it, newest first, exactly.
    for (i, cmd) in sent.iter().enumerate() {
        for (k, earlier) in cmd.earlier.iter().enumerate() {
            match i.checked_sub(k + 1).map(|j| &sent[j]) {
                Some(prev) => {
                    assert_eq!(earlier.seq, prev.seq);
                    assert_eq!(earlier.apply_at_vehicle, prev.apply_at_vehicle);
                    assert_eq!(
                        (earlier.thrust_n, earlier.torque_body_nm),
                        (prev.thrust_n, prev.torque_body_nm)
                    );
                }
                None => assert_eq!(earlier.seq, 0, "no command that early"),
            }
        }
    }
}

/// The station arms only when asked, repeats the Arm until the vehicle's
/// state shows it armed, and stamps its identity on every command.
#[test]
fn arm_requests_repeat_until_the_vehicle_reports_armed_and_carry_the_identity() {
    let config = GroundConfig { wait_for_clock_estimate: false, identity: 77, ..Default::default() };
    let mut station = StationCore::new(&config, Time::ZERO).unwrap();
    station.attach(Time::ZERO, &info(1));
    let mut disarmed = wire_state(1, ms(0), &RigidBodyState::default());
    disarmed.mode = VehicleMode::Disarmed;
    station.on_state(ms(1), 1, &disarmed);
    let modes = |out: Vec<(u32, Outgoing)>| -> Vec<(CommandMode, u64)> {
        out.into_iter()
            .filter_map(|(_, o)| match o {
                Outgoing::Command(c) => Some((c.mode, c.ground_id)),
                Outgoing::Ping(_) => None,
            })
            .collect()
    };
    // Not asked: no Arm, only Fly commands (refused by a disarmed vehicle).
    assert_eq!(modes(station.tick(ms(2))), vec![(CommandMode::Fly, 77)]);
    station.request_arm(1);
    assert_eq!(modes(station.tick(ms(4))), vec![(CommandMode::Arm, 77), (CommandMode::Fly, 77)]);
    // Not yet repeated within 100 ms; repeated after, while still disarmed.
    assert_eq!(modes(station.tick(ms(50))), vec![(CommandMode::Fly, 77)]);
    assert_eq!(modes(station.tick(ms(110))), vec![(CommandMode::Arm, 77), (CommandMode::Fly, 77)]);
    // The state shows it armed: no more Arms.
    let mut idle = wire_state(2, ms(100), &RigidBodyState::default());
    idle.mode = VehicleMode::Idle;
    station.on_state(ms(120), 1, &idle);
    assert_eq!(modes(station.tick(ms(300))), vec![(CommandMode::Fly, 77)]);
    assert_eq!(station.vehicle_stats(1).unwrap().requests_sent, 2);
    // A pilot's disarm request: a Disarm and no Fly until the state shows it.
    let request =
        Setpoint { seq: 1, position_m: [0.0, 0.0, 1.0], yaw_rad: 0.0, request: PilotRequest::Disarm };
    station.set_setpoint(Time::ZERO, 1, &request).unwrap();
    assert_eq!(modes(station.tick(ms(500))), vec![(CommandMode::Disarm, 77)]);
}

/// A land request: hover straight down to the ground plane, no Disarm
/// while in the air (the failure: motors off at height), a Disarm once the
/// state shows touchdown; a new setpoint before then calls the landing off.
#[test]
fn a_land_request_descends_and_disarms_only_at_touchdown() {
    let config = GroundConfig { wait_for_clock_estimate: false, identity: 77, ..Default::default() };
    let mut station = StationCore::new(&config, Time::ZERO).unwrap();
    station.attach(Time::ZERO, &info(1));
    let at = |seq, z: f64| {
        let mut s = wire_state(seq, ms(seq as i64), &RigidBodyState::default());
        s.position_m = [1.0, 2.0, z];
        s.mode = VehicleMode::Remote;
        s
    };
    let disarms = |out: Vec<(u32, Outgoing)>| {
        out.iter().filter(|(_, o)| matches!(o, Outgoing::Command(c) if c.mode == CommandMode::Disarm)).count()
    };
    station.on_state(ms(1), 1, &at(1, 1.5));
    let land = Setpoint { seq: 1, position_m: [1.0, 2.0, 1.5], yaw_rad: 0.3, request: PilotRequest::Land };
    station.set_setpoint(ms(2000), 1, &land).unwrap();
    assert!(station.landing(1));
    // A descent from rest to rest, starting when the request came (2 s):
    // 1.5 m at LAND_MEAN_DESCENT_RATE_M_S takes 3 s. Never a step to the
    // ground (the failure: it tilts through the transient and touches
    // down sideways).
    let reference = station.reference(1).expect("a reference").clone();
    let duration_s = 1.5 / teleop_ground::station::LAND_MEAN_DESCENT_RATE_M_S;
    for (t_s, z_m) in
        [(0.0, 1.5), (2.0, 1.5), (2.0 + duration_s / 2.0, 0.75), (2.0 + duration_s, 0.0), (60.0, 0.0)]
    {
        let r = reference.sample(t_s);
        // 1e-12: the minimum-jerk blend is exact at its ends and midpoint.
        assert!((r.position_m - Vector3::new(1.0, 2.0, z_m)).norm() < 1e-12, "{t_s}: {r:?}");
        assert!((r.yaw_rad - 0.3).abs() < 1e-12, "heading kept: {r:?}");
    }
    // Its speed stays under twice the mean rate (minimum jerk peaks at
    // 1.875 times it), and it arrives at rest.
    let peak_m_s =
        (0..=300).map(|i| reference.sample(2.0 + i as f64 * 0.01).velocity_m_s.norm()).fold(0.0, f64::max);
    assert!(peak_m_s < 2.0 * teleop_ground::station::LAND_MEAN_DESCENT_RATE_M_S, "{peak_m_s}");
    assert!(reference.sample(2.0 + duration_s).velocity_m_s.norm() < 1e-12);
    // Descending: 0.5 m, then 6 cm up: no Disarm.
    station.on_state(ms(10), 1, &at(2, 0.5));
    station.on_state(ms(20), 1, &at(3, 0.06));
    assert_eq!(disarms(station.tick(ms(30))), 0);
    // Touchdown (within LAND_DISARM_HEIGHT_M): the Disarm goes.
    station.on_state(ms(40), 1, &at(4, 0.04));
    assert_eq!(disarms(station.tick(ms(50))), 1);
    assert!(!station.landing(1));
    // A setpoint during a descent calls it off: no Disarm at the ground.
    let mut station = StationCore::new(&config, Time::ZERO).unwrap();
    station.attach(Time::ZERO, &info(1));
    station.set_setpoint(Time::ZERO, 1, &land).unwrap();
    let hover = Setpoint { seq: 2, position_m: [0.0, 0.0, 1.0], yaw_rad: 0.0, request: PilotRequest::None };
    station.set_setpoint(Time::ZERO, 1, &hover).unwrap();
    station.on_state(ms(40), 1, &at(4, 0.04));
    assert_eq!(disarms(station.tick(ms(50))), 0);
    assert!(!station.landing(1));
}

/// The three stamps that break unchecked arithmetic: both ends and zero.
const EXTREME_STAMPS: [Time; 3] = [Time::MIN, Time::ZERO, Time::MAX];

/// A station with a fixed playout delay: commands fly once a state and one
/// pong arrived.
fn fixed_playout_station(predictor: PredictorConfig) -> StationCore {
    let config = GroundConfig {
        playout: teleop_ground::PlayoutConfig { adaptive: false, ..Default::default() },
        predictor,
        ..GroundConfig::default()
    };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid config");
    station.attach(Time::ZERO, &info(1));
    station
}

fn sent_command(out: &[(u32, Outgoing)]) -> Option<teleop_protocol::Command> {
    out.iter().find_map(|(_, o)| match o {
        Outgoing::Command(c) => Some(*c),
        Outgoing::Ping(_) => None,
    })
}

#[test]
fn pongs_with_extreme_stamps_are_refused_unless_their_round_trip_is_exact_and_short() {
    for t1 in EXTREME_STAMPS {
        for t2 in EXTREME_STAMPS {
            for t3 in EXTREME_STAMPS {
                let mut station = fixed_playout_station(PredictorConfig::default());
                station.tick(ms(0)); // ping 1, sent at 0
                let pong = Pong { seq: 1, sent_ground: t1, received_vehicle: t2, sent_vehicle: t3 };
                station.on_pong(ms(10), 1, &pong);
                // Sent at 0 and held for no time: the only exact short round
                // trips (the vehicle's clock may be anywhere, even at an end).
                let usable = t1 == Time::ZERO && t2 == t3;
                let stats = station.vehicle_stats(1).expect("attached");
                assert_eq!(stats.pongs_received, 1);
                assert_eq!(stats.pongs_rejected, u64::from(!usable), "{pong:?}");
                // What follows runs on whatever mapping came out of it.
                station.on_state(ms(11), 1, &wire_state(1, t2, &RigidBodyState::default()));
                for t in 12..20 {
                    station.tick(ms(t));
                }
                assert_eq!(station.vehicle_stats(1).expect("attached").states_received, 1);
            }
        }
    }
}

#[test]
fn a_pong_with_an_absurd_sequence_is_refused_and_the_next_one_used() {
    let mut station = fixed_playout_station(PredictorConfig::default());
    station.tick(ms(0)); // ping 1
    let pong = |seq: u64, at: Time| Pong { seq, sent_ground: at, received_vehicle: at, sent_vehicle: at };
    station.on_pong(ms(4), 1, &pong(1, ms(0)));
    // Pings go every 20 ms until synced: ping 2 at 20 ms.
    station.tick(ms(20));
    station.on_pong(ms(22), 1, &pong(u64::MAX, ms(20)));
    station.on_pong(ms(22), 1, &pong(3, ms(20)));
    station.on_pong(ms(24), 1, &pong(2, ms(20)));
    let stats = station.vehicle_stats(1).expect("attached");
    assert_eq!((stats.pongs_received, stats.pongs_rejected), (4, 2), "u64::MAX and a ping never sent");
    assert_eq!(station.clock(1).expect("attached").accepted(), 2);
}

#[test]
fn states_with_extreme_stamps_neither_panic_nor_freeze_the_measurements() {
    for predictor in
        [PredictorConfig::default(), PredictorConfig::Replay(Default::default()), PredictorConfig::None]
    {
        let mut station = fixed_playout_station(predictor.clone());
        station.tick(ms(0)); // ping 1
        sync_clock_answering(&mut station, ms(0));
        station.on_state(ms(3), 1, &wire_state(1, ms(2), &RigidBodyState::default()));
        let first = sent_command(&station.tick(ms(4))).expect("synced and measured: a command");
        let mut seq = 1;
        let mut now = ms(4);
        let mut sampled_after_receipt = 0;
        for sample in EXTREME_STAMPS {
            for arrival in EXTREME_STAMPS {
                for acting_since in EXTREME_STAMPS {
                    seq += 1;
                    now += ms(2);
                    let mut state = feedback_state(seq, sample, first.seq, first.seq, arrival);
                    state.acting_since_vehicle = acting_since;
                    station.on_state(now, 1, &state);
                    station.tick(now);
                    sampled_after_receipt += u64::from(sample == Time::MAX);
                }
            }
        }
        // An absurd sequence: refused, the window does not move.
        now += ms(2);
        station.on_state(now, 1, &wire_state(u64::MAX, now - ms(1), &RigidBodyState::default()));
        station.on_state(
            now,
            1,
            &wire_state(seq + 1 + SEQ_MAX_STEP, now - ms(1), &RigidBodyState::default()),
        );
        // The stream goes on: the next state is the newest, and what is flown on.
        seq += 1;
        let at = |x: f64| RigidBodyState { position_m: Vector3::new(x, 0.0, 1.0), ..Default::default() };
        station.on_state(now + ms(1), 1, &wire_state(seq, now, &at(0.5)));
        let mut last = None;
        for t in 1..=4 {
            if let Some(c) = sent_command(&station.tick(now + ms(2 * t))) {
                last = Some(c);
            }
        }
        assert!(last.is_some(), "{predictor:?}: commands still fly");
        let record = station.last_record(1).expect("commanded");
        assert_eq!(record.measurement.seq, seq, "{predictor:?}");
        assert_eq!(record.measurement.position_m[0], 0.5, "{predictor:?}");
        let stats = station.vehicle_stats(1).expect("attached");
        assert_eq!(stats.states_received, 1 + 27 + 2 + 1, "{predictor:?}");
        assert_eq!(sampled_after_receipt, 9);
        assert_eq!(stats.states_rejected, sampled_after_receipt + 2, "{predictor:?}");
        assert_eq!((stats.states_reordered, stats.states_duplicate), (0, 0), "{predictor:?}");
    }
}

#[test]
fn held_states_reach_the_predictor_at_a_constant_age_reordered_ones_included() {
    use teleop_ground::measurement_hold::MeasurementHoldConfig;
    // The hold starts at the nominal backward delay, 100 ms (no clock
    // estimate yet, so no delay is measured and it stays there).
    let config = GroundConfig {
        wait_for_clock_estimate: false,
        predictor: PredictorConfig::Replay(Default::default()),
        measurement_hold: MeasurementHoldConfig { enabled: true, ..Default::default() },
        ..GroundConfig::default()
    };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    let at = |x: f64| RigidBodyState { position_m: Vector3::new(x, 0.0, 1.0), ..Default::default() };
    // The first state reaches the predictor at once.
    station.on_state(ms(10), 1, &wire_state(1, ms(0), &at(0.0)));
    station.tick(ms(10));
    assert_eq!(station.last_record(1).expect("commanded").measurement.seq, 1);
    // 3 arrives before 2 (reordered by jitter); neither is 100 ms old yet.
    station.on_state(ms(20), 1, &wire_state(3, ms(3), &at(3.0)));
    station.on_state(ms(21), 1, &wire_state(2, ms(2), &at(2.0)));
    station.tick(ms(100));
    assert_eq!(station.last_record(1).expect("commanded").measurement.seq, 1);
    // Sample 2 is due at 102 ms, 3 at 103: both go, in order, and the
    // prediction starts from the newest.
    station.tick(ms(103));
    let record = station.last_record(1).expect("commanded");
    assert_eq!((record.measurement.seq, record.measurement_sample_time_ground), (3, ms(3)));
    // The reordered one was used: nothing counted.
    assert_eq!(station.vehicle_stats(1).expect("attached").states_reordered, 0);
    // A state sampled before one the predictor already has came after its
    // hold: not used, and counted as reordered.
    station.on_state(ms(110), 1, &wire_state(4, ms(1), &at(1.0)));
    station.tick(ms(120));
    let stats = station.vehicle_stats(1).expect("attached");
    assert_eq!(stats.states_reordered, 1);
    assert_eq!(station.last_record(1).expect("commanded").measurement.seq, 3);
    // The newest by sequence is still what a GCS is shown.
    assert_eq!(station.latest_state(1).expect("measured").0.seq, 4);
}

#[test]
fn without_the_hold_a_reordered_state_is_counted_and_not_used() {
    let config = GroundConfig {
        wait_for_clock_estimate: false,
        predictor: PredictorConfig::Replay(Default::default()),
        ..GroundConfig::default()
    };
    let mut station = StationCore::new(&config, Time::ZERO).expect("valid");
    station.attach(Time::ZERO, &info(1));
    let at = |x: f64| RigidBodyState { position_m: Vector3::new(x, 0.0, 1.0), ..Default::default() };
    station.on_state(ms(20), 1, &wire_state(3, ms(3), &at(3.0)));
    station.on_state(ms(21), 1, &wire_state(2, ms(2), &at(2.0)));
    station.tick(ms(22));
    assert_eq!(station.last_record(1).expect("commanded").measurement.seq, 3);
    assert_eq!(station.vehicle_stats(1).expect("attached").states_reordered, 1);
}

#[test]
fn the_measurement_hold_is_refused_with_the_chapter_5_predictor() {
    use teleop_ground::measurement_hold::MeasurementHoldConfig;
    let config = GroundConfig {
        measurement_hold: MeasurementHoldConfig { enabled: true, ..Default::default() },
        ..GroundConfig::default()
    };
    assert!(matches!(config.predictor, PredictorConfig::Ch5(_)), "the default predictor is chapter 5's");
    let err = StationCore::new(&config, Time::ZERO).err().expect("refused").to_string();
    assert!(err.contains("measurement_hold.enabled") && err.contains("replay"), "{err}");
    let bad = GroundConfig {
        predictor: PredictorConfig::Replay(Default::default()),
        measurement_hold: MeasurementHoldConfig { enabled: true, quantile: 0.0, ..Default::default() },
        ..GroundConfig::default()
    };
    let err = StationCore::new(&bad, Time::ZERO).err().expect("refused").to_string();
    assert!(err.contains("measurement_hold.quantile"), "{err}");
}
