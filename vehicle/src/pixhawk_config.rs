//! Settings of the Pixhawk backend, the offboard protocol and the PX4
//! emulator: the `[vehicle.pixhawk]` section of a scenario file.

use crate::error::{check, ConfigError};
use serde::{Deserialize, Serialize};

/// The plant behind the motor loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum PlantKind {
    /// The simulated rigid body of SPEC section 4.
    #[default]
    #[serde(rename = "sim")]
    Sim,
    /// The Pixhawk backend over MAVLink talking to the PX4 emulator (which
    /// itself runs the simulated plant) through an in-memory byte link:
    /// the whole MAVLink path, deterministic, for lockstep runs.
    #[serde(rename = "px4-emu")]
    Px4Emu,
    /// A real autopilot (or `teleop px4-emu`, or PX4 SITL) over
    /// `pixhawk.connection`, wall clock: live runtime only.
    #[serde(rename = "pixhawk")]
    Pixhawk,
}

/// How ground commands reach the autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum CommandPath {
    /// SET_ACTUATOR_CONTROL_TARGET group 0 (PX4 up to v1.13, the thesis's
    /// hardware): roll/pitch/yaw torque normalised to [-1, 1] (FRD) and
    /// throttle in [0, 1]; PX4's mixer turns them into motor outputs.
    #[default]
    #[serde(rename = "actuator-controls")]
    ActuatorControls,
    /// SET_ATTITUDE_TARGET (PX4 v1.14+, which dropped actuator controls):
    /// normalised `thrust_body` and body rates; PX4's own rate loop closes
    /// the inner loop. The rates are `Omega + h I^-1 (tau - Omega x I Omega)`,
    /// the body rate the commanded torque would reach after the horizon
    /// `h = body_rate_horizon_s`, so a rate loop with gain `1/h` reproduces
    /// the commanded torque.
    #[serde(rename = "attitude-target")]
    AttitudeTarget,
}

/// What the emulator does when offboard setpoints stop (PX4's `COM_OBL_ACT`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OffboardLossAction {
    /// Descend at `land_descent_rate_m_s`, disarm on touchdown.
    #[default]
    Land,
    /// Hold the position where the setpoints stopped.
    Hold,
}

/// The PX4 emulator's own parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EmulatorConfig {
    /// PX4 `COM_OF_LOSS_T`: setpoints silent this long leave offboard, s; default 1.
    pub offboard_loss_timeout_s: f64,
    /// PX4 `COM_OBL_ACT`: `land` or `hold`; default `land`.
    pub offboard_loss_action: OffboardLossAction,
    /// Descent speed of the `land` action, m/s; default 0.5 (PX4 `MPC_LAND_SPEED` 0.7; slower here as the vehicle is light).
    pub land_descent_rate_m_s: f64,
    /// Gain of the emulated PX4 body-rate loop (attitude-target path):
    /// torque `I k (Omega_sp - Omega) + Omega x I Omega`, 1/s; default 20 (= 1 / the backend's default horizon).
    pub rate_gain_1_s: f64,
    /// Setpoints must have streamed this long before offboard is granted
    /// (PX4 needs a live offboard signal before switching), s; default 0.5.
    pub offboard_signal_required_s: f64,
    /// Default rate of ATTITUDE_QUATERNION before any interval request, Hz; default 50.
    pub default_attitude_rate_hz: f64,
    /// Default rate of LOCAL_POSITION_NED before any interval request, Hz; default 30.
    pub default_position_rate_hz: f64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            offboard_loss_timeout_s: 1.0,
            offboard_loss_action: OffboardLossAction::Land,
            land_descent_rate_m_s: 0.5,
            rate_gain_1_s: 20.0,
            offboard_signal_required_s: 0.5,
            default_attitude_rate_hz: 50.0,
            default_position_rate_hz: 30.0,
        }
    }
}

