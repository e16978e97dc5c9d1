//! ROS 2 messages over zenoh (issue 17 item 1): the few standard messages
//! the ground publishes and reads for ROS 2 tools, and their wire format.
//!
//! The format is what `zenoh-bridge-ros2dds` (zenoh-plugin-ros2dds) puts on
//! zenoh for a ROS 2 topic: the ROS topic name without its leading `/` is
//! the key expression (`/teleop/v1/odometry` is `teleop/v1/odometry`, see
//! [`crate::keys::ros2_key`]), and the payload is the DDS serialized
//! payload, a 4-byte encapsulation header (`00 01 00 00`: plain CDR, little
//! endian) followed by the message in OMG CDR (alignment counted from the
//! end of the header). So a bridge on the same zenoh network hands these
//! topics to any DDS ROS 2 node, and a zenoh client decodes them with any
//! CDR library. rmw_zenoh's own format (type name and hash in the key, an
//! attachment per sample, liveliness tokens per entity) is not produced.
//!
//! The field layouts are the ROS 2 message definitions (`builtin_interfaces`,
//! `std_msgs`, `geometry_msgs`, `nav_msgs`, unchanged from Humble to Jazzy).
//! Encoding is serde through `re_cdr` (rerun's CDR crate, already in the
//! tree for its MCAP reader); no I/O here.

use serde::de::{Error as _, SeqAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use thiserror::Error;

/// The encapsulation header of plain CDR, little endian (`CDR_LE`).
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];
/// The encapsulation header of plain CDR, big endian (`CDR_BE`).
pub const CDR_BE_HEADER: [u8; 4] = [0x00, 0x00, 0x00, 0x00];

/// `builtin_interfaces/msg/Time`: seconds and nanoseconds (ROS time: Unix
/// time unless the node uses simulated time).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct RosTime {
    pub sec: i32,
    pub nanosec: u32,
}

impl RosTime {
    /// The time `seconds` after the Unix epoch (non-negative; clamped).
    pub fn from_secs_f64(seconds: f64) -> RosTime {
        let seconds = if seconds.is_finite() { seconds.clamp(0.0, f64::from(i32::MAX)) } else { 0.0 };
        let whole = seconds.floor();
        let nanosec = (((seconds - whole) * 1e9).round() as u32).min(999_999_999);
        RosTime { sec: whole as i32, nanosec }
    }

    pub fn as_secs_f64(&self) -> f64 {
        f64::from(self.sec) + f64::from(self.nanosec) * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: RosTime,
    pub frame_id: String,
}

/// `geometry_msgs/msg/Point`, m.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Vector3`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion` (x, y, z, w: the ROS order).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// `geometry_msgs/msg/Pose`: `header.frame_id`'s pose of the body.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// `geometry_msgs/msg/Twist`: linear (m/s) and angular (rad/s) velocity.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Twist {
    pub linear: Vector3,
    pub angular: Vector3,
}

/// A row-major 6x6 covariance (`float64[36]`: a CDR array, no length).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Covariance(pub [f64; 36]);

impl Default for Covariance {
    fn default() -> Self {
        Covariance([0.0; 36])
    }
}

impl Serialize for Covariance {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeTuple;
        let mut tuple = serializer.serialize_tuple(36)?;
        for value in &self.0 {
            tuple.serialize_element(value)?;
        }
        tuple.end()
    }
}

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Values;
        impl<'de> Visitor<'de> for Values {
            type Value = Covariance;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("36 float64 values")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                let mut values = [0.0; 36];
                for (i, value) in values.iter_mut().enumerate() {
                    *value = seq.next_element()?.ok_or_else(|| A::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance(values))
            }
        }
        deserializer.deserialize_tuple(36, Values)
    }
}

/// `geometry_msgs/msg/PoseWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    pub covariance: Covariance,
}

