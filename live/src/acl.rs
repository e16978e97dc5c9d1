//! Access control (issue 14 item 2): the zenoh ACL every node with
//! `--tls-dir` applies to its remotes, generated for the fleet its
//! certificate directory names, so that a vehicle can publish only its own
//! state, pong, info and liveliness and receive only its own commands and
//! pings, and a stranger holding a valid certificate of the fleet gets no
//! more than its name allows.
//!
//! Identity is the certificate's common name, which zenoh reads off every
//! mutual-TLS (QUIC or TLS) link: `teleop certs` names each certificate
//! after its node, and the directory's `NAME.pem` files are the fleet:
//!
//! | common name            | class    | rights, at the nodes it talks to |
//! |------------------------|----------|----------------------------------|
//! | `relay`, `relay-*`     | relay    | trusted: everything on `teleop/**` |
//! | `ground`, `ground-*`   | ground   | sends commands and pings of any vehicle, its records and its liveliness; receives everything |
//! | `pilot`, `pilot-*`     | pilot    | sends setpoints (teleop's and ROS 2's, `teleop/*/setpoint`); receives everything on its network |
//! | `observer`, `observer-*` | observer | receives everything on its network, sends nothing (`teleop echo`, `teleop list`) |
//! | `vehicle-N`            | vehicle N | sends `teleop/v/N/{state,pong,info,truth}` and the token `teleop/alive/v/N`; receives `teleop/v/N/{cmd,ping}` only |
//!
//! A vehicle's own node accepts only the relay and observers: another
//! vehicle (or anything else the gossip mesh connects) can neither send it
//! anything nor read it. Every other name has no rights at all.
//!
//! zenoh checks each message against the rules of the remote it comes from
//! (ingress) or goes to (egress), on every unicast link of the node holding
//! the rules, in every mode (zenoh 1.10 `net/routing/interceptor`); a
//! denied message is dropped without a word. So every node holds rules,
//! not only the relay: peers mesh directly (zenoh issue #2137). Rule key
//! expressions must include the message's: a ground's subscription to
//! `teleop/v/*/state` is allowed by a rule on `teleop/v/*/state` or
//! `teleop/**`, not by one on `teleop/v/1/state`.

use crate::error::{Context, LiveError, Result};
use crate::session::NodeRole;
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::path::Path;
use teleop_protocol::keys::{self, Ros2Topic, Topic};
use teleop_protocol::VehicleId;

/// The common name a vehicle's certificate must carry: `vehicle-{id}`.
pub fn vehicle_common_name(id: VehicleId) -> String {
    format!("vehicle-{id}")
}

/// What a common name is, by the naming of the table in the module docs.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub enum Identity {
    Relay,
    Ground,
    Pilot,
    Observer,
    Vehicle(VehicleId),
}

impl Identity {
    /// `None` for a name with no rights (`vehicle` without an id, say).
    pub fn of(common_name: &str) -> Option<Identity> {
        let class = |prefix: &str| common_name == prefix || common_name.starts_with(&format!("{prefix}-"));
        if let Some(id) = common_name.strip_prefix("vehicle-") {
            return keys::parse_vehicle_id(id).map(Identity::Vehicle);
        }
        if class("relay") {
            Some(Identity::Relay)
        } else if class("ground") {
            Some(Identity::Ground)
        } else if class("pilot") {
            Some(Identity::Pilot)
        } else if class("observer") {
            Some(Identity::Observer)
        } else {
            None
        }
    }
}

/// The fleet a certificate directory names: every `NAME.pem` but `ca.pem`,
/// sorted by class.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Fleet {
    pub relays: BTreeSet<String>,
    pub grounds: BTreeSet<String>,
    pub pilots: BTreeSet<String>,
    pub observers: BTreeSet<String>,
    pub vehicles: BTreeSet<VehicleId>,
    /// Names with no rights (reported at start).
    pub unknown: BTreeSet<String>,
}

