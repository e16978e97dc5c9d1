//! The vehicle section of a scenario file.

use crate::clock::SimClock;
use crate::error::{check, ConfigError};
use crate::params::{ParamOverrides, Preset, VehicleParams};
use crate::pixhawk_config::{PixhawkConfig, PlantKind};
use crate::plant::disturbance::DisturbanceProfile;
use crate::plant::dynamics::{RotationModel, TranslationModel};
use crate::plant::sensor::SensorConfig;
use serde::{Deserialize, Serialize};
use teleop_model::IdleHold;
use teleop_protocol::NominalParams;

/// How the commanded wrench reaches the plant (SPEC section 4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActuationKind {
    /// The commanded thrust and torque act exactly (the thesis's simulations).
    #[default]
    Ideal,
    /// Mixed to four rotors with speed limits, lag and gyroscopic torque.
    Motors,
}

/// Actuation settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuationConfig {
    /// `ideal` or `motors`; default `ideal`.
    pub kind: ActuationKind,
    /// First-order motor time constant `tau_m`, s (motors only); default 0.02
    /// (typical of small brushless motors with propellers; the thesis gives none).
    pub motor_time_constant_s: f64,
    /// Rotor plus propeller inertia `I_r` about its axis, kg m^2, for the
    /// gyroscopic torque (motors only); default 0 (term off).
    pub rotor_inertia_kg_m2: f64,
}

impl Default for ActuationConfig {
    fn default() -> Self {
        ActuationConfig { kind: ActuationKind::Ideal, motor_time_constant_s: 0.02, rotor_inertia_kg_m2: 0.0 }
    }
}

/// Disturbances acting on the plant (SPEC section 4).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// `d_x(t)`, world-frame force, N; default none.
    pub force: DisturbanceProfile,
    /// `d_Omega(t)`, body-frame torque, N m; default none.
    pub torque: DisturbanceProfile,
}

/// The plant's state at the start of the run.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialStateConfig {
    /// Position of the geometric centre, world frame, m; default zero.
    pub position_m: [f64; 3],
    /// Velocity, world frame, m/s; default zero.
    pub velocity_m_s: [f64; 3],
    /// ZYX Euler angles `[roll, pitch, yaw]`, rad; default zero (level, facing +x).
    pub euler_zyx_rad: [f64; 3],
    /// Body angular velocity, rad/s; default zero.
    pub omega_body_rad_s: [f64; 3],
}

/// The onboard failsafe (lost link).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FailsafeConfig {
    /// No valid command arriving for this long enters failsafe, s; default 0.5.
    pub timeout_s: f64,
    /// Descent speed while in failsafe, m/s; default 0.5.
    pub descent_rate_m_s: f64,
    /// Fresh valid commands must arrive continuously this long before control
    /// goes back to the ground, s; default 0.5.
    pub handback_holdoff_s: f64,
    /// A gap between valid commands longer than this restarts the hold-off, s; default 0.1.
    pub handback_max_gap_s: f64,
    /// Natural frequency of the onboard attitude PD (torque `I (-w^2 e_R - 2 zeta w Omega)`), rad/s; default 6.
    pub attitude_natural_freq_rad_s: f64,
    /// Damping ratio of the onboard attitude PD; default 0.9.
    pub attitude_damping: f64,
    /// Gain of the vertical-speed loop (thrust `m (g + k (v_d - v_z)) / cos(tilt)`), 1/s; default 2.
    pub vertical_speed_gain_1_s: f64,
    /// Touchdown (disarm) when the sensed height is at or below this, m; default 0.
    pub touchdown_height_m: f64,
    /// Commands whose apply time lies further ahead than this are refused
    /// (counted invalid): they betray a clock error, and accepting them would
    /// keep the link looking alive while nothing acts, s; default 2.
    pub max_apply_lead_s: f64,
    /// Armed but no command arrived yet (a vehicle armed at start, waiting
    /// for its ground): after this long the failsafe lands it, s; default
    /// 10. Once commands arrive, `timeout_s` applies.
    pub idle_timeout_s: f64,
    /// The control lease: a ground holds control while its commands keep
    /// arriving, and for this long after its last one; other grounds are
    /// refused until then (or until an explicit takeover), s; default 2.
    /// At least `timeout_s`, so the failsafe acts before another ground can.
    pub lease_s: f64,
}

