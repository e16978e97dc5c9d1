//! Live nodes in-process (issue 16): a vehicle node on a real zenoh session,
//! fed genuine, correctly signed packets of the wrong direction on its own
//! command and ping keys, refuses and counts every one (`wrong_direction`),
//! and nothing it refuses reaches its core: it stays disarmed, rotors still.
//! Spawned processes could not show the node's own counters; here the test
//! holds the node's final snapshot.

use std::time::Duration;
use teleop_live::auth::{random_key, LinkAuth, GROUND_LINK_ID, VEHICLE_LINK_ID};
use teleop_live::session::{free_loopback_port, loopback_endpoint, open_session_with, SessionConfig};
use teleop_live::vehicle_node::VehicleNode;
use teleop_live::LiveClock;
use teleop_protocol::keys::{vehicle_key, Topic};
use teleop_protocol::{KeyRing, Message, Pong, Time, VehicleMode};
use teleop_vehicle::VehicleConfig;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_vehicle_node_counts_genuine_packets_of_the_wrong_direction_and_ignores_them() {
    let endpoint = loopback_endpoint(free_loopback_port().unwrap());
    let vehicle_session = open_session_with(&SessionConfig::listening(&endpoint)).await.unwrap();
    let ground_session = open_session_with(&SessionConfig::connecting(&endpoint)).await.unwrap();
    let fleet = KeyRing::Fleet(random_key().unwrap());
    let id = 4;
    let own = KeyRing::Vehicle { id, key: fleet.vehicle_key(id).unwrap() };
    let config = VehicleConfig { ground_plane: true, ..VehicleConfig::default() };
    let node = VehicleNode { id, config, seed: 1, key: Some(own) };
    let (cancel_tx, cancel) = tokio::sync::watch::channel(false);
    let task = tokio::spawn(node.run(vehicle_session, LiveClock::starting_now(), None, cancel));
    // Up and subscribed before any stream opens: a stream whose first
    // packet is signed before the node started is refused for that reason
    // (and would be counted apart from the wrong direction).
    tokio::time::sleep(Duration::from_millis(1000)).await;

    // A pong, signed by a holder of the vehicle's key in the vehicle's own
    // role: authentic, but pongs travel to grounds, not to vehicles.
    let mut vehicle_signer = LinkAuth::new(Some(fleet.clone()), VEHICLE_LINK_ID);
    // And a ground-signed ping, to show the keys do reach the node.
    let mut ground_signer = LinkAuth::new(Some(fleet), GROUND_LINK_ID);
    let cmd_key = vehicle_key(id, Topic::Cmd);
    let ping_key = vehicle_key(id, Topic::Ping);
    let pong_sub = ground_session.declare_subscriber(vehicle_key(id, Topic::Pong)).await.unwrap();
    let sent = 40;
    for seq in 1..=sent {
        let pong = Message::Pong(Pong {
            seq,
            sent_ground: Time::from_millis(seq as i64),
            received_vehicle: Time::from_millis(seq as i64 + 1),
            sent_vehicle: Time::from_millis(seq as i64 + 2),
        });
        let bytes = vehicle_signer.encode(id, pong).unwrap().to_vec();
        let key = if seq % 2 == 0 { &cmd_key } else { &ping_key };
        ground_session.put(key, bytes).await.unwrap();
        let ping = Message::Ping(teleop_protocol::Ping { seq, sent_ground: Time::from_millis(seq as i64) });
        ground_session.put(&ping_key, ground_signer.encode(id, ping).unwrap().to_vec()).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The genuine pings were answered: the route was up and the node read
    // its keys (otherwise the refusals below would prove nothing).
    let mut answered = 0;
    while tokio::time::timeout(Duration::from_millis(500), pong_sub.recv_async()).await.is_ok() {
        answered += 1;
    }
    cancel_tx.send(true).unwrap();
    let last = task.await.unwrap().unwrap();
    assert!(answered >= sent / 2, "only {answered} of {sent} pings answered");
    // Every wrong-direction packet that arrived was refused as such (zenoh
    // may drop a few puts under load: at most a tenth allowed).
    let refused = last.rejected.wrong_direction;
    assert!(refused >= sent * 9 / 10 && refused <= sent, "{refused} of {sent} refused: {:?}", last.rejected);
    assert_eq!(last.rejected.total(), refused, "nothing else was refused: {:?}", last.rejected);
    assert_eq!(last.stats.cmd_received, 0, "a refused packet reached the core");
    assert_eq!(last.mode, Some(VehicleMode::Disarmed));
    assert_eq!(last.motor_speeds_rad_s, [0.0; 4]);
}
