//! Wire message types (SPEC section 8). Plain data, no I/O, no encoding: the
//! codec (`codec.rs`) turns them into bytes. Vectors are plain arrays so the
//! wire layout does not depend on a linear-algebra crate; frames follow SPEC
//! section 1 (world z up, body x forward / y left / z up).
//!
//! One module per direction (`ground_to_vehicle`, `vehicle_to_ground`,
//! `pilot_to_ground`, `observer`), each with its enum of what may travel
//! that way ([`GroundToVehicle`], ...): a receiver converts the decoded
//! [`Message`] into its direction's enum and handles every variant of it;
//! anything else is refused as [`WrongDirection`] and counted.

/// A vehicle's number, unique within one deployment; it appears in key
/// expressions (`teleop/v/{id}/...`) and in every envelope.
pub type VehicleId = u32;

/// A ground station's identity, in every command it sends: the vehicle
/// grants control to one ground at a time by it (the control lease). Zero
/// is no ground; a station picks a random one at start unless configured.
pub type GroundId = u64;

mod ground_to_vehicle;
mod observer;
mod pilot_to_ground;
mod vehicle_to_ground;

pub use ground_to_vehicle::*;
pub use observer::*;
pub use pilot_to_ground::*;
pub use vehicle_to_ground::*;

/// Every message the protocol carries; the codec writes its kind byte.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Message {
    Info(VehicleInfo),
    State(State),
    Command(Command),
    Ping(Ping),
    Pong(Pong),
    LinkStats(LinkStats),
    Setpoint(Setpoint),
    Truth(Truth),
    GroundRecord(GroundRecord),
}

/// The kind byte of each message on the wire. Values are part of the format:
/// never renumber, only add.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MessageKind {
    Info = 1,
    State = 2,
    Command = 3,
    Ping = 4,
    Pong = 5,
    LinkStats = 6,
    Setpoint = 7,
    Truth = 8,
    GroundRecord = 9,
}

impl MessageKind {
    pub const ALL: [MessageKind; 9] = [
        MessageKind::Info,
        MessageKind::State,
        MessageKind::Command,
        MessageKind::Ping,
        MessageKind::Pong,
        MessageKind::LinkStats,
        MessageKind::Setpoint,
        MessageKind::Truth,
        MessageKind::GroundRecord,
    ];

    pub fn from_byte(byte: u8) -> Option<MessageKind> {
        MessageKind::ALL.into_iter().find(|k| *k as u8 == byte)
    }
}

impl Message {
    pub fn kind(&self) -> MessageKind {
        match self {
            Message::Info(_) => MessageKind::Info,
            Message::State(_) => MessageKind::State,
            Message::Command(_) => MessageKind::Command,
            Message::Ping(_) => MessageKind::Ping,
            Message::Pong(_) => MessageKind::Pong,
            Message::LinkStats(_) => MessageKind::LinkStats,
            Message::Setpoint(_) => MessageKind::Setpoint,
            Message::Truth(_) => MessageKind::Truth,
            Message::GroundRecord(_) => MessageKind::GroundRecord,
        }
    }

    /// The name of the first non-finite float field, if any: decoding refuses
    /// such messages, and encoding them is a caller bug reported the same way.
    pub fn first_non_finite_field(&self) -> Option<&'static str> {
        fn all(values: &[f64]) -> bool {
            values.iter().all(|v| v.is_finite())
        }
        let checks: &[(&'static str, bool)] = match self {
            Message::Info(i) => &[
                ("nominal.mass_kg", all(&[i.nominal.mass_kg])),
                ("nominal.inertia_diag_kg_m2", all(&i.nominal.inertia_diag_kg_m2)),
                ("nominal.arm_m", all(&[i.nominal.arm_m])),
                ("nominal.thrust_coeff_n_s2", all(&[i.nominal.thrust_coeff_n_s2])),
                ("nominal.drag_coeff_nm_s2", all(&[i.nominal.drag_coeff_nm_s2])),
                (
                    "nominal.motor_speed_rad_s",
                    all(&[i.nominal.motor_speed_min_rad_s, i.nominal.motor_speed_max_rad_s]),
                ),
                ("state_rate_hz", all(&[i.state_rate_hz])),
                (
                    "geofence",
                    all(&i.geofence.center_m)
                        && all(&i.geofence.half_extent_m)
                        && all(&[i.geofence.radius_m, i.geofence.floor_m, i.geofence.ceiling_m]),
                ),
            ],
            Message::State(s) => &[
                ("position_m", all(&s.position_m)),
                ("velocity_m_s", all(&s.velocity_m_s)),
                ("world_from_body_wxyz", all(&s.world_from_body_wxyz)),
                ("omega_body_rad_s", all(&s.omega_body_rad_s)),
                ("motor_speeds_rad_s", all(&s.motor_speeds_rad_s)),
            ],
            Message::Command(c) => &[
                ("thrust_n", all(&[c.thrust_n])),
                ("torque_body_nm", all(&c.torque_body_nm)),
                ("earlier", c.earlier.iter().all(|e| e.thrust_n.is_finite() && all(&e.torque_body_nm))),
            ],
            Message::Setpoint(p) => &[("position_m", all(&p.position_m)), ("yaw_rad", all(&[p.yaw_rad]))],
            Message::Truth(t) => &[
                ("position_m", all(&t.position_m)),
                ("velocity_m_s", all(&t.velocity_m_s)),
                ("world_from_body_wxyz", all(&t.world_from_body_wxyz)),
                ("omega_body_rad_s", all(&t.omega_body_rad_s)),
                ("thrust_n", all(&[t.thrust_n])),
                ("torque_body_nm", all(&t.torque_body_nm)),
                ("motor_speeds_rad_s", all(&t.motor_speeds_rad_s)),
                (
                    "counters.saturation",
                    all(&[
                        t.counters.saturation_time_s,
                        t.counters.saturation_max_thrust_shortfall_n,
                        t.counters.saturation_max_torque_shortfall_nm,
                    ]),
                ),
            ],
            Message::GroundRecord(r) => &[
                ("predicted_position_m", all(&r.predicted_position_m)),
                ("predicted_velocity_m_s", all(&r.predicted_velocity_m_s)),
                ("predicted_world_from_body_wxyz", all(&r.predicted_world_from_body_wxyz)),
                ("predicted_omega_body_rad_s", all(&r.predicted_omega_body_rad_s)),
                ("reference_position_m", all(&r.reference_position_m)),
                ("reference_yaw_rad", all(&[r.reference_yaw_rad])),
                ("thrust_n", all(&[r.thrust_n])),
                ("torque_body_nm", all(&r.torque_body_nm)),
                ("measurement.position_m", all(&r.measurement.position_m)),
                ("measurement.velocity_m_s", all(&r.measurement.velocity_m_s)),
                ("measurement.world_from_body_wxyz", all(&r.measurement.world_from_body_wxyz)),
                ("measurement.omega_body_rad_s", all(&r.measurement.omega_body_rad_s)),
                ("measurement.motor_speeds_rad_s", all(&r.measurement.motor_speeds_rad_s)),
            ],
            Message::Ping(_) | Message::Pong(_) | Message::LinkStats(_) => &[],
        };
        checks.iter().find(|(_, ok)| !ok).map(|(name, _)| *name)
    }
}

