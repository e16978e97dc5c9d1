//! Observer telemetry (issue 7, `teleop run --spawn`): what a vehicle node
//! and a ground node publish so that a run can be scored from another
//! process. Vehicles publish their simulation truth ([`Truth`] on
//! `teleop/v/{id}/truth`), the ground a [`GroundRecord`] of every control
//! tick (`teleop/v/{id}/record`); both topics are local, the relay never
//! forwards them. Processes share no clock but the wall clock, so the
//! messages carry UNIX time: the conversions here are the one place that
//! maps the cores' types to the wire and back.

use nalgebra::Vector3;
use std::time::{Instant, SystemTime, UNIX_EPOCH};
use teleop_ground::station::TickRecord;
use teleop_ground::ReferenceSample;
use teleop_protocol::keys::Direction;
use teleop_protocol::{
    DelaySummary, GroundCounters, GroundRecord, Time, Truth, VehicleCounters, VehicleMode,
};
use teleop_vehicle::{RigidBodyState, Wrench};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Session;

/// The UNIX wall-clock time (ns since 1970-01-01 UTC) at which `start`
/// was taken: the wall clock now minus the monotonic time since `start`.
/// Read once per node, when its run clock starts.
pub fn unix_time_of(start: Instant) -> Time {
    let now_unix = SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default();
    let since_unix = now_unix.saturating_sub(start.elapsed());
    Time::from_nanos(i64::try_from(since_unix.as_nanos()).unwrap_or(i64::MAX))
}

/// A publisher for observer telemetry: below the link traffic's priority
/// (it must not delay commands or states on a shared hub), sent at once,
/// dropped rather than blocking the node's loop under congestion.
pub async fn declare_telemetry_publisher(
    session: &Session,
    key: String,
) -> zenoh::Result<Publisher<'static>> {
    debug_assert_eq!(
        teleop_protocol::keys::parse_vehicle_key(&key).map(|(_, topic)| topic.direction()),
        Some(Direction::Local)
    );
    session
        .declare_publisher(key)
        .priority(Priority::DataHigh)
        .express(true)
        .congestion_control(CongestionControl::Drop)
        .await
}

/// What a vehicle node knows at one instant, for [`truth_message`].
#[derive(Debug, Clone, Copy)]
pub struct VehicleSample<'a> {
    /// True time of the sample, UNIX wall clock.
    pub sample_time_unix: Time,
    pub truth: &'a RigidBodyState,
    pub applied: &'a Wrench,
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: VehicleMode,
    pub stats: &'a VehicleCounters,
    /// Packets the node's authentication refused.
    pub rejected: u64,
}

pub fn truth_message(sample: &VehicleSample<'_>) -> Truth {
    let (position_m, velocity_m_s, world_from_body_wxyz, omega_body_rad_s) = sample.truth.to_wire_arrays();
    Truth {
        sample_time_unix: sample.sample_time_unix,
        position_m,
        velocity_m_s,
        world_from_body_wxyz,
        omega_body_rad_s,
        thrust_n: sample.applied.thrust_n,
        torque_body_nm: sample.applied.torque_body_nm.into(),
        motor_speeds_rad_s: sample.motor_speeds_rad_s,
        mode: sample.mode,
        counters: VehicleCounters { rejected: sample.rejected, ..*sample.stats },
    }
}

/// The true rigid-body state of a [`Truth`].
pub fn truth_state(truth: &Truth) -> RigidBodyState {
    RigidBodyState::from_wire(&teleop_protocol::State {
        seq: 0,
        sample_time_vehicle: Time::ZERO,
        position_m: truth.position_m,
        velocity_m_s: truth.velocity_m_s,
        world_from_body_wxyz: truth.world_from_body_wxyz,
        omega_body_rad_s: truth.omega_body_rad_s,
        motor_speeds_rad_s: truth.motor_speeds_rad_s,
        mode: truth.mode,
        acting_cmd_seq: 0,
        acting_since_vehicle: Time::ZERO,
        arrival_cmd_seq: 0,
        arrival_vehicle: Time::ZERO,
        lease_ground_id: 0,
    })
}

/// The applied wrench of a [`Truth`].
pub fn truth_wrench(truth: &Truth) -> Wrench {
    Wrench { thrust_n: truth.thrust_n, torque_body_nm: Vector3::from(truth.torque_body_nm) }
}