/// MAVLink and offboard settings of the Pixhawk backend.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PixhawkConfig {
    /// `actuator-controls` (PX4 <= v1.13) or `attitude-target` (PX4 >= v1.14); default `actuator-controls`.
    pub command_path: CommandPath,
    /// Live link to the autopilot: `udpin:HOST:PORT` (listen; lock to the
    /// first sender of a valid, signed if keyed, frame and ignore all other
    /// addresses), `udpout:HOST:PORT` (send there), `tcpout:HOST:PORT`
    /// (connect, reconnect on loss) or `serial:PATH:BAUD` (e.g.
    /// `serial:/dev/ttyACM0:921600`); default `udpout:127.0.0.1:14540`.
    pub connection: String,
    /// Our MAVLink system id; default 245 (a companion computer's usual range).
    pub system_id: u8,
    /// Our MAVLink component id; default 191 (`MAV_COMP_ID_ONBOARD_COMPUTER`).
    pub component_id: u8,
    /// The autopilot's system id: traffic from others is ignored; default 1.
    pub target_system_id: u8,
    /// The autopilot's component id; default 1 (`MAV_COMP_ID_AUTOPILOT1`).
    pub target_component_id: u8,
    /// Our heartbeat rate, Hz; default 1.
    pub heartbeat_rate_hz: f64,
    /// Most setpoints streamed per second (one per motor-loop step at most), Hz; default 1000.
    pub setpoint_rate_hz: f64,
    /// Setpoints stream this long before offboard mode is requested (PX4
    /// wants more than 1 s above 2 Hz), s; default 1.2.
    pub setpoint_warmup_s: f64,
    /// A COMMAND_LONG not acknowledged within this is resent, s; default 0.5.
    pub command_timeout_s: f64,
    /// Transmissions of one command (first plus retries) before giving up; default 5.
    pub command_attempts: u32,
    /// After a refusal (COMMAND_ACK not accepted) wait this long before asking again, s; default 1.
    pub refusal_retry_delay_s: f64,
    /// Requested ATTITUDE_QUATERNION rate, Hz; default 250.
    pub attitude_rate_hz: f64,
    /// Requested LOCAL_POSITION_NED rate, Hz; default 250.
    pub position_rate_hz: f64,
    /// Requested HIGHRES_IMU rate, Hz (0: not requested); default 50.
    pub imu_rate_hz: f64,
    /// TIMESYNC probe rate, Hz; default 1.
    pub timesync_rate_hz: f64,
    /// Horizon `h` over which the commanded torque is integrated into the
    /// body-rate setpoint (attitude-target path), s; default 0.05.
    pub body_rate_horizon_s: f64,
    /// Most MAVLink messages decoded per motor-loop step (the rest wait, so
    /// a flood never stalls the loop); default 64.
    pub max_messages_per_step: u32,
    /// Most bytes read from the transport per step; default 65536.
    pub max_bytes_per_step: u32,
    /// MAVLink 2 signing key file (64 hex digits, as `teleop keygen`
    /// writes; the same key must be set on the autopilot, PX4 `MAV_SIGN_CFG`):
    /// when set, every frame sent is signed and unsigned or wrongly signed
    /// frames received are refused; default none (unsigned).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub signing_key_path: Option<std::path::PathBuf>,
    /// Our MAVLink signing link id (part of the signature); default 1.
    pub signing_link_id: u8,
    /// The emulator behind `plant = "px4-emu"` and `teleop px4-emu`.
    pub emulator: EmulatorConfig,
}

impl Default for PixhawkConfig {
    fn default() -> Self {
        PixhawkConfig {
            command_path: CommandPath::ActuatorControls,
            connection: "udpout:127.0.0.1:14540".into(),
            system_id: 245,
            component_id: 191,
            target_system_id: 1,
            target_component_id: 1,
            heartbeat_rate_hz: 1.0,
            setpoint_rate_hz: 1000.0,
            setpoint_warmup_s: 1.2,
            command_timeout_s: 0.5,
            command_attempts: 5,
            refusal_retry_delay_s: 1.0,
            attitude_rate_hz: 250.0,
            position_rate_hz: 250.0,
            imu_rate_hz: 50.0,
            timesync_rate_hz: 1.0,
            body_rate_horizon_s: 0.05,
            max_messages_per_step: 64,
            max_bytes_per_step: 65536,
            signing_key_path: None,
            signing_link_id: 1,
            emulator: EmulatorConfig::default(),
        }
    }
}