/// The four directions a message can travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MessageDirection {
    GroundToVehicle,
    VehicleToGround,
    PilotToGround,
    ToObserver,
}

impl MessageKind {
    /// The one direction messages of this kind travel.
    pub fn direction(self) -> MessageDirection {
        match self {
            MessageKind::Command | MessageKind::Ping => MessageDirection::GroundToVehicle,
            MessageKind::Info | MessageKind::State | MessageKind::Pong => MessageDirection::VehicleToGround,
            MessageKind::Setpoint => MessageDirection::PilotToGround,
            MessageKind::LinkStats | MessageKind::Truth | MessageKind::GroundRecord => {
                MessageDirection::ToObserver
            }
        }
    }
}

/// A message that does not travel the way its receiver listens: refused
/// (and counted by the receiver), never silently dropped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("a {kind:?} message travels {actual:?}, not {expected:?}")]
pub struct WrongDirection {
    pub kind: MessageKind,
    pub actual: MessageDirection,
    pub expected: MessageDirection,
}

/// `From` each direction's enum into [`Message`], `TryFrom` back (a message
/// of another direction is a [`WrongDirection`]).
macro_rules! direction_conversions {
    ($direction:ident: $($variant:ident),+) => {
        impl From<$direction> for Message {
            fn from(message: $direction) -> Message {
                match message {
                    $($direction::$variant(m) => Message::$variant(m),)+
                }
            }
        }

        impl TryFrom<Message> for $direction {
            type Error = WrongDirection;

            fn try_from(message: Message) -> Result<$direction, WrongDirection> {
                match message {
                    $(Message::$variant(m) => Ok($direction::$variant(m)),)+
                    other => Err(WrongDirection {
                        kind: other.kind(),
                        actual: other.kind().direction(),
                        expected: MessageDirection::$direction,
                    }),
                }
            }
        }
    };
}

direction_conversions!(GroundToVehicle: Command, Ping);
direction_conversions!(VehicleToGround: Info, State, Pong);
direction_conversions!(PilotToGround: Setpoint);
direction_conversions!(ToObserver: LinkStats, Truth, GroundRecord);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::time::Time;

    /// Every kind's direction agrees with the direction enum that accepts
    /// it, and every other direction refuses it with the right error.
    #[test]
    fn each_message_converts_into_its_direction_only() {
        let ping = Message::Ping(Ping { seq: 1, sent_ground: Time::from_millis(1) });
        let pong = Message::Pong(Pong {
            seq: 1,
            sent_ground: Time::from_millis(1),
            received_vehicle: Time::from_millis(2),
            sent_vehicle: Time::from_millis(3),
        });
        let setpoint = Message::Setpoint(Setpoint {
            seq: 1,
            position_m: [0.0; 3],
            yaw_rad: 0.0,
            request: PilotRequest::None,
        });
        for message in [ping, pong, setpoint] {
            let direction = message.kind().direction();
            let accepted = [
                GroundToVehicle::try_from(message).map(Message::from).ok(),
                VehicleToGround::try_from(message).map(Message::from).ok(),
                PilotToGround::try_from(message).map(Message::from).ok(),
                ToObserver::try_from(message).map(Message::from).ok(),
            ];
            assert_eq!(accepted.iter().flatten().count(), 1, "{message:?}");
            let index = match direction {
                MessageDirection::GroundToVehicle => 0,
                MessageDirection::VehicleToGround => 1,
                MessageDirection::PilotToGround => 2,
                MessageDirection::ToObserver => 3,
            };
            assert_eq!(accepted[index], Some(message), "round trip through its direction");
        }
        let refused = GroundToVehicle::try_from(pong).unwrap_err();
        assert_eq!(
            refused,
            WrongDirection {
                kind: MessageKind::Pong,
                actual: MessageDirection::VehicleToGround,
                expected: MessageDirection::GroundToVehicle,
            }
        );
        assert_eq!(refused.to_string(), "a Pong message travels VehicleToGround, not GroundToVehicle");
    }
}
