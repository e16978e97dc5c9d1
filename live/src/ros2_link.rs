//! The ground's ROS 2 topics on its zenoh session (`[ground.ros2]`, issue
//! 17): the sans-I/O [`Ros2Bridge`] stepped once per ground loop, its
//! messages published on their zenoh-bridge-ros2dds keys, and the setpoint
//! samples handed back to it.

use crate::error::{LiveError, Result};
use std::collections::BTreeMap;
use teleop_ground::ros2::{Ros2Bridge, Ros2Config, Ros2Stats};
use teleop_ground::station::StationCore;
use teleop_protocol::keys::{self, Ros2Topic};
use teleop_protocol::Time;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::Session;

/// Most setpoint samples read per loop (bounds the work a flood can ask).
const MAX_SETPOINTS_PER_LOOP: usize = 64;

pub struct Ros2Link {
    bridge: Ros2Bridge,
    publishers: BTreeMap<String, Publisher<'static>>,
    setpoints: Option<Subscriber<FifoChannelHandler<Sample>>>,
}

impl Ros2Link {
    /// Subscribes to the setpoint topics when `config.accept_setpoints`,
    /// which needs `peers_authenticated` (the session's mutual TLS: a ROS
    /// message carries no signature). `unix_at_zero`: the Unix time at
    /// ground time 0, for the stamps.
    pub async fn open(
        session: &Session,
        config: &Ros2Config,
        unix_at_zero: Time,
        peers_authenticated: bool,
    ) -> Result<Ros2Link> {
        let setpoints = if config.accept_setpoints {
            if !peers_authenticated {
                return Err(LiveError::refused(
                    "ground.ros2.accept_setpoints needs mutual TLS (--tls-dir): a ROS 2 setpoint carries no \
                     signature, so without it anyone who reaches the ground's zenoh network could move the \
                     fleet; with it only a `pilot` certificate of the fleet may publish one"
                        .to_string(),
                ));
            }
            let key = keys::ros2_all_vehicles_key(Ros2Topic::Setpoint);
            Some(session.declare_subscriber(key).await.map_err(|e| {
                LiveError::refused(format!("ground: subscribing to the ROS 2 setpoints: {e}"))
            })?)
        } else {
            None
        };
        tracing::info!(rate_hz = config.rate_hz, setpoints = config.accept_setpoints, "ROS 2 topics on");
        Ok(Ros2Link {
            bridge: Ros2Bridge::new(config.clone(), unix_at_zero),
            publishers: BTreeMap::new(),
            setpoints,
        })
    }

    pub fn stats(&self) -> Ros2Stats {
        self.bridge.stats()
    }

    /// Hands the setpoints received to `station`, and publishes what is due.
    pub async fn step(&mut self, session: &Session, now: Time, station: &mut StationCore) {
        if let Some(setpoints) = &self.setpoints {
            for sample in setpoints.drain().take(MAX_SETPOINTS_PER_LOOP) {
                let key = sample.key_expr().as_str();
                match self.bridge.on_setpoint(now, key, &sample.payload().to_bytes(), station) {
                    Ok(id) => tracing::info!(vehicle = id, key, "ROS 2 setpoint applied"),
                    Err(refused) => tracing::warn!(key, %refused, "ROS 2 setpoint refused"),
                }
            }
        }
        for message in self.bridge.poll(now, station) {
            let publisher = match self.publishers.entry(message.key.clone()) {
                std::collections::btree_map::Entry::Occupied(entry) => entry.into_mut(),
                std::collections::btree_map::Entry::Vacant(entry) => {
                    // Below the link traffic's priority, and dropped rather
                    // than blocking the loop under congestion: a view.
                    let declared = session
                        .declare_publisher(message.key.clone())
                        .priority(Priority::DataLow)
                        .congestion_control(CongestionControl::Drop)
                        .await;
                    match declared {
                        Ok(publisher) => entry.insert(publisher),
                        Err(error) => {
                            tracing::warn!(key = message.key, %error, "ROS 2 publisher not declared");
                            continue;
                        }
                    }
                }
            };
            if let Err(error) = publisher.put(message.payload).await {
                tracing::debug!(key = message.key, %error, "ROS 2 publish failed");
            }
        }
    }
}