impl PixhawkConfig {
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{path}.{name}");
        Endpoint::parse(&self.connection)
            .map_err(|e| ConfigError::invalid(f("connection"), e.to_string(), &self.connection))?;
        if self.system_id == 0 {
            return Err(ConfigError::invalid(f("system_id"), "must be within [1, 255]", self.system_id));
        }
        if self.target_system_id == 0 {
            return Err(ConfigError::invalid(
                f("target_system_id"),
                "must be within [1, 255]",
                self.target_system_id,
            ));
        }
        check::within(&f("heartbeat_rate_hz"), self.heartbeat_rate_hz, 0.1, 100.0)?;
        check::within(&f("setpoint_rate_hz"), self.setpoint_rate_hz, 2.5, 1e6)?;
        check::within(&f("setpoint_warmup_s"), self.setpoint_warmup_s, 1.0, 60.0)?;
        check::positive(&f("command_timeout_s"), self.command_timeout_s)?;
        if self.command_attempts == 0 {
            return Err(ConfigError::invalid(f("command_attempts"), "must be at least 1", 0));
        }
        check::non_negative(&f("refusal_retry_delay_s"), self.refusal_retry_delay_s)?;
        check::within(&f("attitude_rate_hz"), self.attitude_rate_hz, 1.0, 1000.0)?;
        check::within(&f("position_rate_hz"), self.position_rate_hz, 1.0, 1000.0)?;
        check::within(&f("imu_rate_hz"), self.imu_rate_hz, 0.0, 1000.0)?;
        check::within(&f("timesync_rate_hz"), self.timesync_rate_hz, 0.0, 100.0)?;
        check::positive(&f("body_rate_horizon_s"), self.body_rate_horizon_s)?;
        if self.max_messages_per_step == 0 {
            return Err(ConfigError::invalid(f("max_messages_per_step"), "must be at least 1", 0));
        }
        if self.max_bytes_per_step < 280 {
            return Err(ConfigError::invalid(
                f("max_bytes_per_step"),
                "must hold one MAVLink frame (at least 280)",
                self.max_bytes_per_step,
            ));
        }
        if self.signing_key_path.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
            return Err(ConfigError::invalid(f("signing_key_path"), "must name a key file when set", ""));
        }
        let e = &self.emulator;
        check::positive(&f("emulator.offboard_loss_timeout_s"), e.offboard_loss_timeout_s)?;
        check::positive(&f("emulator.land_descent_rate_m_s"), e.land_descent_rate_m_s)?;
        check::positive(&f("emulator.rate_gain_1_s"), e.rate_gain_1_s)?;
        check::non_negative(&f("emulator.offboard_signal_required_s"), e.offboard_signal_required_s)?;
        check::within(&f("emulator.default_attitude_rate_hz"), e.default_attitude_rate_hz, 1.0, 1000.0)?;
        check::within(&f("emulator.default_position_rate_hz"), e.default_position_rate_hz, 1.0, 1000.0)?;
        Ok(())
    }
}

/// Where a live link goes: one parser for every connection string.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpin:HOST:PORT` (or `udp:`): bind here; answer the first sender of a
    /// valid frame and ignore everyone else ([`PeerLock`]).
    UdpIn(String),
    /// `udpout:HOST:PORT`: bind an ephemeral port, send here.
    UdpOut(String),
    /// `tcpout:HOST:PORT`: connect here (and again after a loss).
    TcpOut(String),
    /// `serial:PATH:BAUD`: a serial device at `baud` bit/s, 8N1, no flow control.
    Serial { path: String, baud: u32 },
}

/// Why a connection string was refused; each names the part that is wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EndpointError {
    #[error("`{0}` has no scheme: expected udpin:HOST:PORT, udpout:HOST:PORT, tcpout:HOST:PORT or serial:PATH:BAUD")]
    NoScheme(String),
    #[error("unknown scheme `{0}`: expected udpin, udp, udpout, tcpout or serial")]
    Scheme(String),
    #[error("`{0}` is not HOST:PORT (port an integer in [0, 65535])")]
    Address(String),
    #[error("tcpout needs a port in [1, 65535], got 0")]
    TcpPortZero,
    #[error("`{0}` is not PATH:BAUD")]
    SerialSpec(String),
    #[error("serial device path is empty in `{0}`")]
    SerialPath(String),
    #[error("serial baud rate `{0}` is not an integer in [1, 4000000]")]
    SerialBaud(String),
}

