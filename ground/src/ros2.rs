//! `[ground.ros2]` and the ground's ROS 2 bridge core (issue 17 item 1):
//! per vehicle, the measured and the predicted state as
//! `nav_msgs/msg/Odometry` and the reference as
//! `geometry_msgs/msg/PoseStamped`, and position setpoints read back as
//! `geometry_msgs/msg/PoseStamped`, on the topics and in the format of
//! [`teleop_protocol::ros2`] (zenoh-bridge-ros2dds's). No I/O: the live
//! ground node publishes what [`Ros2Bridge::poll`] returns and hands each
//! setpoint sample to [`Ros2Bridge::on_setpoint`].
//!
//! Frames (REP-103, REP-105): teleop's world frame is already ENU-like with
//! z up and its body frame x forward, y left, z up (SPEC section 1), so
//! poses pass unchanged: `header.frame_id` is the world
//! ([`Ros2Config::world_frame_id`], default `map`), `child_frame_id` the
//! body, `v{id}/base_link`. The odometry's twist is in the body frame, as
//! nav_msgs says: linear `R^T v`, angular `Omega`. Covariances are zero
//! (unknown). Stamps are Unix time: the ground clock plus the Unix time of
//! its zero. The measured odometry carries the sample time, the predicted
//! one and the reference the apply time they stand for. Each topic's stamps
//! only go forward: a message stamped at or before the last one published
//! there (the same state again, or a clock estimate or playout delay that
//! moved back under jitter) is held back and counted
//! ([`Ros2Stats::not_newer`]), up to [`STAMP_RESET`] back.

use crate::error::ConfigError;
use crate::station::{SetpointRefused, StationCore, TickRecord};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use teleop_model::RigidBodyState;
use teleop_protocol::keys::{self, Ros2Topic};
use teleop_protocol::ros2::{
    self, Header, Odometry, Point, Pose, PoseStamped, PoseWithCovariance, Quaternion, RosTime, Twist,
    TwistWithCovariance,
};
use teleop_protocol::{PilotRequest, Setpoint, Time, VehicleId};
use thiserror::Error;

/// `[ground.ros2]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ros2Config {
    /// Publish each vehicle's measured and predicted odometry and its
    /// reference on the ground's zenoh session. Default false.
    pub enabled: bool,
    /// Messages per second per vehicle and topic. Default 50.
    pub rate_hz: f64,
    /// Take position setpoints from `/teleop/v{id}/setpoint`, through the
    /// station's geofence and lease as a pilot's. A ROS message carries no
    /// signature, so the live ground refuses this without mutual TLS
    /// (`--tls-dir`): then only a certificate of the fleet's `pilot` class
    /// may publish there (the access control). Default false.
    pub accept_setpoints: bool,
    /// The world frame's name in every header (REP-105). Default `map`.
    pub world_frame_id: String,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Ros2Config {
            enabled: false,
            rate_hz: 50.0,
            accept_setpoints: false,
            world_frame_id: "map".to_string(),
        }
    }
}

impl Ros2Config {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.rate_hz.is_finite() && (0.1..=1000.0).contains(&self.rate_hz)) {
            return Err(ConfigError::invalid(
                "rate_hz",
                format!("must be within [0.1, 1000], got {}", self.rate_hz),
            ));
        }
        if self.world_frame_id.is_empty() || self.world_frame_id.starts_with('/') {
            return Err(ConfigError::invalid(
                "world_frame_id",
                format!(
                    "must be a frame name without a leading `/` (REP-105), got `{}`",
                    self.world_frame_id
                ),
            ));
        }
        if self.accept_setpoints && !self.enabled {
            return Err(ConfigError::invalid("accept_setpoints", "needs enabled = true".to_string()));
        }
        Ok(())
    }
}

/// The body frame of vehicle `id`: `v{id}/base_link`.
pub fn body_frame_id(id: VehicleId) -> String {
    format!("v{id}/base_link")
}