impl Fleet {
    /// The fleet of these common names.
    pub fn of_names<'a>(names: impl IntoIterator<Item = &'a str>) -> Fleet {
        let mut fleet = Fleet::default();
        for name in names {
            match Identity::of(name) {
                Some(Identity::Relay) => fleet.relays.insert(name.to_string()),
                Some(Identity::Ground) => fleet.grounds.insert(name.to_string()),
                Some(Identity::Pilot) => fleet.pilots.insert(name.to_string()),
                Some(Identity::Observer) => fleet.observers.insert(name.to_string()),
                Some(Identity::Vehicle(id)) => fleet.vehicles.insert(id),
                None => fleet.unknown.insert(name.to_string()),
            };
        }
        fleet
    }

    /// The fleet of a `teleop certs` directory (its `NAME.pem` files).
    pub fn in_dir(dir: &Path) -> Result<Fleet> {
        let entries = std::fs::read_dir(dir).with_context(|| {
            format!("access control: reading the certificate directory {}", dir.display())
        })?;
        let mut names = Vec::new();
        for entry in entries {
            let entry = entry.with_context(|| format!("access control: reading {}", dir.display()))?;
            let file_name = entry.file_name();
            let Some(name) = file_name.to_str().and_then(|n| n.strip_suffix(".pem")) else { continue };
            if name != "ca" {
                names.push(name.to_string());
            }
        }
        Ok(Fleet::of_names(names.iter().map(String::as_str)))
    }
}

/// Every message kind zenoh 1.10's ACL knows.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

/// Declarations and liveliness queries, in both directions: what lets a
/// remote's publishers find this node's subscribers and `teleop list` see
/// tokens. They carry no data; the puts and tokens below are what count.
const DECLARATIONS: [&str; 4] =
    ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "reply"];

fn rule(id: &str, flow: &str, messages: &[&str], key_exprs: &[String]) -> Value {
    json!({ "id": id, "permission": "allow", "flows": [flow], "messages": messages, "key_exprs": key_exprs })
}

fn everything() -> Vec<String> {
    vec![format!("{}/**", keys::ROOT)]
}

/// The rules, subjects and policies being built.
#[derive(Default)]
struct Builder {
    rules: Vec<Value>,
    subjects: Vec<Value>,
    policies: Vec<Value>,
}

impl Builder {
    /// A subject with these common names and these rules (skipped when no
    /// certificate has such a name: zenoh refuses an empty subject).
    fn grant(&mut self, subject: &str, names: &[String], rules: Vec<Value>) {
        if names.is_empty() {
            return;
        }
        let mut ids = Vec::new();
        for (n, mut rule) in rules.into_iter().enumerate() {
            let id = format!("{subject}_{n}");
            rule["id"] = json!(id);
            ids.push(id);
            self.rules.push(rule);
        }
        self.subjects.push(json!({ "id": subject, "cert_common_names": names }));
        self.policies.push(json!({ "id": subject, "rules": ids, "subjects": [subject] }));
    }

    fn finish(self) -> Value {
        json!({
            "enabled": true,
            "default_permission": "deny",
            "rules": self.rules,
            "subjects": self.subjects,
            "policies": self.policies,
        })
    }
}

/// Full rights on `teleop/**`.
fn trusted() -> Vec<Value> {
    vec![rule("", "ingress", &ALL_MESSAGES, &everything()), rule("", "egress", &ALL_MESSAGES, &everything())]
}

/// Receives everything, sends only declarations.
fn reader() -> Vec<Value> {
    vec![
        rule("", "egress", &["put", "liveliness_token"], &everything()),
        rule("", "egress", &DECLARATIONS, &everything()),
        rule("", "ingress", &DECLARATIONS, &everything()),
    ]
}

fn ground_rights() -> Vec<Value> {
    let mut rules = reader();
    let sends: Vec<String> =
        [Topic::Cmd, Topic::Ping, Topic::Record].into_iter().map(keys::all_vehicles_key).collect();
    rules.push(rule("", "ingress", &["put"], &sends));
    rules.push(rule("", "ingress", &["liveliness_token"], &[keys::ground_alive_key("**")]));
    rules
}

