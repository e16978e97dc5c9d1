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
    }
}

pub fn command() -> Command {
    Command {
        seq: 77,
        issue_time_ground: Time::from_millis(10_000),
        apply_at_vehicle: Time::from_millis(10_100),
        thrust_n: 4.59,
        torque_body_nm: [0.01, -0.02, 0.003],
        mode: CommandMode::Fly,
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
        Message::Setpoint(Setpoint { seq: 5, position_m: [2.0, 2.0, 2.0], yaw_rad: 0.785 }),
    ]
}

pub fn envelope(message: Message) -> Envelope {
    Envelope { vehicle_id: 3, message }
}

pub fn test_key() -> Key {
    Key::from_bytes(std::array::from_fn(|i| i as u8 * 7 + 1))
}
