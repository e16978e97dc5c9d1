//! Vehicle to ground (backward link): who the vehicle is ([`VehicleInfo`]),
//! its sampled [`State`] and the [`Pong`] that answers a ping.

use super::*;
use crate::time::Time;
use bincode::{Decode, Encode};
use serde::{Deserialize, Serialize};

/// The vehicle's nominal model, as the ground's predictors and controllers
/// assume it (the truth plant may differ).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Encode, Decode)]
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
    /// Armed at start, it holds level until its first command acts
    /// (`teleop_model::IdleHold::HoldLevel`) rather than the open-loop
    /// hover wrench: the ground's replay predictor models that law.
    pub const IDLE_HOLDS_LEVEL: u32 = 1 << 4;

    pub fn has(self, flag: u32) -> bool {
        self.0 & flag == flag
    }
}

/// Sent by a vehicle when it comes up and on request: who it is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Encode, Decode)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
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
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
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

/// Answer to a [`Ping`], vehicle to ground.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Encode, Decode)]
pub struct Pong {
    pub seq: u64,
    /// Echo of [`Ping::sent_ground`].
    pub sent_ground: Time,
    /// When the vehicle received the ping, vehicle clock.
    pub received_vehicle: Time,
    /// When the vehicle sent this pong, vehicle clock.
    pub sent_vehicle: Time,
}

/// Everything a vehicle may send its ground: what the station core handles
/// (`StationCore::on_message`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleToGround {
    Info(VehicleInfo),
    State(State),
    Pong(Pong),
}
