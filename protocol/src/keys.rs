//! Key expressions: the one place that spells them (SPEC section 8).
//!
//! Every node uses the same keys; the netsim relay sits between a ground-side
//! and a vehicle-side zenoh network and republishes the same key on the other
//! side, so no key carries a "side". [`Topic::direction`] says which way each
//! topic crosses the relay.

use crate::messages::VehicleId;

/// Root of every key expression.
pub const ROOT: &str = "teleop";

/// What a per-vehicle key carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Topic {
    /// Vehicle state samples (vehicle to ground).
    State,
    /// Thrust/torque commands (ground to vehicle).
    Cmd,
    /// The vehicle's info message (vehicle to ground).
    Info,
    /// Clock probes (ground to vehicle).
    Ping,
    /// Clock probe answers (vehicle to ground).
    Pong,
    /// Pilot setpoints (pilot to ground; never crosses the vehicle link).
    Setpoint,
    /// Link statistics published about this vehicle's link.
    Stats,
    /// A simulated vehicle's ground truth, for an observer on the vehicle
    /// network (`teleop run --spawn`); never crosses the link.
    Truth,
    /// The ground's record of each control tick, for an observer on the
    /// ground network; never crosses the link.
    Record,
}

/// Which way a topic crosses the ground-vehicle link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// Ground to vehicle: the forward link (`tau_f`).
    Forward,
    /// Vehicle to ground: the backward link (`tau_b`).
    Backward,
    /// Stays on one side.
    Local,
}

impl Topic {
    pub const ALL: [Topic; 9] = [
        Topic::State,
        Topic::Cmd,
        Topic::Info,
        Topic::Ping,
        Topic::Pong,
        Topic::Setpoint,
        Topic::Stats,
        Topic::Truth,
        Topic::Record,
    ];

    /// The last key segment.
    pub fn segment(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Cmd => "cmd",
            Topic::Info => "info",
            Topic::Ping => "ping",
            Topic::Pong => "pong",
            Topic::Setpoint => "setpoint",
            Topic::Stats => "stats",
            Topic::Truth => "truth",
            Topic::Record => "record",
        }
    }

    pub fn direction(self) -> Direction {
        match self {
            Topic::Cmd | Topic::Ping => Direction::Forward,
            Topic::State | Topic::Info | Topic::Pong => Direction::Backward,
            Topic::Setpoint | Topic::Stats | Topic::Truth | Topic::Record => Direction::Local,
        }
    }

    fn from_segment(segment: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.segment() == segment)
    }
}

/// `teleop/v/{id}/{topic}`.
pub fn vehicle_key(id: VehicleId, topic: Topic) -> String {
    format!("{ROOT}/v/{id}/{}", topic.segment())
}

/// `teleop/v/*/{topic}`: that topic for every vehicle.
pub fn all_vehicles_key(topic: Topic) -> String {
    format!("{ROOT}/v/*/{}", topic.segment())
}

/// Every per-vehicle key crossing the link in `direction`, as one
/// subscription per topic.
pub fn keys_in_direction(direction: Direction) -> Vec<String> {
    Topic::ALL.into_iter().filter(|t| t.direction() == direction).map(all_vehicles_key).collect()
}

/// The id and topic of a per-vehicle key, `None` for anything else.
pub fn parse_vehicle_key(key: &str) -> Option<(VehicleId, Topic)> {
    let mut parts = key.split('/');
    let (root, v, id, topic) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    if root != ROOT || v != "v" || parts.next().is_some() {
        return None;
    }
    Some((parse_vehicle_id(id)?, Topic::from_segment(topic)?))
}

/// Liveliness token of a vehicle: `teleop/alive/v/{id}`.
pub fn vehicle_alive_key(id: VehicleId) -> String {
    format!("{ROOT}/alive/v/{id}")
}

/// Liveliness tokens of every vehicle.
pub fn all_vehicles_alive_key() -> String {
    format!("{ROOT}/alive/v/*")
}

/// The id of a vehicle liveliness key.
pub fn parse_vehicle_alive_key(key: &str) -> Option<VehicleId> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix("/alive/v/")?;
    parse_vehicle_id(rest)
}

/// Liveliness token of a ground station: `teleop/alive/ground/{name}`.
pub fn ground_alive_key(name: &str) -> String {
    format!("{ROOT}/alive/ground/{name}")
}