/// `geometry_msgs/msg/TwistWithCovariance`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TwistWithCovariance {
    pub twist: Twist,
    pub covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`: the pose in `header.frame_id`, the twist in
/// `child_frame_id` (the body).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Odometry {
    pub header: Header,
    pub child_frame_id: String,
    pub pose: PoseWithCovariance,
    pub twist: TwistWithCovariance,
}

/// Why a payload is not the message it should be.
#[derive(Debug, Error, PartialEq)]
pub enum Ros2Error {
    #[error("a CDR payload needs its 4-byte encapsulation header, got {0} bytes")]
    Short(usize),
    #[error("encapsulation {0:02x?} is not plain CDR (00 00 or 00 01)")]
    Encapsulation([u8; 2]),
    #[error("CDR: {0}")]
    Cdr(String),
    #[error("{0} bytes after the message")]
    Trailing(usize),
}

/// `message` as a zenoh-bridge-ros2dds payload: [`CDR_LE_HEADER`] and the
/// CDR body.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, Ros2Error> {
    let body =
        re_cdr::to_vec::<T, re_cdr::LittleEndian>(message).map_err(|e| Ros2Error::Cdr(e.to_string()))?;
    let mut bytes = Vec::with_capacity(4 + body.len());
    bytes.extend_from_slice(&CDR_LE_HEADER);
    bytes.extend_from_slice(&body);
    Ok(bytes)
}

/// A whole payload as `T`, either byte order. Up to 3 bytes after the
/// message are alignment padding some writers leave (DDS pads to 4); any
/// more is an error.
pub fn decode<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> Result<T, Ros2Error> {
    let (header, body) = bytes.split_first_chunk::<4>().ok_or(Ros2Error::Short(bytes.len()))?;
    let cdr = |e: re_cdr::Error| Ros2Error::Cdr(e.to_string());
    let (message, used) = match [header[0], header[1]] {
        [0x00, 0x01] => re_cdr::from_bytes::<T, re_cdr::LittleEndian>(body).map_err(cdr)?,
        [0x00, 0x00] => re_cdr::from_bytes::<T, re_cdr::BigEndian>(body).map_err(cdr)?,
        other => return Err(Ros2Error::Encapsulation(other)),
    };
    match body.len() - used.min(body.len()) {
        0..=3 => Ok(message),
        extra => Err(Ros2Error::Trailing(extra)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose_stamped() -> PoseStamped {
        PoseStamped {
            header: Header { stamp: RosTime { sec: 7, nanosec: 500 }, frame_id: "map".into() },
            pose: Pose {
                position: Point { x: 1.0, y: -2.0, z: 0.5 },
                orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
            },
        }
    }

    /// The layout byte by byte, from the OMG CDR rules by hand: a golden
    /// vector no serde change can move silently.
    #[test]
    fn a_pose_stamped_is_laid_out_as_cdr_says() {
        let bytes = encode(&pose_stamped()).unwrap();
        let mut expected = vec![0x00, 0x01, 0x00, 0x00];
        expected.extend_from_slice(&7i32.to_le_bytes());
        expected.extend_from_slice(&500u32.to_le_bytes());
        // "map": length 4 with its NUL; it ends at body offset 16, already
        // the 8-byte alignment of the first float64: no padding.
        expected.extend_from_slice(&4u32.to_le_bytes());
        expected.extend_from_slice(b"map\0");
        for value in [1.0f64, -2.0, 0.5, 0.0, 0.0, 0.0, 1.0] {
            expected.extend_from_slice(&value.to_le_bytes());
        }
        assert_eq!(bytes, expected);
        assert_eq!(decode::<PoseStamped>(&bytes).unwrap(), pose_stamped());
    }

    #[test]
    fn odometry_round_trips_in_either_byte_order_and_bad_payloads_are_refused() {
        let mut odometry = Odometry {
            header: pose_stamped().header,
            child_frame_id: "v1/base_link".into(),
            ..Odometry::default()
        };
        odometry.pose.covariance.0[35] = 0.25;
        odometry.twist.twist.angular.z = -0.5;
        let bytes = encode(&odometry).unwrap();
        assert_eq!(decode::<Odometry>(&bytes).unwrap(), odometry);
        // Big endian, as another writer may send it.
        let body = re_cdr::to_vec::<_, re_cdr::BigEndian>(&odometry).unwrap();
        let big = [CDR_BE_HEADER.to_vec(), body].concat();
        assert_eq!(decode::<Odometry>(&big).unwrap(), odometry);
        // Padding a DDS writer leaves is fine; more is not.
        let padded = [bytes.clone(), vec![0; 3]].concat();
        assert_eq!(decode::<Odometry>(&padded).unwrap(), odometry);
        assert_eq!(decode::<Odometry>(&[bytes.clone(), vec![0; 8]].concat()), Err(Ros2Error::Trailing(8)));
        assert_eq!(decode::<Odometry>(&bytes[..3]), Err(Ros2Error::Short(3)));
        assert!(matches!(decode::<Odometry>(&bytes[..40]), Err(Ros2Error::Cdr(_))));
        let mut xcdr2 = bytes.clone();
        xcdr2[1] = 0x07;
        assert_eq!(decode::<Odometry>(&xcdr2), Err(Ros2Error::Encapsulation([0x00, 0x07])));
    }

    #[test]
    fn ros_time_splits_seconds_and_clamps_what_it_cannot_hold() {
        assert_eq!(RosTime::from_secs_f64(12.25), RosTime { sec: 12, nanosec: 250_000_000 });
        assert_eq!(RosTime::from_secs_f64(-1.0), RosTime { sec: 0, nanosec: 0 });
        assert_eq!(RosTime::from_secs_f64(f64::NAN), RosTime { sec: 0, nanosec: 0 });
        assert!((RosTime::from_secs_f64(1.999_999_999_9).as_secs_f64() - 2.0).abs() < 2e-9);
    }
}
