//! Sample messages shared by the protocol tests and benches.
#![allow(dead_code)]

use teleop_protocol::*;

pub fn nominal() -> NominalParams {
    NominalParams {
        mass_kg: 0.468,
        inertia_diag_kg_m2: [4.1e-3, 4.1e-3, 8.8e-3],
        arm_m: 0.225,
        thrust_coeff_n_s2: 2.98e-6,
        drag_coeff_nm_s2: 1.14e-7,
        motor_speed_min_rad_s: 0.0,
        motor_speed_max_rad_s: 1200.0,
    }
}

pub fn state() -> State {
    State {
        seq: 4242,
        sample_time_vehicle: Time::from_millis(12_345),
        position_m: [1.0, -2.5, 3.25],
        velocity_m_s: [0.5, 0.0, -0.125],
        world_from_body_wxyz: [0.5, 0.5, -0.5, 0.5],
        omega_body_rad_s: [0.1, -0.2, 0.3],
        motor_speeds_rad_s: [600.0, 610.0, 620.0, 630.0],
        mode: VehicleMode::Remote,
        acting_cmd_seq: 4200,
        acting_since_vehicle: Time::from_millis(12_300),
        arrival_cmd_seq: 4203,
        arrival_vehicle: Time::from_millis(12_340),
        lease_ground_id: 0x1122_3344_5566_7788,
    }
}

pub fn command() -> Command {
    Command {
        seq: 77,
        issue_time_ground: Time::from_millis(10_000),
        ground_id: 0x1122_3344_5566_7788,
        apply_at_vehicle: Time::from_millis(10_100),
        thrust_n: 4.59,
        torque_body_nm: [0.01, -0.02, 0.003],
        mode: CommandMode::Fly,
        earlier: Default::default(),
    }
}

/// One message of every kind, in `MessageKind::ALL` order.
pub fn every_kind() -> Vec<Message> {
    vec![
        Message::Info(VehicleInfo {
            id: 3,
            nominal: nominal(),
            capabilities: Capabilities(Capabilities::MOTORS | Capabilities::SIMULATED),
            state_rate_hz: 200.0,
            plant_step: Time::from_millis(1),
            geofence: Geofence::default(),
        }),
        Message::State(state()),
        Message::Command(command()),
        Message::Ping(Ping { seq: 9, sent_ground: Time::from_nanos(123_456_789) }),
        Message::Pong(Pong {
            seq: 9,
            sent_ground: Time::from_nanos(123_456_789),
            received_vehicle: Time::from_nanos(-5_000),
            sent_vehicle: Time::from_nanos(-4_000),
        }),
        Message::LinkStats(LinkStats {
            source: StatsSource::NetsimForward,
            packets_in: 1000,
            packets_out: 990,
            lost: 10,
            duplicated: 1,
            reordered: 2,
            queue_drops: 0,
            late: 3,
            rejected: 4,
            delay_p50: Time::from_millis(100),
            delay_p90: Time::from_millis(110),
            delay_p99: Time::from_millis(125),
            delay_max: Time::from_millis(140),
        }),
        Message::Setpoint(Setpoint {
            seq: 5,
            position_m: [2.0, 2.0, 2.0],
            yaw_rad: 0.785,
            request: PilotRequest::Arm,
        }),
        Message::Truth(truth()),
        Message::GroundRecord(ground_record()),
    ]
}

pub fn truth() -> Truth {
    Truth {
        // 2025-01-01 00:00:00.25 UTC.
        sample_time_unix: Time::from_nanos(1_735_689_600_250_000_000),
        position_m: [1.0, -2.5, 3.25],
        velocity_m_s: [0.5, 0.0, -0.125],
        world_from_body_wxyz: [0.5, 0.5, -0.5, 0.5],
        omega_body_rad_s: [0.1, -0.2, 0.3],
        thrust_n: 4.59,
        torque_body_nm: [0.01, -0.02, 0.003],
        motor_speeds_rad_s: [600.0, 610.0, 620.0, 630.0],
        mode: VehicleMode::Failsafe,
        counters: VehicleCounters {
            cmd_received: 1000,
            cmd_applied: 990,
            cmd_late: 3,
            cmd_late_dropped: 8,
            cmd_duplicate: 1,
            cmd_reordered: 2,
            cmd_stale: 9,
            cmd_invalid: 0,
            cmd_missing: 4,
            cmd_superseded: 5,
            cmd_recovered: 3,
            cmd_disarmed: 7,
            cmd_not_in_control: 11,
            cmd_clamped: 12,
            arms: 1,
            lease_takeovers: 2,
            envelope_exits: 1,
            failsafe_events: 1,
            touchdowns: 0,
            state_samples: 2000,
            saturation_time_s: 0.125,
            saturation_max_thrust_shortfall_n: 0.5,
            saturation_max_torque_shortfall_nm: 0.25,
            rejected: 6,
        },
    }
}

pub fn ground_record() -> GroundRecord {
    GroundRecord {
        ground_start_unix: Time::from_nanos(1_735_689_600_000_000_000),
        now_ground: Time::from_millis(10_000),
        apply_at_ground: Time::from_millis(10_100),
        apply_at_vehicle: Time::from_millis(10_105),
        predicted_position_m: [1.0, 2.0, 3.0],
        predicted_velocity_m_s: [-0.5, 0.25, 0.0],
        predicted_world_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
        predicted_omega_body_rad_s: [0.0, 0.125, -0.25],
        reference_position_m: [0.0, 0.0, 1.5],
        reference_yaw_rad: 0.785,
        thrust_n: 4.59,
        torque_body_nm: [0.01, -0.02, 0.003],
        measurement: state(),
        measurement_sample_time_ground: Time::from_millis(9_900),
        command_seq: 77,
        playout_capped: true,
        forward_delay: DelaySummary {
            samples: 500,
            p50: Time::from_micros(250_100),
            p90: Time::from_micros(270_200),
            p99: Time::from_micros(290_300),
            p99_5: Time::from_micros(295_400),
            max: Time::from_micros(310_500),
        },
        backward_delay: DelaySummary {
            samples: 4000,
            p50: Time::from_micros(240_100),
            p90: Time::from_micros(260_200),
            p99: Time::from_micros(280_300),
            p99_5: Time::from_micros(285_400),
            max: Time::from_micros(300_500),
        },
        counters: GroundCounters {
            states_received: 2000,
            states_reordered: 1,
            states_duplicate: 8,
            states_rejected: 0,
            commands_sent: 1000,
            pings_sent: 20,
            pongs_received: 19,
            pongs_rejected: 1,
            ticks_without_command: 3,
            controller_fallbacks: 0,
            setpoints_applied: 2,
            rejected: 7,
            playout_cap_events: 1,
            setpoints_refused: 4,
            requests_sent: 3,
            states_not_in_control: 5,
            forward_delay_samples: 990,
        },
    }
}

pub fn envelope(message: Message) -> Envelope {
    Envelope { vehicle_id: 3, message }
}

pub fn test_key() -> Key {
    Key::from_bytes(std::array::from_fn(|i| i as u8 * 7 + 1))
}