/// Liveliness token of a netsim relay, on both its sides:
/// `teleop/alive/netsim/{name}`.
pub fn netsim_alive_key(name: &str) -> String {
    format!("{ROOT}/alive/netsim/{name}")
}

/// Every liveliness token teleop declares (vehicles, grounds, relays).
pub fn all_alive_key() -> String {
    format!("{ROOT}/alive/**")
}

/// Who a liveliness token stands for.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Alive {
    Vehicle(VehicleId),
    Ground(String),
    Relay(String),
}

/// The node a liveliness key names, if it is one of teleop's.
pub fn parse_alive_key(key: &str) -> Option<Alive> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix("/alive/")?;
    let chunk = |name: &str| (!name.is_empty() && !name.contains('/')).then(|| name.to_string());
    if let Some(id) = rest.strip_prefix("v/") {
        return parse_vehicle_id(id).map(Alive::Vehicle);
    }
    if let Some(name) = rest.strip_prefix("ground/") {
        return chunk(name).map(Alive::Ground);
    }
    chunk(rest.strip_prefix("netsim/")?).map(Alive::Relay)
}

/// Statistics published by a netsim relay: `teleop/netsim/{name}/stats`.
pub fn netsim_stats_key(name: &str) -> String {
    format!("{ROOT}/netsim/{name}/stats")
}

/// The ROS 2 topics of a vehicle (issue 17, [`crate::ros2`]): each is a
/// ROS topic `/teleop/v{id}/{suffix}`, on zenoh the key without its
/// leading `/` (zenoh-bridge-ros2dds's mapping). They sit beside teleop's
/// own `teleop/v/{id}/...` keys and never cross the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Ros2Topic {
    /// `nav_msgs/msg/Odometry`: the latest state measured (ground to ROS).
    Odometry,
    /// `nav_msgs/msg/Odometry`: the prediction at its apply time.
    PredictedOdometry,
    /// `geometry_msgs/msg/PoseStamped`: the reference being flown.
    Reference,
    /// `geometry_msgs/msg/PoseStamped`: a position setpoint (ROS to ground).
    Setpoint,
}

impl Ros2Topic {
    pub const ALL: [Ros2Topic; 4] =
        [Ros2Topic::Odometry, Ros2Topic::PredictedOdometry, Ros2Topic::Reference, Ros2Topic::Setpoint];

    /// The topic's name after the vehicle's namespace.
    pub fn suffix(self) -> &'static str {
        match self {
            Ros2Topic::Odometry => "odometry",
            Ros2Topic::PredictedOdometry => "odometry/predicted",
            Ros2Topic::Reference => "reference",
            Ros2Topic::Setpoint => "setpoint",
        }
    }

    /// The ROS 2 message type it carries.
    pub fn type_name(self) -> &'static str {
        match self {
            Ros2Topic::Odometry | Ros2Topic::PredictedOdometry => "nav_msgs/msg/Odometry",
            Ros2Topic::Reference | Ros2Topic::Setpoint => "geometry_msgs/msg/PoseStamped",
        }
    }
}

/// The ROS 2 topic name: `/teleop/v{id}/{suffix}`.
pub fn ros2_topic(id: VehicleId, topic: Ros2Topic) -> String {
    format!("/{}", ros2_key(id, topic))
}

/// The zenoh key of a ROS 2 topic: `teleop/v{id}/{suffix}`.
pub fn ros2_key(id: VehicleId, topic: Ros2Topic) -> String {
    format!("{ROOT}/v{id}/{}", topic.suffix())
}

/// That ROS 2 topic for every vehicle: `teleop/*/{suffix}`.
pub fn ros2_all_vehicles_key(topic: Ros2Topic) -> String {
    format!("{ROOT}/*/{}", topic.suffix())
}

/// The vehicle and topic of a ROS 2 key, `None` for anything else.
pub fn parse_ros2_key(key: &str) -> Option<(VehicleId, Ros2Topic)> {
    let rest = key.strip_prefix(ROOT)?.strip_prefix("/v")?;
    let (id, suffix) = rest.split_once('/')?;
    let topic = Ros2Topic::ALL.into_iter().find(|t| t.suffix() == suffix)?;
    Some((parse_vehicle_id(id)?, topic))
}

