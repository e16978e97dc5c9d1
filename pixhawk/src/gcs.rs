//! The ground's MAVLink GCS endpoint (issue 17), sans I/O: each vehicle the
//! ground flies appears to QGroundControl (or any MAVLink 2 GCS) as a
//! system of its own, system id = vehicle id, component 1 (autopilot).
//!
//! Out, per vehicle: HEARTBEAT (1 Hz; quadrotor, armed flag, the vehicle's
//! mode as `custom_mode`), SYS_STATUS (1 Hz; the states lost on the way
//! back as `drop_rate_comm`), NAMED_VALUE_FLOAT `fwd_dly_s` and `bwd_dly_s`
//! (1 Hz; the median one-way delays the ground measures, each once it has
//! a sample: commands time the forward link), and ATTITUDE_QUATERNION,
//! LOCAL_POSITION_NED and GLOBAL_POSITION_INT at the telemetry rate: the
//! newest state measured (so as old as the backward delay; `time_boot_ms`
//! is its sample time), NED/FRD through [`crate::frames`], the global
//! position from the configured home by a flat-Earth offset.
//!
//! In: COMMAND_LONG with MAV_CMD_COMPONENT_ARM_DISARM (param1 1 or 0) and
//! MAV_CMD_NAV_LAND, and SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED
//! with the position used, each addressed to one vehicle's system (never a
//! broadcast). They become [`GcsRequest`]s for the station, which treats
//! them as a pilot's setpoints: its geofence, its control lease. A command
//! is answered with COMMAND_ACK: accepted (passed to the station), denied
//! (commands off), unsupported (any other command). With a signing key,
//! everything sent is signed and only frames signed with it are read.

use crate::codec::{encode_maybe_signed, Framer, FramerStats, MavSigning, MavSigningKey};
use crate::frames::ned_from_enu_vector;
use crate::state_messages::{attitude_quaternion, local_position_ned};
use mavlink::dialects::common::*;
use mavlink::MavHeader;
use nalgebra::Vector3;
use teleop_model::frames::euler_zyx_from_world_from_body;
use teleop_model::RigidBodyState;
use teleop_protocol::{Time, VehicleId, VehicleMode};

/// The GCS link's link id in its signatures.
const GCS_LINK_ID: u8 = 0;
/// Mean Earth radius for the flat-Earth offset [m].
const EARTH_RADIUS_M: f64 = 6_371_000.0;
const SLOW_PERIOD: Time = Time::from_millis(1000);

/// What the bridge shows of one vehicle.
#[derive(Debug, Clone, Copy)]
pub struct GcsVehicle {
    pub id: VehicleId,
    /// The newest measured state and its sample time (ground clock); `None`
    /// before the first.
    pub measured: Option<(RigidBodyState, Time)>,
    pub mode: VehicleMode,
    /// One-way delays measured by the ground (median) [s]; `None` before
    /// the first sample (a disarmed vehicle gets no commands to time).
    pub forward_delay_s: Option<f64>,
    pub backward_delay_s: Option<f64>,
    /// States the ground received and those missing from its sequence.
    pub states_received: u64,
    pub states_lost: u64,
}

/// A GCS's request, for the station.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GcsRequest {
    Arm(VehicleId),
    Disarm(VehicleId),
    /// Land where it is (straight down, disarmed at touchdown).
    Land(VehicleId),
    /// Hover at `position_m` (world frame, ENU) with heading `yaw_rad`.
    GoTo {
        id: VehicleId,
        position_m: [f64; 3],
        yaw_rad: f64,
    },
}

/// What the bridge did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GcsStats {
    pub frames: FramerStats,
    /// Requests passed on to the station.
    pub requests: u64,
    /// Commands and targets refused: commands off.
    pub denied: u64,
    /// Commands not supported, targets not in MAV_FRAME_LOCAL_NED or without a position.
    pub unsupported: u64,
    /// Frames addressed to no vehicle of ours (or broadcast).
    pub not_ours: u64,
    /// Vehicles not shown: their id does not fit a MAVLink system id (1 to 255).
    pub unshown_vehicles: u64,
}

/// The bridge.
#[derive(Debug)]
pub struct GcsBridge {
    home_lat_rad: f64,
    home_lon_rad: f64,
    home_alt_m: f64,
    telemetry_period: Time,
    accept_commands: bool,
    framer: Framer,
    signing: Option<MavSigning>,
    next_telemetry: Time,
    next_slow: Time,
    sequence: u8,
    stats: GcsStats,
}

