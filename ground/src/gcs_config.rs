//! `[ground.gcs]`: the MAVLink ground-control-station endpoint (issue 17),
//! through which QGroundControl or any MAVLink GCS sees each vehicle as a
//! MAVLink 2 system and asks for arm, disarm, land and position targets.
//! Plain settings here (the ground builds without MAVLink); the bridge is
//! `teleop_pixhawk::gcs`, its UDP link in `teleop_live`.

use crate::error::ConfigError;
use serde::{Deserialize, Serialize};

/// `[ground.gcs]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GcsConfig {
    /// The link to the GCS, a MAVLink connection string: `udpout:HOST:PORT`
    /// sends to a GCS listening there (QGroundControl listens on UDP 14550:
    /// `udpout:127.0.0.1:14550`) and hears its replies; `udpin:HOST:PORT`
    /// waits for a GCS to call. Default empty: no GCS endpoint.
    pub connection: String,
    /// Requests a GCS may make: `true` accepts arm, disarm, land and
    /// position targets (through the station's geofence and lease, as a
    /// pilot's), `false` only shows the fleet. Needs `signing_key_path`:
    /// unsigned, anyone who reaches the port could arm or move the fleet.
    /// Default false.
    pub accept_commands: bool,
    /// MAVLink 2 signing key file (`teleop keygen` format, loaded into the
    /// GCS too): the ground signs what it sends and reads only frames signed
    /// with it. Empty: unsigned (the fleet shown, no command taken).
    pub signing_key_path: String,
    /// Where the world frame's origin is on Earth, for GLOBAL_POSITION_INT:
    /// latitude and longitude in degrees, altitude above mean sea level in
    /// metres. Default PX4 SITL's home (Zurich: 47.397742, 8.545594, 488).
    pub home_lat_deg: f64,
    pub home_lon_deg: f64,
    pub home_alt_m: f64,
    /// Attitude and position messages per second per vehicle (HEARTBEAT,
    /// SYS_STATUS and the link delays go at 1 Hz). Default 10.
    pub telemetry_rate_hz: f64,
}

impl Default for GcsConfig {
    fn default() -> Self {
        GcsConfig {
            connection: String::new(),
            accept_commands: false,
            signing_key_path: String::new(),
            home_lat_deg: 47.397742,
            home_lon_deg: 8.545594,
            home_alt_m: 488.0,
            telemetry_rate_hz: 10.0,
        }
    }
}

impl GcsConfig {
    pub fn enabled(&self) -> bool {
        !self.connection.is_empty()
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        let check = |field: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(ConfigError::invalid(field, format!("must be within [{lo}, {hi}], got {v}")))
            }
        };
        if self.accept_commands && self.signing_key_path.is_empty() {
            return Err(ConfigError::invalid(
                "accept_commands",
                "needs signing_key_path: unsigned, anyone who reaches the GCS port could arm or move the fleet"
                    .to_string(),
            ));
        }
        check("home_lat_deg", self.home_lat_deg, -89.0, 89.0)?;
        check("home_lon_deg", self.home_lon_deg, -180.0, 180.0)?;
        check("home_alt_m", self.home_alt_m, -1000.0, 10_000.0)?;
        check("telemetry_rate_hz", self.telemetry_rate_hz, 0.1, 100.0)
    }
}