/// Limits the vehicle enforces on every command and on its own state
/// (issue 13): commands beyond them are clamped and counted; leaving the
/// geofence or tilting past `max_tilt_rad` starts the failsafe landing,
/// which no ground can cancel (the motors stop at touchdown).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnvelopeConfig {
    /// Most collective thrust, as a multiple of the nominal weight `m g`;
    /// default 4 (a typical thrust-to-weight ratio; no thesis run asks more).
    pub max_thrust_to_weight: f64,
    /// Most body torque per axis, N m; default none.
    pub max_torque_body_nm: Option<[f64; 3]>,
    /// Most tilt of the body `z` axis from vertical before the failsafe
    /// lands the vehicle, rad; default none (the thesis starts at pi/4 and
    /// its attitude runs go further).
    pub max_tilt_rad: Option<f64>,
    /// Where the vehicle may fly; default a 1000 m radius cylinder up to 500 m.
    pub geofence: teleop_protocol::Geofence,
}

impl Default for EnvelopeConfig {
    fn default() -> Self {
        EnvelopeConfig {
            max_thrust_to_weight: 4.0,
            max_torque_body_nm: None,
            max_tilt_rad: None,
            geofence: teleop_protocol::Geofence::default(),
        }
    }
}

impl Default for FailsafeConfig {
    fn default() -> Self {
        FailsafeConfig {
            timeout_s: 0.5,
            descent_rate_m_s: 0.5,
            handback_holdoff_s: 0.5,
            handback_max_gap_s: 0.1,
            attitude_natural_freq_rad_s: 6.0,
            attitude_damping: 0.9,
            vertical_speed_gain_1_s: 2.0,
            touchdown_height_m: 0.0,
            max_apply_lead_s: 2.0,
            idle_timeout_s: 10.0,
            lease_s: 2.0,
        }
    }
}

/// Everything about one simulated vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VehicleConfig {
    /// Parameter preset: `thesis-ch5`, `lee-4.34` or `f450-1kg`; default `thesis-ch5`.
    pub preset: Preset,
    /// Overrides of the preset's true parameters; default none.
    pub params: ParamOverrides,
    /// Overrides applied on top of the true parameters in what the vehicle
    /// reports as its nominal model (to test model mismatch); default none.
    pub nominal_overrides: ParamOverrides,
    /// Actuation model; default ideal.
    pub actuation: ActuationConfig,
    /// Integrator (and motor loop) rate, Hz; default 1000. The step is rounded to whole nanoseconds.
    pub step_hz: f64,
    /// Translational equation: `full` (SPEC 4) or `simplified_ch4` (thesis 4.2); default `full`.
    pub translation: TranslationModel,
    /// Rotational equation: `rigid_body` (SPEC 4) or `thesis_euler` (the
    /// chapter-5 model (1.3): torques drive the Euler-angle rates, for
    /// reproducing chapter 5); default `rigid_body`.
    pub rotation: RotationModel,
    /// Force and torque disturbances; default none.
    pub disturbance: DisturbanceConfig,
    /// Ground plane at z = 0 (no falling through, resting on it); default false.
    pub ground_plane: bool,
    /// Initial state; default at rest at the origin, level.
    pub initial: InitialStateConfig,
    /// Sensor noise and bias; default exact.
    pub sensor: SensorConfig,
    /// State sampling and publishing rate, Hz; default 200.
    pub state_rate_hz: f64,
    /// Lost-link failsafe.
    pub failsafe: FailsafeConfig,
    /// Start armed (motors at hover, waiting for the ground's commands)
    /// instead of disarmed: for a scenario that places the vehicle in the
    /// air, as if it had been armed at t = 0 (a disarmed vehicle in the air
    /// falls). Simulated plants (`sim`, `px4-emu`) only; default false: a vehicle arms only on
    /// an authenticated Arm from the ground in control.
    pub armed_at_start: bool,
    /// What the vehicle armed at start applies until the ground's first
    /// command acts (`teleop_model::idle`): `hover_wrench` (default; hover
    /// thrust and zero torque, open loop, the thesis's initial history) or
    /// `hold_level` (hover thrust and a PD loop to level on its sensed
    /// attitude, so a torque the model misses cannot turn it over during the
    /// link's dead time). The vehicle says which in its info, and the replay
    /// predictor models it.
    pub idle_hold: IdleHold,
    /// Limits on commands and state.
    pub envelope: EnvelopeConfig,
    /// Vehicle clock against true time; default exact.
    pub clock: SimClock,
    /// Which plant the motor loop drives: `sim` (the simulated plant) or
    /// `px4-emu` (the Pixhawk backend over MAVLink, against the PX4 emulator
    /// on an in-memory link in lockstep); default `sim`.
    pub plant: PlantKind,
    /// MAVLink and offboard settings of the Pixhawk backend (and of the
    /// emulator behind it); used when `plant` is not `sim`.
    pub pixhawk: PixhawkConfig,
}