fn pilot_rights() -> Vec<Value> {
    let mut rules = reader();
    // teleop's signed setpoints and the ROS 2 ones (`ground.ros2`), which
    // carry no signature: this rule is what stands behind them.
    rules.push(rule(
        "",
        "ingress",
        &["put"],
        &[keys::all_vehicles_key(Topic::Setpoint), keys::ros2_all_vehicles_key(Ros2Topic::Setpoint)],
    ));
    rules
}

/// Vehicle `id`, at the relay: its own keys only, both ways.
fn vehicle_rights(id: VehicleId) -> Vec<Value> {
    let own =
        |topics: &[Topic]| -> Vec<String> { topics.iter().map(|t| keys::vehicle_key(id, *t)).collect() };
    let sends = own(&[Topic::State, Topic::Pong, Topic::Info, Topic::Truth]);
    let receives = own(&[Topic::Cmd, Topic::Ping]);
    let alive = format!("{}/alive/**", keys::ROOT);
    vec![
        rule("", "ingress", &["put"], &sends),
        rule("", "ingress", &["liveliness_token"], &[keys::vehicle_alive_key(id)]),
        rule("", "ingress", &["declare_subscriber"], &receives),
        rule("", "ingress", &["declare_liveliness_subscriber", "liveliness_query"], &[alive]),
        rule("", "egress", &["put"], &receives),
        rule("", "egress", &DECLARATIONS, &everything()),
        // The relay's own token only: not the other vehicles'.
        rule("", "egress", &["liveliness_token"], &[keys::netsim_alive_key("**")]),
    ]
}