/// The record of `record`'s tick; `delays`: the ground's forward and
/// backward delay percentiles.
pub fn ground_record_message(
    ground_start_unix: Time,
    record: &TickRecord,
    stats: &GroundCounters,
    rejected: u64,
    delays: (DelaySummary, DelaySummary),
) -> GroundRecord {
    let (position_m, velocity_m_s, world_from_body_wxyz, omega_body_rad_s) =
        record.predicted.to_wire_arrays();
    GroundRecord {
        ground_start_unix,
        now_ground: record.now_ground,
        apply_at_ground: record.apply_at_ground,
        apply_at_vehicle: record.apply_at_vehicle,
        predicted_position_m: position_m,
        predicted_velocity_m_s: velocity_m_s,
        predicted_world_from_body_wxyz: world_from_body_wxyz,
        predicted_omega_body_rad_s: omega_body_rad_s,
        reference_position_m: record.reference.position_m.into(),
        reference_yaw_rad: record.reference.yaw_rad,
        thrust_n: record.wrench.thrust_n,
        torque_body_nm: record.wrench.torque_body_nm.into(),
        measurement: record.measurement,
        measurement_sample_time_ground: record.measurement_sample_time_ground,
        command_seq: record.command_seq,
        playout_capped: record.playout_capped,
        forward_delay: delays.0,
        backward_delay: delays.1,
        counters: GroundCounters { rejected, ..*stats },
    }
}

/// The tick record of a [`GroundRecord`]. The reference carries only what
/// the wire does (position and yaw); its derivatives are zero.
pub fn tick_record(record: &GroundRecord) -> TickRecord {
    let predicted = RigidBodyState::from_wire(&teleop_protocol::State {
        seq: 0,
        sample_time_vehicle: Time::ZERO,
        position_m: record.predicted_position_m,
        velocity_m_s: record.predicted_velocity_m_s,
        world_from_body_wxyz: record.predicted_world_from_body_wxyz,
        omega_body_rad_s: record.predicted_omega_body_rad_s,
        motor_speeds_rad_s: [0.0; 4],
        mode: VehicleMode::Remote,
        acting_cmd_seq: 0,
        acting_since_vehicle: Time::ZERO,
        arrival_cmd_seq: 0,
        arrival_vehicle: Time::ZERO,
        lease_ground_id: 0,
    });
    TickRecord {
        now_ground: record.now_ground,
        apply_at_ground: record.apply_at_ground,
        apply_at_vehicle: record.apply_at_vehicle,
        predicted,
        reference: reference_sample(record),
        wrench: Wrench { thrust_n: record.thrust_n, torque_body_nm: Vector3::from(record.torque_body_nm) },
        measurement: record.measurement,
        measurement_sample_time_ground: record.measurement_sample_time_ground,
        command_seq: record.command_seq,
        playout_capped: record.playout_capped,
        playout_cap_events: record.counters.playout_cap_events,
    }
}

