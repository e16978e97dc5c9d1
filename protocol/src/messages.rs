//! Wire message types (SPEC section 8). Plain data, no I/O, no encoding: the
//! codec (`codec.rs`) turns them into bytes. Vectors are plain arrays so the
//! wire layout does not depend on a linear-algebra crate; frames follow SPEC
//! section 1 (world z up, body x forward / y left / z up).

use crate::time::Time;
use serde::{Deserialize, Serialize};

/// A vehicle's number, unique within one deployment; it appears in key
/// expressions (`teleop/v/{id}/...`) and in every envelope.
pub type VehicleId = u32;

/// A ground station's identity, in every command it sends: the vehicle
/// grants control to one ground at a time by it (the control lease). Zero
/// is no ground; a station picks a random one at start unless configured.
pub type GroundId = u64;

/// The vehicle's nominal model, as the ground's predictors and controllers
/// assume it (the truth plant may differ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct NominalParams {
    pub mass_kg: f64,
    /// Diagonal of the inertia about the geometric centre, body frame.
    pub inertia_diag_kg_m2: [f64; 3],
    /// Rotor arm length (centre to rotor axis).
    pub arm_m: f64,
    /// Rotor thrust coefficient `k_t` in `T_i = k_t w_i^2`.
    pub thrust_coeff_n_s2: f64,
    /// Rotor drag (yaw torque) coefficient `k_d`.
    pub drag_coeff_nm_s2: f64,
    /// Rotor speed limits.
    pub motor_speed_min_rad_s: f64,
    pub motor_speed_max_rad_s: f64,
}

/// What a vehicle can do, as bit flags.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Capabilities(pub u32);

impl Capabilities {
    /// Drives individual motors (the simulated `motors` actuation).
    pub const MOTORS: u32 = 1 << 0;
    /// The plant is simulated (truth available for metrics).
    pub const SIMULATED: u32 = 1 << 1;
    /// The plant is a MAVLink autopilot.
    pub const MAVLINK: u32 = 1 << 2;
    /// Signs its state packets.
    pub const SIGNED: u32 = 1 << 3;

    pub fn has(self, flag: u32) -> bool {
        self.0 & flag == flag
    }
}

/// Sent by a vehicle when it comes up and on request: who it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct VehicleInfo {
    pub id: VehicleId,
    pub nominal: NominalParams,
    pub capabilities: Capabilities,
    /// Rate at which the vehicle publishes state.
    pub state_rate_hz: f64,
    /// The motor loop's step: a command acts from the first step at or
    /// after its apply time, and state samples are taken on the same grid,
    /// so the ground can stamp apply times on it (what it plans then is
    /// what acts). Zero: unknown.
    pub plant_step: Time,
    /// The vehicle's geofence: the ground refuses setpoints outside it.
    pub geofence: Geofence,
}

/// Shape of a [`Geofence`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FenceShape {
    /// Within `radius_m` of `center_m` horizontally.
    #[default]
    Cylinder,
    /// Within `half_extent_m` of `center_m` along world x and y.
    Box,
}

/// Where a vehicle may fly (world frame): a cylinder or a box about
/// `center_m`, between `floor_m` and `ceiling_m`. Leaving it starts the
/// vehicle's failsafe landing; the ground refuses setpoints outside it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Geofence {
    /// Off: no fence at all. Default on.
    pub enabled: bool,
    /// `cylinder` or `box`; default `cylinder`.
    pub shape: FenceShape,
    /// Horizontal centre `[x, y]`, m; default `[0, 0]`.
    pub center_m: [f64; 2],
    /// Cylinder radius, m; default 1000.
    pub radius_m: f64,
    /// Box half-widths along x and y, m; default `[1000, 1000]`.
    pub half_extent_m: [f64; 2],
    /// Lowest allowed height, m; default -1000 (the simulated plant has no
    /// ground unless its scenario adds one).
    pub floor_m: f64,
    /// Altitude ceiling, m; default 500.
    pub ceiling_m: f64,
}

impl Default for Geofence {
    fn default() -> Self {
        Geofence {
            enabled: true,
            shape: FenceShape::Cylinder,
            center_m: [0.0, 0.0],
            radius_m: 1000.0,
            half_extent_m: [1000.0, 1000.0],
            floor_m: -1000.0,
            ceiling_m: 500.0,
        }
    }
}