impl Default for VehicleConfig {
    fn default() -> Self {
        VehicleConfig {
            preset: Preset::ThesisCh5,
            params: ParamOverrides::default(),
            nominal_overrides: ParamOverrides::default(),
            actuation: ActuationConfig::default(),
            step_hz: 1000.0,
            translation: TranslationModel::Full,
            rotation: RotationModel::RigidBody,
            disturbance: DisturbanceConfig::default(),
            ground_plane: false,
            initial: InitialStateConfig::default(),
            sensor: SensorConfig::default(),
            state_rate_hz: 200.0,
            failsafe: FailsafeConfig::default(),
            armed_at_start: false,
            idle_hold: IdleHold::HoverWrench,
            envelope: EnvelopeConfig::default(),
            clock: SimClock::default(),
            plant: PlantKind::Sim,
            pixhawk: PixhawkConfig::default(),
        }
    }
}

impl VehicleConfig {
    /// The true parameters: preset plus `params`.
    pub fn params(&self) -> VehicleParams {
        self.params.apply(self.preset.params())
    }

    /// The parameters the vehicle reports: true ones plus `nominal_overrides`.
    pub fn nominal_params(&self) -> VehicleParams {
        self.nominal_overrides.apply(self.params())
    }

    /// The nominal model as the protocol carries it.
    pub fn nominal(&self) -> NominalParams {
        self.nominal_params().nominal()
    }

    /// Step length in integer nanoseconds.
    pub fn step_ns(&self) -> i64 {
        (1e9 / self.step_hz).round().max(1.0) as i64
    }