/// Why a setpoint sample moved nothing.
#[derive(Debug, Error, PartialEq)]
pub enum Ros2Refused {
    #[error("`{0}` is not a setpoint topic")]
    NotASetpointKey(String),
    #[error("not a geometry_msgs/msg/PoseStamped: {0}")]
    Malformed(#[from] ros2::Ros2Error),
    #[error("the setpoint is in frame `{got}`, the ground flies in `{expected}`")]
    Frame { got: String, expected: String },
    #[error("the orientation {0:?} is not a unit quaternion")]
    NotARotation([f64; 4]),
    #[error("stamped {got_s} s, before the last setpoint applied ({last_s} s)")]
    Stale { got_s: f64, last_s: f64 },
    #[error(transparent)]
    Station(#[from] SetpointRefused),
}

/// What the bridge has done, for the ground's last line.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Ros2Stats {
    pub published: u64,
    /// Messages not published because their stamp was not after the last
    /// one published on that topic: the same state or command again, or a
    /// clock estimate or playout delay that moved back (ROS consumers such
    /// as tf refuse a stamp that goes back).
    pub not_newer: u64,
    pub setpoints_applied: u64,
    pub setpoints_refused: u64,
}

/// One message to publish: its zenoh key and payload.
#[derive(Debug, Clone, PartialEq)]
pub struct Ros2Sample {
    pub key: String,
    pub payload: Vec<u8>,
}

/// A stamp this far or further before the last one published on its topic
/// starts a new timeline (the vehicle restarted, or its clock estimate was
/// reset) and is published; a smaller step back is held back.
pub const STAMP_RESET: Time = Time::from_millis(1000);

/// Whether a message stamped `stamp` may follow one stamped `last` on its
/// topic: after it, or [`STAMP_RESET`] or more before it.
fn publishable(last: Option<Time>, stamp: Time) -> bool {
    last.is_none_or(|last| stamp > last || last - stamp >= STAMP_RESET)
}

/// The ROS 2 bridge core (module docs).
#[derive(Debug)]
pub struct Ros2Bridge {
    config: Ros2Config,
    /// Unix time of the ground clock's zero.
    unix_at_zero: Time,
    next_publish: Time,
    /// Per vehicle, the stamp of the last setpoint applied.
    last_setpoint: BTreeMap<VehicleId, RosTime>,
    /// Per vehicle and topic, the ground time of the last stamp published.
    last_published: BTreeMap<(VehicleId, Ros2Topic), Time>,
    stats: Ros2Stats,
}

impl Ros2Bridge {
    /// `unix_at_zero`: the Unix time (ns since the epoch) at ground time 0.
    pub fn new(config: Ros2Config, unix_at_zero: Time) -> Ros2Bridge {
        Ros2Bridge {
            config,
            unix_at_zero,
            next_publish: Time::ZERO,
            last_setpoint: BTreeMap::new(),
            last_published: BTreeMap::new(),
            stats: Ros2Stats::default(),
        }
    }

    pub fn stats(&self) -> Ros2Stats {
        self.stats
    }

    fn stamp(&self, ground: Time) -> RosTime {
        let nanos = self.unix_at_zero.saturating_add(ground).as_nanos().max(0);
        let sec = i32::try_from(nanos / 1_000_000_000).unwrap_or(i32::MAX);
        RosTime { sec, nanosec: (nanos % 1_000_000_000) as u32 }
    }

    fn header(&self, ground: Time) -> Header {
        Header { stamp: self.stamp(ground), frame_id: self.config.world_frame_id.clone() }
    }

    /// Every vehicle's messages when a publication is due at `now` (at
    /// [`Ros2Config::rate_hz`]), none otherwise: the measured odometry once
    /// a state has come, the predicted one and the reference once the
    /// station has ticked for the vehicle.
    pub fn poll(&mut self, now: Time, station: &StationCore) -> Vec<Ros2Sample> {
        if now < self.next_publish {
            return Vec::new();
        }
        let period = Time::from_secs_f64(1.0 / self.config.rate_hz);
        self.next_publish = if self.next_publish.saturating_add(period) > now {
            self.next_publish.saturating_add(period)
        } else {
            now.saturating_add(period)
        };
        let mut out = Vec::new();
        for id in station.vehicle_ids() {
            if let Some((state, sample_time_ground)) = station.latest_state(id) {
                let measured = RigidBodyState::from_wire(state);
                let odometry = self.odometry(id, sample_time_ground, &measured);
                self.push(&mut out, id, Ros2Topic::Odometry, sample_time_ground, &odometry);
            }
            if let Some(record) = station.last_record(id) {
                let at = record.apply_at_ground;
                let predicted = self.odometry(id, at, &record.predicted);
                self.push(&mut out, id, Ros2Topic::PredictedOdometry, at, &predicted);
                let reference = self.reference(record);
                self.push(&mut out, id, Ros2Topic::Reference, at, &reference);
            }
        }
        out
    }

    /// Encodes `message`, stamped at ground time `stamp`, for `topic`,
    /// unless its stamp is not after the last one published there.
    fn push<T: Serialize>(
        &mut self,
        out: &mut Vec<Ros2Sample>,
        id: VehicleId,
        topic: Ros2Topic,
        stamp: Time,
        message: &T,
    ) {
        if !publishable(self.last_published.get(&(id, topic)).copied(), stamp) {
            self.stats.not_newer += 1;
            return;
        }
        self.last_published.insert((id, topic), stamp);
        match ros2::encode(message) {
            Ok(payload) => {
                self.stats.published += 1;
                out.push(Ros2Sample { key: keys::ros2_key(id, topic), payload });
            }
            // Plain structs of numbers and strings: CDR cannot fail on them.
            Err(error) => tracing::warn!(vehicle = id, %error, "ROS 2 message not encoded"),
        }
    }