/// The `access_control` section for a node of `role` in `fleet` (module
/// docs). `own_name` is the node's own certificate: a vehicle's must be
/// `vehicle-{id}`, or the relay would not know it.
pub fn access_control(role: NodeRole, own_name: &str, fleet: &Fleet) -> Result<Value> {
    if let NodeRole::Vehicle(id) = role {
        if Identity::of(own_name) != Some(Identity::Vehicle(id)) {
            return Err(LiveError::refused(format!(
                "access control: vehicle {id} presents the certificate `{own_name}`, but the fleet knows \
                 vehicle {id} by `{}`: make it with `teleop certs DIR --node {}` and pass --tls-name {}",
                vehicle_common_name(id),
                vehicle_common_name(id),
                vehicle_common_name(id)
            )));
        }
    }
    let list = |set: &BTreeSet<String>| set.iter().cloned().collect::<Vec<_>>();
    let mut acl = Builder::default();
    acl.grant("relay", &list(&fleet.relays), trusted());
    acl.grant("observer", &list(&fleet.observers), reader());
    let ground_network = |acl: &mut Builder| {
        acl.grant("ground", &list(&fleet.grounds), ground_rights());
        acl.grant("pilot", &list(&fleet.pilots), pilot_rights());
    };
    let vehicle_network = |acl: &mut Builder| {
        for id in &fleet.vehicles {
            acl.grant(&format!("vehicle_{id}"), &[vehicle_common_name(*id)], vehicle_rights(*id));
        }
    };
    match role {
        NodeRole::NetsimVehicleSide => vehicle_network(&mut acl),
        NodeRole::NetsimGroundSide | NodeRole::Ground => ground_network(&mut acl),
        // `teleop echo` and `list` may join either network.
        NodeRole::Observer => {
            ground_network(&mut acl);
            vehicle_network(&mut acl);
        }
        NodeRole::Pilot => {
            acl.grant("ground", &list(&fleet.grounds), trusted());
        }
        // Only the relay and observers: no other vehicle, no ground directly.
        NodeRole::Vehicle(_) => {}
    }
    Ok(acl.finish())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_sort_into_classes_and_nameless_vehicles_have_no_rights() {
        let fleet = Fleet::of_names([
            "relay",
            "ground",
            "ground-b",
            "pilot",
            "observer",
            "vehicle-1",
            "vehicle-12",
            "vehicle",
            "vehicle-01",
            "bob",
        ]);
        assert_eq!(fleet.vehicles, BTreeSet::from([1, 12]));
        assert_eq!(fleet.grounds.len(), 2);
        assert_eq!(fleet.unknown, BTreeSet::from(["vehicle".into(), "vehicle-01".into(), "bob".into()]));
    }

    #[test]
    fn a_vehicle_must_present_its_own_name() {
        let fleet = Fleet::of_names(["relay", "vehicle-1"]);
        assert!(access_control(NodeRole::Vehicle(1), "vehicle-1", &fleet).is_ok());
        for wrong in ["vehicle", "vehicle-2", "ground"] {
            let error = access_control(NodeRole::Vehicle(1), wrong, &fleet).unwrap_err().to_string();
            assert!(error.contains("vehicle-1") && error.contains(wrong), "{error}");
        }
    }

    #[test]
    fn the_relay_gives_each_vehicle_its_own_keys_only() {
        let fleet = Fleet::of_names(["relay", "vehicle-1", "vehicle-2"]);
        let acl = access_control(NodeRole::NetsimVehicleSide, "relay", &fleet).unwrap();
        assert_eq!(acl["default_permission"], "deny");
        let rules = acl["rules"].as_array().unwrap();
        let policy = |subject: &str| -> Vec<&Value> {
            let policy = acl["policies"].as_array().unwrap().iter().find(|p| p["id"] == subject).unwrap();
            let ids = policy["rules"].as_array().unwrap();
            rules.iter().filter(|r| ids.contains(&r["id"])).collect()
        };
        let keys_of = |rules: &[&Value], flow: &str, message: &str| -> Vec<String> {
            rules
                .iter()
                .filter(|r| {
                    r["flows"][0] == flow && r["messages"].as_array().unwrap().contains(&json!(message))
                })
                .flat_map(|r| {
                    r["key_exprs"].as_array().unwrap().iter().map(|k| k.as_str().unwrap().to_string())
                })
                .collect()
        };
        let v1 = policy("vehicle_1");
        assert_eq!(keys_of(&v1, "egress", "put"), ["teleop/v/1/cmd", "teleop/v/1/ping"]);
        let sends = keys_of(&v1, "ingress", "put");
        assert!(sends.contains(&"teleop/v/1/state".to_string()));
        assert!(sends.iter().all(|k| k.starts_with("teleop/v/1/")), "{sends:?}");
        assert_eq!(keys_of(&v1, "ingress", "liveliness_token"), ["teleop/alive/v/1"]);
        // Subjects are exact common names.
        let subject = acl["subjects"].as_array().unwrap().iter().find(|s| s["id"] == "vehicle_2").unwrap();
        assert_eq!(subject["cert_common_names"], json!(["vehicle-2"]));
        // No ground on the vehicle side.
        assert!(acl["subjects"].as_array().unwrap().iter().all(|s| s["id"] != "ground"));
    }

    /// zenoh itself accepts what is generated (a malformed section fails
    /// `zenoh::Config` or the session's start).
    #[test]
    fn zenoh_accepts_the_generated_sections() {
        let fleet = Fleet::of_names(["relay", "ground", "pilot", "observer", "vehicle-1", "vehicle-2"]);
        for (role, name) in [
            (NodeRole::NetsimVehicleSide, "relay"),
            (NodeRole::NetsimGroundSide, "relay"),
            (NodeRole::Ground, "ground"),
            (NodeRole::Pilot, "pilot"),
            (NodeRole::Observer, "observer"),
            (NodeRole::Vehicle(2), "vehicle-2"),
        ] {
            let acl = access_control(role, name, &fleet).unwrap();
            let mut config = zenoh::Config::default();
            config
                .insert_json5("access_control", &acl.to_string())
                .unwrap_or_else(|e| panic!("{role:?}: {e}"));
        }
    }
}
