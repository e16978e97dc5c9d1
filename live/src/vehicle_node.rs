//! The vehicle node (issue 7): the sans-I/O `VehicleCore` driven by the wall
//! clock over zenoh. Subscribes to its command and ping keys, publishes its
//! state, pongs and info, and announces itself with a liveliness token.

use crate::auth::{LinkAuth, RejectionCounts, VEHICLE_LINK_ID};
use crate::error::{LiveError, Result};
use crate::mavlink_link::live_plant;
use crate::relay::declare_link_publisher;
use crate::telemetry::{declare_telemetry_publisher, truth_message, unix_time_of, VehicleSample};
use crate::LiveClock;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use teleop_protocol::keys::{self, Direction, Topic};
use teleop_protocol::{GroundToVehicle, KeyRing, Message, Time, VehicleCounters, VehicleMode};
use teleop_vehicle::{RigidBodyState, VehicleConfig, VehicleCore, Wrench};
use tokio::sync::watch;
use zenoh::Session;

/// Period of the node's loop: the motor loop catches up whole plant steps
/// on each wake-up, so this bounds latency, not the plant rate.
const LOOP_PERIOD: Duration = Duration::from_millis(1);
/// Most packets taken from one subscription per loop: a flood cannot stall
/// the motor loop (the rest wait for the next wake-up or are dropped by zenoh).
const MAX_PACKETS_PER_LOOP: usize = 256;
/// Period of the info message (late grounds learn the vehicle from it).
const INFO_PERIOD: Time = Time::from_millis(1000);

/// What a vehicle node shares with an in-process observer.
#[derive(Debug, Clone, Default)]
pub struct VehicleSnapshot {
    /// True time of the snapshot (the run's clock).
    pub now: Time,
    pub truth: Option<RigidBodyState>,
    pub applied: Wrench,
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: Option<VehicleMode>,
    pub stats: VehicleCounters,
    pub rejected: RejectionCounts,
}

/// One vehicle node.
pub struct VehicleNode {
    pub id: u32,
    pub config: VehicleConfig,
    pub seed: u64,
    /// `None`: insecure.
    pub key: Option<KeyRing>,
}

impl VehicleNode {
    /// Runs until `cancel` turns true. The plant starts at the first loop
    /// after `clock` starts; `snapshot`, if given, is refreshed every loop.
    pub async fn run(
        self,
        session: Session,
        clock: LiveClock,
        snapshot: Option<Arc<Mutex<VehicleSnapshot>>>,
        cancel: watch::Receiver<bool>,
    ) -> Result<VehicleSnapshot> {
        self.run_with_telemetry(session, clock, snapshot, None, cancel).await
    }