impl GcsBridge {
    /// Home in degrees and metres above sea level; `accept_commands` false
    /// shows the fleet only; `signing_key` signs and requires signatures.
    pub fn new(
        home_lat_deg: f64,
        home_lon_deg: f64,
        home_alt_m: f64,
        telemetry_rate_hz: f64,
        accept_commands: bool,
        signing_key: Option<&MavSigningKey>,
    ) -> GcsBridge {
        // One to sign with, one to verify with (each keeps its own
        // timestamps: the replay window of what it has seen or sent).
        let signing = signing_key.map(|k| MavSigning::new(k, GCS_LINK_ID));
        let mut framer = Framer::new();
        framer.set_signing(signing_key.map(|k| MavSigning::new(k, GCS_LINK_ID)));
        GcsBridge {
            home_lat_rad: home_lat_deg.to_radians(),
            home_lon_rad: home_lon_deg.to_radians(),
            home_alt_m,
            telemetry_period: Time::from_secs_f64(1.0 / telemetry_rate_hz.clamp(0.1, 100.0)),
            accept_commands,
            framer,
            signing,
            next_telemetry: Time::ZERO,
            next_slow: Time::ZERO,
            sequence: 0,
            stats: GcsStats::default(),
        }
    }

    pub fn stats(&self) -> GcsStats {
        GcsStats { frames: self.framer.stats(), ..self.stats }
    }

    fn send(&mut self, out: &mut Vec<u8>, system_id: u8, message: &MavMessage) {
        let header = MavHeader { system_id: system_id as u32, component_id: 1, sequence: self.sequence };
        self.sequence = self.sequence.wrapping_add(1);
        encode_maybe_signed(out, header, message, self.signing.as_ref());
    }

    /// Bytes from the GCS: the requests they make (for the station), in
    /// order; acknowledgements are appended to `out`.
    pub fn on_bytes(&mut self, bytes: &[u8], vehicles: &[GcsVehicle], out: &mut Vec<u8>) -> Vec<GcsRequest> {
        self.framer.push(bytes);
        let mut requests = Vec::new();
        while let Some((header, message)) = self.framer.next_message() {
            if let Some(r) = self.on_message(&header, &message, vehicles, out) {
                requests.push(r);
            }
        }
        self.stats.requests += requests.len() as u64;
        requests
    }