    /// State sample period in integer nanoseconds.
    pub fn state_period_ns(&self) -> i64 {
        (1e9 / self.state_rate_hz).round().max(1.0) as i64
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        self.params().validate("params")?;
        self.nominal_params().validate("nominal_overrides")?;
        let a = &self.actuation;
        check::non_negative("actuation.motor_time_constant_s", a.motor_time_constant_s)?;
        check::non_negative("actuation.rotor_inertia_kg_m2", a.rotor_inertia_kg_m2)?;
        check::within("step_hz", self.step_hz, 1.0, 1e6)?;
        self.disturbance.force.validate("disturbance.force")?;
        self.disturbance.torque.validate("disturbance.torque")?;
        let i = &self.initial;
        check::finite3("initial.position_m", &i.position_m)?;
        check::finite3("initial.velocity_m_s", &i.velocity_m_s)?;
        check::finite3("initial.euler_zyx_rad", &i.euler_zyx_rad)?;
        check::finite3("initial.omega_body_rad_s", &i.omega_body_rad_s)?;
        self.sensor.validate("sensor")?;
        check::positive("state_rate_hz", self.state_rate_hz)?;
        if self.state_rate_hz > self.step_hz {
            return Err(ConfigError::invalid("state_rate_hz", "must not exceed step_hz", self.state_rate_hz));
        }
        let f = &self.failsafe;
        check::positive("failsafe.timeout_s", f.timeout_s)?;
        check::non_negative("failsafe.descent_rate_m_s", f.descent_rate_m_s)?;
        check::non_negative("failsafe.handback_holdoff_s", f.handback_holdoff_s)?;
        check::positive("failsafe.handback_max_gap_s", f.handback_max_gap_s)?;
        check::positive("failsafe.attitude_natural_freq_rad_s", f.attitude_natural_freq_rad_s)?;
        check::positive("failsafe.attitude_damping", f.attitude_damping)?;
        check::positive("failsafe.vertical_speed_gain_1_s", f.vertical_speed_gain_1_s)?;
        check::finite("failsafe.touchdown_height_m", f.touchdown_height_m)?;
        check::positive("failsafe.max_apply_lead_s", f.max_apply_lead_s)?;
        check::positive("failsafe.idle_timeout_s", f.idle_timeout_s)?;
        check::positive("failsafe.lease_s", f.lease_s)?;
        if f.lease_s < f.timeout_s {
            return Err(ConfigError::invalid(
                "failsafe.lease_s",
                "must be at least failsafe.timeout_s",
                f.lease_s,
            ));
        }
        let e = &self.envelope;
        check::positive("envelope.max_thrust_to_weight", e.max_thrust_to_weight)?;
        if let Some(t) = e.max_torque_body_nm {
            for v in t {
                check::positive("envelope.max_torque_body_nm", v)?;
            }
        }
        if let Some(tilt) = e.max_tilt_rad {
            check::within("envelope.max_tilt_rad", tilt, 0.0, std::f64::consts::PI)?;
        }
        if let Some(problem) = e.geofence.problem() {
            return Err(ConfigError::invalid("envelope.geofence", problem, e.geofence.radius_m));
        }
        if self.armed_at_start && self.plant == PlantKind::Pixhawk {
            return Err(ConfigError::invalid(
                "armed_at_start",
                "is for simulated plants (sim, px4-emu) only: a real autopilot arms on the ground's Arm",
                1.0,
            ));
        }
        if self.idle_hold == IdleHold::HoldLevel && !self.armed_at_start {
            return Err(ConfigError::invalid(
                "idle_hold",
                "= \"hold_level\" is for a vehicle armed at start in the air (set armed_at_start = true); \
                 armed by the ground, on the ground, it idles at zero thrust",
                self.idle_hold,
            ));
        }
        self.pixhawk.validate("pixhawk")?;
        self.clock.validate("clock")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_scenario_section_parses_with_defaults_and_round_trips() {
        let text = r#"
            preset = "lee-4.34"
            step_hz = 1000.0
            translation = "simplified_ch4"
            [params]
            r_g_body_m = [0.02, 0.02, 0.01]
            [actuation]
            kind = "motors"
            [disturbance.force]
            kind = "atan_ramp"
            [disturbance.torque]
            kind = "constant"
            value = [0.13, 0.2, 0.26]
            [initial]
            euler_zyx_rad = [0.785, 0.785, 0.785]
            [failsafe]
            timeout_s = 0.3
            [clock]
            offset_s = 1.5
        "#;
        let c: VehicleConfig = toml::from_str(text).unwrap();
        c.validate().unwrap();
        assert_eq!(c.preset, Preset::Lee434);
        assert_eq!(c.params().r_g_body_m, [0.02, 0.02, 0.01]);
        assert_eq!(c.params().mass_kg, 4.34);
        assert_eq!(c.actuation.kind, ActuationKind::Motors);
        assert_eq!(c.actuation.motor_time_constant_s, 0.02);
        assert_eq!(c.failsafe.timeout_s, 0.3);
        assert_eq!(c.failsafe.descent_rate_m_s, 0.5);
        assert_eq!(c.state_rate_hz, 200.0);
        let back: VehicleConfig = toml::from_str(&toml::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        assert!(toml::from_str::<VehicleConfig>("stepp_hz = 1000.0").is_err());
        assert!(toml::from_str::<VehicleConfig>("preset = \"no-such\"").is_err());
    }

    #[test]
    fn validation_names_the_offending_field() {
        let mut c = VehicleConfig { state_rate_hz: 2000.0, ..Default::default() };
        assert!(c.validate().unwrap_err().to_string().starts_with("state_rate_hz must not exceed step_hz"));
        c.state_rate_hz = 200.0;
        c.failsafe.timeout_s = -1.0;
        assert!(c.validate().unwrap_err().to_string().starts_with("failsafe.timeout_s must be positive"));
        c.failsafe.timeout_s = 0.5;
        c.nominal_overrides.mass_kg = Some(0.0);
        assert!(c.validate().unwrap_err().to_string().starts_with("nominal_overrides.mass_kg"));
        c.nominal_overrides.mass_kg = Some(0.5);
        c.validate().unwrap();
        // The nominal model reports the override, the truth keeps the preset.
        assert_eq!((c.nominal().mass_kg, c.params().mass_kg), (0.5, 0.468));
        assert_eq!(c.step_ns(), 1_000_000);
        assert_eq!(c.state_period_ns(), 5_000_000);
    }
}