    /// [`VehicleNode::run`], also publishing the simulation truth
    /// ([`Topic::Truth`], signed like everything else) `telemetry_hz` times a
    /// second, for an observer in another process (`teleop run --spawn`).
    /// Plants without a truth (MAVLink) publish none.
    pub async fn run_with_telemetry(
        self,
        session: Session,
        clock: LiveClock,
        snapshot: Option<Arc<Mutex<VehicleSnapshot>>>,
        telemetry_hz: Option<f64>,
        mut cancel: watch::Receiver<bool>,
    ) -> Result<VehicleSnapshot> {
        let id = self.id;
        // The plant the configuration names: simulated, the PX4 emulator, or
        // a real autopilot over MAVLink.
        let plant = live_plant(&self.config, self.seed)?;
        let mut core = VehicleCore::new(id, &self.config, plant)?;
        let sim_clock = self.config.clock;
        let mut auth = LinkAuth::new(self.key, VEHICLE_LINK_ID);
        let zerr = |what: &str, e: zenoh::Error| LiveError::refused(format!("vehicle {id}: {what}: {e}"));
        let cmd_sub = session
            .declare_subscriber(keys::vehicle_key(id, Topic::Cmd))
            .await
            .map_err(|e| zerr("subscribing to commands", e))?;
        let ping_sub = session
            .declare_subscriber(keys::vehicle_key(id, Topic::Ping))
            .await
            .map_err(|e| zerr("subscribing to pings", e))?;
        let state_pub =
            declare_link_publisher(&session, keys::vehicle_key(id, Topic::State), Direction::Backward)
                .await
                .map_err(|e| zerr("declaring the state publisher", e))?;
        let pong_pub =
            declare_link_publisher(&session, keys::vehicle_key(id, Topic::Pong), Direction::Backward)
                .await
                .map_err(|e| zerr("declaring the pong publisher", e))?;
        let info_pub =
            declare_link_publisher(&session, keys::vehicle_key(id, Topic::Info), Direction::Backward)
                .await
                .map_err(|e| zerr("declaring the info publisher", e))?;
        let _alive = session
            .liveliness()
            .declare_token(keys::vehicle_alive_key(id))
            .await
            .map_err(|e| zerr("declaring the liveliness token", e))?;
        let telemetry_period =
            telemetry_hz.filter(|hz| hz.is_finite() && *hz > 0.0).map(|hz| Time::from_secs_f64(1.0 / hz));
        let truth_pub = match telemetry_period {
            Some(_) => Some(
                declare_telemetry_publisher(&session, keys::vehicle_key(id, Topic::Truth))
                    .await
                    .map_err(|e| zerr("declaring the truth publisher", e))?,
            ),
            None => None,
        };
        tracing::info!(vehicle = id, telemetry_hz, "vehicle node up");

        let start = clock.started().await;
        let start_unix = unix_time_of(start);
        let mut next_truth = Time::ZERO;
        // Shared: a fleet simulator's nodes wake on one timing thread.
        let mut ticker = crate::clock::Ticker::shared(LOOP_PERIOD);
        let mut next_info = Time::ZERO;
        let mut last_mode = None;
        let mut latest = VehicleSnapshot::default();
        while ticker.tick_unless_cancelled(&mut cancel).await {
            let now = LiveClock::since(start);
            let now_vehicle = sim_clock.vehicle_from_true(now);
            // Commands and pings, each subscriber's share bounded per loop,
            // handled by the core in one exhaustive match (`on_message`).
            let samples =
                cmd_sub.drain().take(MAX_PACKETS_PER_LOOP).chain(ping_sub.drain().take(MAX_PACKETS_PER_LOOP));
            for sample in samples {
                let Some((to, message)) = auth.decode_as::<GroundToVehicle>(&sample.payload().to_bytes())
                else {
                    continue;
                };
                if to != id {
                    auth.rejected.malformed += 1;
                    continue;
                }
                // A ping's receive stamp is taken as late as possible.
                let now_vehicle = match message {
                    GroundToVehicle::Command(_) => now_vehicle,
                    GroundToVehicle::Ping(_) => sim_clock.vehicle_from_true(LiveClock::since(start)),
                };
                if let Some(pong) = core.on_message(now_vehicle, &message) {
                    if let Ok(bytes) = auth.encode(id, Message::Pong(pong)) {
                        publish(&pong_pub, bytes, id, "pong").await;
                    }
                }
            }
            for state in core.tick(now_vehicle) {
                if let Ok(bytes) = auth.encode(id, Message::State(state)) {
                    publish(&state_pub, bytes, id, "state").await;
                }
            }
            if now >= next_info {
                if let Ok(bytes) = auth.encode(id, Message::Info(core.info())) {
                    publish(&info_pub, bytes, id, "info").await;
                }
                next_info = now + INFO_PERIOD;
            }
            let mode = core.mode();
            if last_mode != Some(mode) {
                tracing::info!(vehicle = id, from = ?last_mode, to = ?mode, t_s = now.as_secs_f64(), "vehicle mode change");
                last_mode = Some(mode);
            }
            latest = VehicleSnapshot {
                now,
                truth: core.truth(),
                applied: core.applied_wrench(),
                motor_speeds_rad_s: core.motor_speeds_rad_s(),
                mode: Some(mode),
                stats: core.stats(),
                rejected: auth.rejected,
            };
            if let (Some(period), Some(publisher), Some(truth)) =
                (telemetry_period, &truth_pub, &latest.truth)
            {
                if now >= next_truth {
                    let message = truth_message(&VehicleSample {
                        sample_time_unix: start_unix + now,
                        truth,
                        applied: &latest.applied,
                        motor_speeds_rad_s: latest.motor_speeds_rad_s,
                        mode,
                        stats: &latest.stats,
                        rejected: latest.rejected.total(),
                    });
                    if let Ok(bytes) = auth.encode(id, Message::Truth(message)) {
                        publish(publisher, bytes, id, "truth").await;
                    }
                    // Catch up without bursts after a stall.
                    next_truth = (next_truth + period).max(now);
                }
            }
            if let Some(shared) = &snapshot {
                if let Ok(mut s) = shared.lock() {
                    *s = latest.clone();
                }
            }
        }
        tracing::info!(vehicle = id, rejected = auth.rejected.total(), "vehicle node down");
        Ok(latest)
    }
}

/// Publishes one packet; a failure is logged, not fatal (the link may drop
/// packets anyway; the failsafe covers a lasting loss).
async fn publish(publisher: &zenoh::pubsub::Publisher<'_>, bytes: &[u8], id: u32, what: &str) {
    if let Err(error) = publisher.put(bytes.to_vec()).await {
        tracing::warn!(vehicle = id, what, %error, "publish failed");
    }
}