impl Geofence {
    /// Whether `position_m` is inside (always, when disabled; never for a
    /// non-finite position).
    pub fn contains(&self, position_m: [f64; 3]) -> bool {
        if !self.enabled {
            return true;
        }
        let [x, y, z] = position_m;
        let (dx, dy) = (x - self.center_m[0], y - self.center_m[1]);
        let horizontal = match self.shape {
            FenceShape::Cylinder => dx.hypot(dy) <= self.radius_m,
            FenceShape::Box => dx.abs() <= self.half_extent_m[0] && dy.abs() <= self.half_extent_m[1],
        };
        horizontal && z >= self.floor_m && z <= self.ceiling_m
    }

    /// What is wrong with it as a configuration (non-finite or negative
    /// sizes, floor above ceiling), if anything.
    pub fn problem(&self) -> Option<&'static str> {
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        if !finite(&self.center_m)
            || !finite(&self.half_extent_m)
            || !finite(&[self.radius_m, self.floor_m, self.ceiling_m])
        {
            return Some("every geofence field must be finite");
        }
        if self.radius_m < 0.0 || self.half_extent_m.iter().any(|h| *h < 0.0) {
            return Some("radius_m and half_extent_m must not be negative");
        }
        if self.floor_m > self.ceiling_m {
            return Some("floor_m must not be above ceiling_m");
        }
        None
    }
}

/// Flight mode, reported in every state packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum VehicleMode {
    /// Armed (by the ground's Arm, or at start for a vehicle a scenario
    /// places in the air) and waiting for the first Fly command to act.
    Idle,
    /// Flying on ground commands.
    Remote,
    /// No valid command for too long: holding level, descending.
    Failsafe,
    /// Motors off: at start, on a Disarm, after a failsafe touchdown. Only
    /// an Arm from the ground in control leaves it.
    Disarmed,
}

/// The vehicle's sampled state (SPEC section 8), stamped on the vehicle clock.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct State {
    /// Strictly increasing per vehicle.
    pub seq: u64,
    /// When the state was sampled, vehicle clock.
    pub sample_time_vehicle: Time,
    /// Position of the geometric centre in the world frame.
    pub position_m: [f64; 3],
    /// Velocity of the geometric centre in the world frame.
    pub velocity_m_s: [f64; 3],
    /// `world_from_body` as a unit quaternion `[w, x, y, z]`.
    pub world_from_body_wxyz: [f64; 4],
    /// Body angular velocity `Omega`, body frame.
    pub omega_body_rad_s: [f64; 3],
    /// Rotor speeds 1..4 ("+" layout of SPEC section 1); zeros for `ideal`.
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: VehicleMode,
    /// Applied-command feedback (SPEC section 3): sequence of the command
    /// acting when the sample was taken (0: none; the failsafe or idle
    /// wrench acts).
    pub acting_cmd_seq: u64,
    /// Since when that command has acted, vehicle clock (its apply time
    /// when it came on time, later when it arrived late; zero with none).
    pub acting_since_vehicle: Time,
    /// A command's arrival, for the ground's forward-delay measurement (0:
    /// none yet): the slowest to arrive since the previous sample (largest
    /// arrival minus issue time; the clocks' offset is the same for all, so
    /// the order is right), else the one reported before. The slowest, not
    /// the newest: a burst released at once after a slow packet is reported
    /// by its slow head, so the ground's delay quantile is not biased low.
    pub arrival_cmd_seq: u64,
    /// When that command arrived, vehicle clock.
    pub arrival_vehicle: Time,
    /// The ground holding the control lease (0: none).
    pub lease_ground_id: GroundId,
}

/// What the vehicle is told to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CommandMode {
    /// Apply thrust and torque (from its apply time, armed vehicles only).
    Fly,
    /// Stop the motors now.
    Disarm,
    /// Arm now (motors to idle), when disarmed; claims the control lease if
    /// no ground holds it. Thrust and torque are ignored.
    Arm,
    /// Take the control lease from whichever ground holds it, now (an
    /// operator's explicit hand-over). Thrust and torque are ignored.
    Takeover,
}

