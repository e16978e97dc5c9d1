//! The ground's MAVLink GCS endpoint on a real link (`[ground.gcs]`): the
//! sans-I/O [`GcsBridge`] over a non-blocking MAVLink transport
//! ([`crate::mavlink_link`]), stepped once per ground loop with the
//! station's view of each vehicle, its requests handed to the station.

use crate::error::{Context, Result};
use crate::mavlink_link::open_transport;
use std::collections::BTreeMap;
use teleop_ground::gcs_config::GcsConfig;
use teleop_ground::station::StationCore;
use teleop_model::frames::euler_zyx_from_world_from_body;
use teleop_model::RigidBodyState;
use teleop_pixhawk::gcs::{GcsBridge, GcsRequest, GcsStats, GcsVehicle};
use teleop_pixhawk::{MavSigningKey, MavTransport};
use teleop_protocol::{PilotRequest, Setpoint, Time, VehicleId};

/// Most bytes read from the GCS per loop (bounds the work a flood can ask).
const MAX_BYTES_PER_LOOP: usize = 1 << 16;

pub struct GcsLink {
    transport: Box<dyn MavTransport>,
    bridge: GcsBridge,
    rx: Vec<u8>,
    tx: Vec<u8>,
    /// Requests the station refused (unknown vehicle, outside the geofence).
    pub refused: u64,
    /// Per vehicle, the first state sequence number seen and the states
    /// received by then: losses count from there (a vehicle up before
    /// the ground has numbered states this ground never could receive).
    first_seen: BTreeMap<VehicleId, (u64, u64)>,
}

impl GcsLink {
    /// Opens `config.connection`, with its signing key if it names one.
    pub fn open(config: &GcsConfig) -> Result<GcsLink> {
        let key = if config.signing_key_path.is_empty() {
            None
        } else {
            let path = std::path::Path::new(&config.signing_key_path);
            Some(MavSigningKey::load(path).context(format!(
                "ground.gcs.signing_key_path: reading the MAVLink signing key {}",
                path.display()
            ))?)
        };
        let transport = open_transport(&config.connection, key.as_ref())
            .context(format!("ground.gcs.connection: opening the GCS link `{}`", config.connection))?;
        tracing::info!(connection = %config.connection, signed = key.is_some(), commands = config.accept_commands, "GCS endpoint open");
        Ok(GcsLink {
            transport,
            bridge: GcsBridge::new(
                config.home_lat_deg,
                config.home_lon_deg,
                config.home_alt_m,
                config.telemetry_rate_hz,
                config.accept_commands,
                key.as_ref(),
            ),
            rx: Vec::new(),
            tx: Vec::new(),
            refused: 0,
            first_seen: BTreeMap::new(),
        })
    }

    pub fn stats(&self) -> GcsStats {
        self.bridge.stats()
    }

    /// Reads what the GCS sent, hands its requests to `station`, and sends
    /// what is due.
    pub fn step(&mut self, now: Time, station: &mut StationCore) {
        let vehicles = self.snapshot(station);
        self.rx.clear();
        self.tx.clear();
        if let Err(error) = self.transport.recv(&mut self.rx, MAX_BYTES_PER_LOOP) {
            tracing::debug!(%error, "GCS link receive failed");
        }
        if !self.rx.is_empty() {
            for request in self.bridge.on_bytes(&self.rx, &vehicles, &mut self.tx) {
                self.apply(now, request, &vehicles, station);
            }
        }
        self.bridge.poll(now, &vehicles, &mut self.tx);
        if !self.tx.is_empty() {
            if let Err(error) = self.transport.send(&self.tx) {
                tracing::debug!(%error, "GCS link send failed");
            }
        }
    }

    fn apply(&mut self, now: Time, request: GcsRequest, vehicles: &[GcsVehicle], station: &mut StationCore) {
        tracing::info!(?request, "GCS request");
        let measured = |id| vehicles.iter().find(|v| v.id == id).and_then(|v| v.measured).map(|(s, _)| s);
        let setpoint = |position_m: [f64; 3], yaw_rad: f64, request: PilotRequest| Setpoint {
            seq: 0,
            position_m,
            yaw_rad,
            request,
        };
        let result = match request {
            GcsRequest::Arm(id) => {
                station.request_arm(id);
                Ok(())
            }
            GcsRequest::Disarm(id) => {
                station.request_disarm(id);
                Ok(())
            }
            GcsRequest::Land(id) => match measured(id) {
                Some(s) => {
                    let p = s.position_m;
                    let yaw = euler_zyx_from_world_from_body(&s.world_from_body).z;
                    station.apply_setpoint(now, id, &setpoint([p.x, p.y, p.z], yaw, PilotRequest::Land))
                }
                None => {
                    // Nothing measured yet: nowhere known to land from.
                    self.refused += 1;
                    tracing::warn!(vehicle = id, "GCS land refused: no state measured yet");
                    return;
                }
            },
            GcsRequest::GoTo { id, position_m, yaw_rad } => {
                station.apply_setpoint(now, id, &setpoint(position_m, yaw_rad, PilotRequest::None))
            }
        };
        if let Err(refused) = result {
            self.refused += 1;
            tracing::warn!(%refused, "GCS request refused by the station");
        }
    }

    /// What the station knows of each vehicle, as the bridge shows it.
    fn snapshot(&mut self, station: &StationCore) -> Vec<GcsVehicle> {
        station
            .vehicle_ids()
            .into_iter()
            .map(|id| {
                let latest = station.latest_state(id);
                let stats = station.vehicle_stats(id).unwrap_or_default();
                let median =
                    |h: &teleop_ground::playout::DelayHistogram| h.quantile(0.5).map(|t| t.as_secs_f64());
                let (forward_delay_s, backward_delay_s) =
                    station.delay_histograms(id).map_or((None, None), |(f, b)| (median(f), median(b)));
                let unique = stats.states_received.saturating_sub(stats.states_duplicate);
                let lost = match latest {
                    Some((s, _)) => {
                        let (first_seq, unique_then) = *self.first_seen.entry(id).or_insert((s.seq, unique));
                        let expected = s.seq.saturating_sub(first_seq) + 1;
                        expected.saturating_sub(unique.saturating_sub(unique_then) + 1)
                    }
                    None => 0,
                };
                GcsVehicle {
                    id,
                    measured: latest.map(|(s, t)| (RigidBodyState::from_wire(s), t)),
                    mode: latest.map_or(teleop_protocol::VehicleMode::Disarmed, |(s, _)| s.mode),
                    forward_delay_s,
                    backward_delay_s,
                    states_received: unique,
                    states_lost: lost,
                }
            })
            .collect()
    }
}