/// Highest baud rate accepted (well above the Pixhawk's 921600 and 3 Mbit/s USB-serial bridges).
const MAX_BAUD: u32 = 4_000_000;

impl Endpoint {
    pub fn parse(text: &str) -> Result<Endpoint, EndpointError> {
        let (scheme, rest) = text.split_once(':').ok_or_else(|| EndpointError::NoScheme(text.to_string()))?;
        let host_port = |addr: &str| -> Result<u16, EndpointError> {
            match addr.rsplit_once(':') {
                Some((h, p)) if !h.is_empty() => {
                    p.parse::<u16>().map_err(|_| EndpointError::Address(addr.to_string()))
                }
                _ => Err(EndpointError::Address(addr.to_string())),
            }
        };
        match scheme {
            "udpin" | "udp" => host_port(rest).map(|_| Endpoint::UdpIn(rest.to_string())),
            "udpout" => host_port(rest).map(|_| Endpoint::UdpOut(rest.to_string())),
            "tcpout" | "tcp" => match host_port(rest)? {
                0 => Err(EndpointError::TcpPortZero),
                _ => Ok(Endpoint::TcpOut(rest.to_string())),
            },
            "serial" => {
                // The path may itself hold colons; the baud rate is after the last.
                let (path, baud) =
                    rest.rsplit_once(':').ok_or_else(|| EndpointError::SerialSpec(rest.to_string()))?;
                if path.is_empty() {
                    return Err(EndpointError::SerialPath(rest.to_string()));
                }
                match baud.parse::<u32>() {
                    Ok(b) if (1..=MAX_BAUD).contains(&b) => {
                        Ok(Endpoint::Serial { path: path.to_string(), baud: b })
                    }
                    _ => Err(EndpointError::SerialBaud(baud.to_string())),
                }
            }
            other => Err(EndpointError::Scheme(other.to_string())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_parse_and_bad_parts_are_named() {
        assert_eq!(Endpoint::parse("udpin:0.0.0.0:14540").unwrap(), Endpoint::UdpIn("0.0.0.0:14540".into()));
        assert_eq!(Endpoint::parse("udp:127.0.0.1:0").unwrap(), Endpoint::UdpIn("127.0.0.1:0".into()));
        assert_eq!(
            Endpoint::parse("udpout:127.0.0.1:14540").unwrap(),
            Endpoint::UdpOut("127.0.0.1:14540".into())
        );
        assert_eq!(
            Endpoint::parse("tcpout:127.0.0.1:5760").unwrap(),
            Endpoint::TcpOut("127.0.0.1:5760".into())
        );
        assert_eq!(
            Endpoint::parse("serial:/dev/ttyACM0:921600").unwrap(),
            Endpoint::Serial { path: "/dev/ttyACM0".into(), baud: 921600 }
        );
        // A path with colons keeps them; the baud rate is after the last one.
        assert_eq!(
            Endpoint::parse("serial:/dev/serial/by-id/usb-PX4:if00:57600").unwrap(),
            Endpoint::Serial { path: "/dev/serial/by-id/usb-PX4:if00".into(), baud: 57600 }
        );
        let err = |s: &str| Endpoint::parse(s).unwrap_err().to_string();
        assert!(err("udpin:nohost").contains("`nohost` is not HOST:PORT"), "{}", err("udpin:nohost"));
        assert!(err("tcpout:host:99999").contains("`host:99999`"));
        assert!(err("tcpout:127.0.0.1:0").contains("port in [1, 65535]"));
        assert!(err("ftp:host:1").contains("unknown scheme `ftp`"));
        assert!(err("/dev/ttyACM0").contains("no scheme"));
        assert!(err("serial:/dev/ttyACM0").contains("`/dev/ttyACM0` is not PATH:BAUD"));
        assert!(err("serial::57600").contains("path is empty"));
        assert!(err("serial:/dev/ttyACM0:fast").contains("baud rate `fast`"));
        assert!(err("serial:/dev/ttyACM0:0").contains("baud rate `0`"));
    }
}