    fn on_message(
        &mut self,
        header: &MavHeader,
        message: &MavMessage,
        vehicles: &[GcsVehicle],
        out: &mut Vec<u8>,
    ) -> Option<GcsRequest> {
        let ours = |target: u8| vehicles.iter().find(|v| target != 0 && v.id == target as u32);
        match message {
            MavMessage::COMMAND_LONG(m) => {
                let Some(vehicle) = ours(m.target_system) else {
                    self.stats.not_ours += 1;
                    return None;
                };
                let id = vehicle.id;
                let request = match m.command {
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if m.param1 == 1.0 => Some(GcsRequest::Arm(id)),
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if m.param1 == 0.0 => Some(GcsRequest::Disarm(id)),
                    MavCmd::MAV_CMD_NAV_LAND => Some(GcsRequest::Land(id)),
                    _ => None,
                };
                let result = match (request, self.accept_commands) {
                    (None, _) => {
                        self.stats.unsupported += 1;
                        MavResult::MAV_RESULT_UNSUPPORTED
                    }
                    (Some(_), false) => {
                        self.stats.denied += 1;
                        MavResult::MAV_RESULT_DENIED
                    }
                    (Some(_), true) => MavResult::MAV_RESULT_ACCEPTED,
                };
                let ack = MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: m.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                });
                self.send(out, id as u8, &ack);
                request.filter(|_| self.accept_commands)
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(m) => {
                let Some(vehicle) = ours(m.target_system) else {
                    self.stats.not_ours += 1;
                    return None;
                };
                let position_ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
                    | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
                let finite = [m.x, m.y, m.z].iter().all(|v| v.is_finite());
                if m.coordinate_frame != MavFrame::MAV_FRAME_LOCAL_NED
                    || m.type_mask.intersects(position_ignored)
                    || !finite
                {
                    self.stats.unsupported += 1;
                    return None;
                }
                if !self.accept_commands {
                    self.stats.denied += 1;
                    return None;
                }
                let ned = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                let enu = crate::frames::enu_from_ned_vector(&ned);
                let yaw_ignored =
                    m.type_mask.contains(PositionTargetTypemask::POSITION_TARGET_TYPEMASK_YAW_IGNORE);
                let yaw_rad = if !yaw_ignored && m.yaw.is_finite() {
                    // NED heading (from north, clockwise) to ENU yaw (from east, anticlockwise).
                    std::f64::consts::FRAC_PI_2 - m.yaw as f64
                } else {
                    vehicle
                        .measured
                        .map_or(0.0, |(s, _)| euler_zyx_from_world_from_body(&s.world_from_body).z)
                };
                Some(GcsRequest::GoTo { id: vehicle.id, position_m: [enu.x, enu.y, enu.z], yaw_rad })
            }
            _ => None,
        }
    }

    /// What is due at `now` (ground clock), appended to `out`.
    pub fn poll(&mut self, now: Time, vehicles: &[GcsVehicle], out: &mut Vec<u8>) {
        let slow = now >= self.next_slow;
        let fast = now >= self.next_telemetry;
        if slow {
            self.next_slow = now + SLOW_PERIOD;
        }
        if fast {
            self.next_telemetry = now + self.telemetry_period;
        }
        if !(slow || fast) {
            return;
        }
        let mut unshown = 0;
        for v in vehicles {
            let Ok(system_id) = u8::try_from(v.id) else {
                unshown += 1;
                continue;
            };
            if system_id == 0 {
                unshown += 1;
                continue;
            }
            let time_boot_ms = |t: Time| (t.as_nanos().max(0) / 1_000_000) as u32;
            if slow {
                self.send_slow(out, system_id, v, time_boot_ms(now));
            }
            let Some((state, sample_time)) = v.measured.filter(|_| fast) else { continue };
            let t_ms = time_boot_ms(sample_time);
            self.send(out, system_id, &attitude_quaternion(&state, t_ms));
            self.send(out, system_id, &local_position_ned(&state, t_ms));
            let p = ned_from_enu_vector(&state.position_m);
            let vel = ned_from_enu_vector(&state.velocity_m_s);
            let (lat_deg, lon_deg) = self.lat_lon_deg(&p);
            let yaw_enu = euler_zyx_from_world_from_body(&state.world_from_body).z;
            let heading_deg = (90.0 - yaw_enu.to_degrees()).rem_euclid(360.0);
            let cm_s = |v: f64| (v * 100.0).round().clamp(i16::MIN as f64, i16::MAX as f64) as i16;
            self.send(
                out,
                system_id,
                &MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms: t_ms,
                    lat: (lat_deg * 1e7).round() as i32,
                    lon: (lon_deg * 1e7).round() as i32,
                    alt: ((self.home_alt_m - p.z) * 1e3).round() as i32,
                    relative_alt: (-p.z * 1e3).round() as i32,
                    vx: cm_s(vel.x),
                    vy: cm_s(vel.y),
                    vz: cm_s(vel.z),
                    hdg: ((heading_deg * 100.0).round() as u16).min(35999),
                }),
            );
        }
        if slow {
            self.stats.unshown_vehicles = unshown;
        }
    }

    fn send_slow(&mut self, out: &mut Vec<u8>, system_id: u8, v: &GcsVehicle, time_boot_ms: u32) {
        let armed = matches!(v.mode, VehicleMode::Idle | VehicleMode::Remote | VehicleMode::Failsafe);
        let mut base_mode =
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED;
        if armed {
            base_mode |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let system_status = match v.mode {
            VehicleMode::Failsafe => MavState::MAV_STATE_CRITICAL,
            _ if armed => MavState::MAV_STATE_ACTIVE,
            _ => MavState::MAV_STATE_STANDBY,
        };
        self.send(
            out,
            system_id,
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: v.mode as u32,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
                base_mode,
                system_status,
                mavlink_version: 3,
            }),
        );
        let expected = v.states_received + v.states_lost;
        // In hundredths of a percent (MAVLink's unit), 0 before any state.
        let drop_rate_comm =
            (v.states_lost * 10_000).checked_div(expected).map_or(0, |r| r.min(10_000) as u16);
        self.send(
            out,
            system_id,
            &MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                drop_rate_comm,
                errors_comm: v.states_lost.min(u16::MAX as u64) as u16,
                voltage_battery: u16::MAX,
                current_battery: -1,
                battery_remaining: -1,
                ..Default::default()
            }),
        );
        let delays = [("fwd_dly_s", v.forward_delay_s), ("bwd_dly_s", v.backward_delay_s)];
        for (name, value) in delays.into_iter().filter_map(|(n, d)| Some((n, d?))) {
            self.send(
                out,
                system_id,
                &MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                    time_boot_ms,
                    value: value as f32,
                    name: name.into(),
                }),
            );
        }
    }

    /// Latitude and longitude [deg] of a NED offset from home (flat Earth:
    /// under a millimetre of error within a few kilometres).
    fn lat_lon_deg(&self, ned_m: &Vector3<f64>) -> (f64, f64) {
        let lat = self.home_lat_rad + ned_m.x / EARTH_RADIUS_M;
        let lon = self.home_lon_rad + ned_m.y / (EARTH_RADIUS_M * self.home_lat_rad.cos());
        (lat.to_degrees(), lon.to_degrees())
    }
}