/// A thrust/torque command (SPEC sections 3 and 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// Strictly increasing per vehicle, in issue order. The vehicle orders
    /// commands by apply time, whatever order they arrive in; a repeated
    /// sequence is a duplicate and dropped.
    pub seq: u64,
    /// When the ground issued it, ground clock.
    pub issue_time_ground: Time,
    /// The issuing ground, for the control lease.
    pub ground_id: GroundId,
    /// When it must act on the plant, vehicle clock.
    pub apply_at_vehicle: Time,
    /// Collective thrust along `+b3`.
    pub thrust_n: f64,
    /// Body torque about the geometric centre.
    pub torque_body_nm: [f64; 3],
    pub mode: CommandMode,
    /// Forward error correction: the Fly commands issued just before this
    /// one (newest first; sequence 0: none). A burst of up to
    /// [`EARLIER_COMMANDS`] lost packets then costs nothing when a later
    /// packet arrives before their apply times, as it does whenever the
    /// playout delay covers the jitter (under jitter a packet issued several
    /// periods later often arrives first, so a long list helps even past
    /// the next packet).
    pub earlier: [EarlierCommand; EARLIER_COMMANDS],
}

/// How many earlier commands each command repeats: 12 (576 bytes).
///
/// Gilbert-Elliott bursts with r = 0.3 last 1 / r = 3.3 packets on average
/// and longer than k with probability 0.7^k: longer than 4 in 24 % of
/// bursts, longer than 12 in 1.4 %. With 4 repeats, a lost burst of 7
/// commands that held a torque pulse flew the waypoint flight at 1.0 s each
/// way with 50 ms jitter 2.3 m off its reference (seed 12), and one with
/// 30 ms jitter diverged (seed 8); with 12 both hold within 0.04 m.
pub const EARLIER_COMMANDS: usize = 12;

/// An earlier command, repeated in a later one ([`Command::earlier`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EarlierCommand {
    /// Its sequence; 0: no command in this slot.
    pub seq: u64,
    pub apply_at_vehicle: Time,
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
}

/// Clock-offset probe, ground to vehicle (NTP-style, SPEC section 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Ping {
    pub seq: u64,
    /// When the ground sent it, ground clock.
    pub sent_ground: Time,
}

/// Answer to a [`Ping`], vehicle to ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Pong {
    pub seq: u64,
    /// Echo of [`Ping::sent_ground`].
    pub sent_ground: Time,
    /// When the vehicle received the ping, vehicle clock.
    pub received_vehicle: Time,
    /// When the vehicle sent this pong, vehicle clock.
    pub sent_vehicle: Time,
}

/// Who measured a [`LinkStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum StatsSource {
    /// netsim, ground-to-vehicle direction.
    NetsimForward,
    /// netsim, vehicle-to-ground direction.
    NetsimBackward,
    /// The vehicle's view of the command stream.
    Vehicle,
    /// The ground's view of the state stream.
    Ground,
}

/// Link statistics, cumulative since start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LinkStats {
    pub source: StatsSource,
    pub packets_in: u64,
    pub packets_out: u64,
    pub lost: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub queue_drops: u64,
    /// Arrived after their apply time (vehicle) or out of order (ground).
    pub late: u64,
    /// Refused by authentication or decoding.
    pub rejected: u64,
    pub delay_p50: Time,
    pub delay_p90: Time,
    pub delay_p99: Time,
    pub delay_max: Time,
}

/// What a pilot asks of the ground besides the setpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum PilotRequest {
    /// Fly to the setpoint.
    #[default]
    None,
    /// Arm the vehicle (the ground sends the Arm if it holds control).
    Arm,
    /// Disarm the vehicle now.
    Disarm,
}

/// A pilot's setpoint for one vehicle (world frame), read by the ground:
/// the pilot never commands the vehicle itself, the ground in control does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Setpoint {
    pub seq: u64,
    pub position_m: [f64; 3],
    pub yaw_rad: f64,
    pub request: PilotRequest,
}