    /// `state` at `ground` time as `nav_msgs/msg/Odometry` (module docs).
    pub fn odometry(&self, id: VehicleId, ground: Time, state: &RigidBodyState) -> Odometry {
        let velocity_body = state.world_from_body.transpose() * state.velocity_m_s;
        Odometry {
            header: self.header(ground),
            child_frame_id: body_frame_id(id),
            pose: PoseWithCovariance {
                pose: pose(&state.position_m, &state.world_from_body),
                covariance: Default::default(),
            },
            twist: TwistWithCovariance {
                twist: Twist { linear: vector(&velocity_body), angular: vector(&state.omega_body_rad_s) },
                covariance: Default::default(),
            },
        }
    }

    /// The reference at its apply time, its heading as a turn about z.
    fn reference(&self, record: &TickRecord) -> PoseStamped {
        let reference = &record.reference;
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), reference.yaw_rad);
        PoseStamped {
            header: self.header(record.apply_at_ground),
            pose: pose(&reference.position_m, yaw.to_rotation_matrix().matrix()),
        }
    }

    /// A setpoint sample from `key`: vehicle `id` flies to the pose's
    /// position with its heading (the yaw of its orientation), through
    /// [`StationCore::apply_setpoint`]. Refused (and counted) when it is not
    /// a PoseStamped in the world frame with a unit quaternion, when it is
    /// stamped before the last setpoint applied to that vehicle (a late
    /// sample must not take the vehicle back), or when the station refuses
    /// it (unknown vehicle, outside the geofence).
    pub fn on_setpoint(
        &mut self,
        now_ground: Time,
        key: &str,
        payload: &[u8],
        station: &mut StationCore,
    ) -> Result<VehicleId, Ros2Refused> {
        let result = self.setpoint(now_ground, key, payload, station);
        match &result {
            Ok(_) => self.stats.setpoints_applied += 1,
            Err(_) => self.stats.setpoints_refused += 1,
        }
        result
    }

    fn setpoint(
        &mut self,
        now_ground: Time,
        key: &str,
        payload: &[u8],
        station: &mut StationCore,
    ) -> Result<VehicleId, Ros2Refused> {
        let id = match keys::parse_ros2_key(key) {
            Some((id, Ros2Topic::Setpoint)) => id,
            _ => return Err(Ros2Refused::NotASetpointKey(key.to_string())),
        };
        let message: PoseStamped = ros2::decode(payload)?;
        if message.header.frame_id != self.config.world_frame_id {
            return Err(Ros2Refused::Frame {
                got: message.header.frame_id,
                expected: self.config.world_frame_id.clone(),
            });
        }
        let q = message.pose.orientation;
        let norm = (q.w * q.w + q.x * q.x + q.y * q.y + q.z * q.z).sqrt();
        if (norm - 1.0).abs().is_nan() || (norm - 1.0).abs() > 1e-3 {
            return Err(Ros2Refused::NotARotation([q.x, q.y, q.z, q.w]));
        }
        let stamp = message.header.stamp;
        if let Some(last) =
            self.last_setpoint.get(&id).filter(|last| (stamp.sec, stamp.nanosec) < (last.sec, last.nanosec))
        {
            return Err(Ros2Refused::Stale { got_s: stamp.as_secs_f64(), last_s: last.as_secs_f64() });
        }
        let rotation = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(q.w, q.x, q.y, q.z));
        let p = message.pose.position;
        let setpoint = Setpoint {
            seq: 0,
            position_m: [p.x, p.y, p.z],
            yaw_rad: rotation.euler_angles().2,
            request: PilotRequest::None,
        };
        station.apply_setpoint(now_ground, id, &setpoint)?;
        self.last_setpoint.insert(id, stamp);
        Ok(id)
    }
}

fn vector(v: &Vector3<f64>) -> ros2::Vector3 {
    ros2::Vector3 { x: v.x, y: v.y, z: v.z }
}

fn pose(position_m: &Vector3<f64>, world_from_body: &Matrix3<f64>) -> Pose {
    let q = UnitQuaternion::from_matrix(world_from_body);
    Pose {
        position: Point { x: position_m.x, y: position_m.y, z: position_m.z },
        orientation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps_only_go_forward_but_a_new_timeline_is_published() {
        let ms = Time::from_millis;
        assert!(publishable(None, ms(5)));
        assert!(publishable(Some(ms(5)), ms(6)));
        assert!(!publishable(Some(ms(5)), ms(5)), "the same stamp again");
        assert!(!publishable(Some(ms(1005)), ms(6)), "999 ms back: held back");
        assert!(publishable(Some(ms(1005)), ms(5)), "1 s back: a new timeline");
    }
}