/// A vehicle id as keys and names write it: decimal only, no sign, no
/// leading zeros (so each id has one key).
pub fn parse_vehicle_id(text: &str) -> Option<VehicleId> {
    if text.is_empty()
        || (text.len() > 1 && text.starts_with('0'))
        || !text.bytes().all(|b| b.is_ascii_digit())
    {
        return None;
    }
    text.parse().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ros2_keys_are_the_topic_names_without_their_slash_and_parse_back() {
        assert_eq!(ros2_topic(3, Ros2Topic::Odometry), "/teleop/v3/odometry");
        assert_eq!(ros2_key(3, Ros2Topic::PredictedOdometry), "teleop/v3/odometry/predicted");
        assert_eq!(ros2_all_vehicles_key(Ros2Topic::Setpoint), "teleop/*/setpoint");
        for id in [1, 42, VehicleId::MAX] {
            for topic in Ros2Topic::ALL {
                assert_eq!(parse_ros2_key(&ros2_key(id, topic)), Some((id, topic)));
                // Never one of teleop's own keys, nor the other way round.
                assert_eq!(parse_vehicle_key(&ros2_key(id, topic)), None);
            }
        }
        for bad in [
            "teleop/v/1/setpoint",
            "teleop/v01/setpoint",
            "teleop/v1/odometry/x",
            "teleop/vx/reference",
            "ros/v1/setpoint",
        ] {
            assert_eq!(parse_ros2_key(bad), None, "{bad}");
        }
    }

    #[test]
    fn alive_keys_name_their_node_and_nothing_else_parses() {
        assert_eq!(parse_alive_key(&vehicle_alive_key(7)), Some(Alive::Vehicle(7)));
        assert_eq!(parse_alive_key(&ground_alive_key("42")), Some(Alive::Ground("42".into())));
        assert_eq!(parse_alive_key(&netsim_alive_key("netsim")), Some(Alive::Relay("netsim".into())));
        for bad in [
            "teleop/alive/v/07",
            "teleop/alive/ground/",
            "teleop/alive/netsim/a/b",
            "other/alive/v/1",
            "teleop/alive/x/1",
        ] {
            assert_eq!(parse_alive_key(bad), None, "{bad}");
        }
    }

    #[test]
    fn every_vehicle_key_parses_back() {
        for topic in Topic::ALL {
            for id in [0, 7, 42, VehicleId::MAX] {
                assert_eq!(parse_vehicle_key(&vehicle_key(id, topic)), Some((id, topic)));
            }
        }
        assert_eq!(vehicle_key(3, Topic::State), "teleop/v/3/state");
        assert_eq!(vehicle_key(3, Topic::Cmd), "teleop/v/3/cmd");
        assert_eq!(parse_vehicle_alive_key(&vehicle_alive_key(12)), Some(12));
    }

    #[test]
    fn foreign_and_malformed_keys_are_refused() {
        for key in [
            "teleop/v/1",
            "teleop/v/1/state/extra",
            "teleop/v/-1/state",
            "teleop/v/01/state",
            "teleop/v/x/state",
            "teleop/v/1/unknown",
            "other/v/1/state",
            "teleop/v//state",
            "teleop/v/99999999999/state",
        ] {
            assert_eq!(parse_vehicle_key(key), None, "{key}");
        }
        assert_eq!(parse_vehicle_alive_key("teleop/alive/v/"), None);
        assert_eq!(parse_vehicle_alive_key("teleop/alive/ground/a"), None);
    }

    #[test]
    fn directions_split_the_link_topics() {
        assert_eq!(keys_in_direction(Direction::Forward), vec!["teleop/v/*/cmd", "teleop/v/*/ping"]);
        assert_eq!(
            keys_in_direction(Direction::Backward),
            vec!["teleop/v/*/state", "teleop/v/*/info", "teleop/v/*/pong"]
        );
        // Observer telemetry stays on its own network (the relay subscribes
        // to the Forward and Backward keys only).
        assert_eq!(vehicle_key(3, Topic::Truth), "teleop/v/3/truth");
        assert_eq!(vehicle_key(3, Topic::Record), "teleop/v/3/record");
        for topic in [Topic::Setpoint, Topic::Stats, Topic::Truth, Topic::Record] {
            assert_eq!(topic.direction(), Direction::Local, "{topic:?}");
            assert!(keys_in_direction(Direction::Local).contains(&all_vehicles_key(topic)));
        }
    }
}