/// The vehicle's cumulative counters, as `VehicleStats` in the vehicle crate
/// keeps them (the fields a run's metrics need), plus the packets its link
/// authentication refused.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct VehicleCounters {
    pub cmd_received: u64,
    pub cmd_applied: u64,
    pub cmd_late: u64,
    pub cmd_late_dropped: u64,
    pub cmd_duplicate: u64,
    pub cmd_reordered: u64,
    pub cmd_stale: u64,
    pub cmd_invalid: u64,
    pub cmd_missing: u64,
    pub cmd_superseded: u64,
    pub cmd_recovered: u64,
    pub cmd_disarmed: u64,
    pub cmd_not_in_control: u64,
    pub cmd_clamped: u64,
    pub arms: u64,
    pub lease_takeovers: u64,
    pub envelope_exits: u64,
    pub failsafe_events: u64,
    pub touchdowns: u64,
    pub state_samples: u64,
    /// Plant time during which the actuation could not meet the request.
    pub saturation_time_s: f64,
    pub saturation_max_thrust_shortfall_n: f64,
    pub saturation_max_torque_shortfall_nm: f64,
    /// Packets refused on receipt (unsigned, bad tag, replayed, malformed).
    pub rejected: u64,
}

/// A simulated vehicle's ground truth, vehicle to an observer scoring the
/// run from another process (`teleop run --spawn`). Simulation only, and
/// never crosses the link (its key is [`crate::keys::Topic::Truth`], local).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Truth {
    /// True time of the sample as UNIX wall-clock time: nanoseconds since
    /// 1970-01-01 00:00 UTC (processes share no other clock).
    pub sample_time_unix: Time,
    /// True position of the geometric centre, world frame.
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    /// True `world_from_body` as a unit quaternion `[w, x, y, z]`.
    pub world_from_body_wxyz: [f64; 4],
    pub omega_body_rad_s: [f64; 3],
    /// The wrench acting on the plant (after mixing and saturation).
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: VehicleMode,
    pub counters: VehicleCounters,
}

/// The ground station's per-vehicle counters (`GroundVehicleStats` in the
/// ground crate), plus the packets its link authentication refused (all
/// vehicles together).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GroundCounters {
    pub states_received: u64,
    pub states_reordered: u64,
    pub states_duplicate: u64,
    pub states_rejected: u64,
    pub commands_sent: u64,
    pub pings_sent: u64,
    pub pongs_received: u64,
    pub pongs_rejected: u64,
    pub ticks_without_command: u64,
    pub controller_fallbacks: u64,
    pub setpoints_applied: u64,
    pub rejected: u64,
    /// Entries into the capped playout state (the chapter-5 certificate
    /// holding the playout delay below what the measured delays ask for).
    pub playout_cap_events: u64,
}

/// Percentiles of one direction's one-way delays as a ground measured them
/// (its histogram: values within 1 %); `samples` 0: none measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct DelaySummary {
    pub samples: u64,
    pub p50: Time,
    pub p90: Time,
    pub p99: Time,
    pub p99_5: Time,
    pub max: Time,
}

/// One control tick of the ground station for one vehicle (its `TickRecord`),
/// ground to an observer: sent with every command, so every prediction can be
/// scored. Never crosses the link ([`crate::keys::Topic::Record`], local).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundRecord {
    /// When the ground clock read zero, as UNIX wall-clock time
    /// (nanoseconds since 1970-01-01 00:00 UTC): the observer maps the
    /// ground-clock times below to wall-clock time with it.
    pub ground_start_unix: Time,
    /// When the tick ran, ground clock.
    pub now_ground: Time,
    /// When the command acts, ground clock (the instant of the prediction).
    pub apply_at_ground: Time,
    pub apply_at_vehicle: Time,
    /// The predicted state at the apply time, world frame.
    pub predicted_position_m: [f64; 3],
    pub predicted_velocity_m_s: [f64; 3],
    pub predicted_world_from_body_wxyz: [f64; 4],
    pub predicted_omega_body_rad_s: [f64; 3],
    /// The reference at the apply time.
    pub reference_position_m: [f64; 3],
    pub reference_yaw_rad: f64,
    /// The commanded wrench.
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
    /// The newest measurement, as received.
    pub measurement: State,
    /// Its sample time converted to the ground clock.
    pub measurement_sample_time_ground: Time,
    pub command_seq: u64,
    /// The playout delay is held at the chapter-5 certified bound.
    pub playout_capped: bool,
    pub counters: GroundCounters,
    /// Measured one-way delays so far (refreshed at most every 100 ms).
    pub forward_delay: DelaySummary,
    pub backward_delay: DelaySummary,
}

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