/// The reference of a [`GroundRecord`] (position and yaw; derivatives zero).
pub fn reference_sample(record: &GroundRecord) -> ReferenceSample {
    ReferenceSample::hover(Vector3::from(record.reference_position_m), record.reference_yaw_rad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_protocol::{decode, encode, Envelope, Message, State};

    fn through_the_codec(message: Message) -> Message {
        let bytes = encode(&Envelope { vehicle_id: 4, message }, None, Time::ZERO).unwrap();
        decode(&bytes, None).unwrap().envelope.message
    }

    #[test]
    fn truth_survives_the_wire() {
        let truth = RigidBodyState {
            position_m: Vector3::new(1.0, -2.0, 3.0),
            velocity_m_s: Vector3::new(0.1, 0.2, -0.3),
            // 90 degrees about z: a rotation the quaternion round trip must keep.
            world_from_body: nalgebra::Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0),
            omega_body_rad_s: Vector3::new(0.0, 0.5, -0.5),
        };
        let applied = Wrench { thrust_n: 4.5, torque_body_nm: Vector3::new(0.01, 0.0, -0.02) };
        let stats =
            VehicleCounters { cmd_received: 9, cmd_late: 2, saturation_time_s: 0.25, ..Default::default() };
        let sample = VehicleSample {
            sample_time_unix: Time::from_millis(1_700_000_000_000),
            truth: &truth,
            applied: &applied,
            motor_speeds_rad_s: [1.0, 2.0, 3.0, 4.0],
            mode: VehicleMode::Remote,
            stats: &stats,
            rejected: 3,
        };
        let Message::Truth(wire) = through_the_codec(Message::Truth(truth_message(&sample))) else {
            panic!("kind changed")
        };
        let back = truth_state(&wire);
        assert_eq!(back.position_m, truth.position_m);
        assert_eq!(back.velocity_m_s, truth.velocity_m_s);
        // The rotation goes through a quaternion: exact up to rounding.
        assert!((back.world_from_body - truth.world_from_body).norm() < 1e-12);
        assert_eq!(truth_wrench(&wire), applied);
        assert_eq!(wire.counters, VehicleCounters { rejected: 3, ..stats });
        assert_eq!(wire.sample_time_unix, sample.sample_time_unix);
    }

    #[test]
    fn ground_records_survive_the_wire() {
        let measurement = State {
            seq: 5,
            sample_time_vehicle: Time::from_millis(90),
            position_m: [0.0, 0.0, 1.0],
            velocity_m_s: [0.0; 3],
            world_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
            omega_body_rad_s: [0.0; 3],
            motor_speeds_rad_s: [500.0; 4],
            mode: VehicleMode::Remote,
            acting_cmd_seq: 4,
            acting_since_vehicle: Time::ZERO,
            arrival_cmd_seq: 0,
            arrival_vehicle: Time::ZERO,
            lease_ground_id: 7,
        };
        let record = tick_record_fixture(measurement);
        // The ground-only counters too: a spawned run reports them now.
        let stats = GroundCounters {
            commands_sent: 11,
            states_received: 20,
            playout_cap_events: 3,
            setpoints_refused: 4,
            requests_sent: 5,
            states_not_in_control: 6,
            forward_delay_samples: 7,
            ..Default::default()
        };
        let start = Time::from_millis(1_700_000_000_000);
        let forward = DelaySummary {
            samples: 40,
            p50: Time::from_millis(250),
            p90: Time::from_millis(270),
            p99: Time::from_millis(290),
            p99_5: Time::from_millis(295),
            max: Time::from_millis(301),
        };
        let backward = DelaySummary { samples: 9, max: Time::from_millis(400), ..forward };
        let wire = ground_record_message(start, &record, &stats, 2, (forward, backward));
        let Message::GroundRecord(wire) = through_the_codec(Message::GroundRecord(wire)) else {
            panic!("kind changed")
        };
        assert_eq!(wire.ground_start_unix, start);
        let back = tick_record(&wire);
        assert_eq!(back.predicted.position_m, record.predicted.position_m);
        assert!((back.predicted.world_from_body - record.predicted.world_from_body).norm() < 1e-12);
        assert_eq!(back.reference.position_m, record.reference.position_m);
        assert_eq!(back.reference.yaw_rad, 0.5);
        assert_eq!(back.wrench, record.wrench);
        assert_eq!(back.measurement, measurement);
        assert_eq!(
            (back.now_ground, back.apply_at_ground, back.apply_at_vehicle, back.command_seq),
            (record.now_ground, record.apply_at_ground, record.apply_at_vehicle, record.command_seq)
        );
        assert_eq!(back.measurement_sample_time_ground, record.measurement_sample_time_ground);
        assert_eq!(wire.counters, GroundCounters { rejected: 2, ..stats });
        assert_eq!((wire.forward_delay, wire.backward_delay), (forward, backward));
        assert_eq!((back.playout_capped, back.playout_cap_events), (true, 3));
    }

    fn tick_record_fixture(measurement: State) -> TickRecord {
        TickRecord {
            now_ground: Time::from_millis(100),
            apply_at_ground: Time::from_millis(250),
            apply_at_vehicle: Time::from_millis(260),
            predicted: RigidBodyState { position_m: Vector3::new(0.0, 0.1, 1.2), ..Default::default() },
            reference: ReferenceSample::hover(Vector3::new(0.0, 0.0, 1.5), 0.5),
            wrench: Wrench { thrust_n: 4.6, torque_body_nm: Vector3::new(0.0, 0.01, 0.0) },
            measurement,
            measurement_sample_time_ground: Time::from_millis(95),
            command_seq: 7,
            playout_capped: true,
            playout_cap_events: 3,
        }
    }
}
