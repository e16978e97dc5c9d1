//! The plant behind the motor loop. The simulated plant is the first
//! implementation; a Pixhawk/MAVLink backend (the autopilot integrates
//! itself; the backend sends the wrench and reads the state back) implements
//! the same trait, so [`crate::VehicleCore`] does not change.

use crate::config::VehicleConfig;
use crate::error::ConfigError;
use crate::pixhawk_config::PlantKind;
use crate::plant::sim::SimulatedPlant;
use crate::state::{RigidBodyState, Wrench};
use teleop_protocol::{Capabilities, NominalParams};

/// What the motor loop asks of the plant for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantInput {
    /// Produce this collective thrust and body torque (as well as the actuation can).
    Wrench(Wrench),
    /// The vehicle's own lost-link failsafe is flying (SPEC: "on link loss
    /// the vehicle's failsafe takes over"): this wrench from the onboard
    /// loop. A plant driven directly (the simulated one) applies it like
    /// [`PlantInput::Wrench`]; an autopilot (the Pixhawk backend) stops
    /// streaming ground setpoints instead, so its own offboard-loss
    /// failsafe (`COM_OF_LOSS_T`) acts.
    Failsafe(Wrench),
    /// Motors off (disarmed): rotor speed commands go to zero.
    MotorsOff,
}

impl PlantInput {
    /// The wrench asked for (ground or failsafe), `None` with motors off.
    pub fn wrench(&self) -> Option<Wrench> {
        match self {
            PlantInput::Wrench(w) | PlantInput::Failsafe(w) => Some(*w),
            PlantInput::MotorsOff => None,
        }
    }
}

/// How well one step's request was met.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ActuationReport {
    /// The request exceeded what the actuators can give.
    pub saturated: bool,
    /// `|requested thrust - allocated thrust|`, N (before motor lag).
    pub thrust_shortfall_n: f64,
    /// `|requested torque - allocated torque|` (Euclidean norm), N m.
    pub torque_shortfall_nm: f64,
}

/// Static description of a backend.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BackendInfo {
    /// The model the vehicle reports to the ground.
    pub nominal: NominalParams,
    pub capabilities: Capabilities,
}

/// A plant driven in fixed steps by the motor loop.
pub trait PlantBackend: Send {
    /// Applies `input` for `dt_s` seconds of the vehicle clock and advances the plant.
    fn step(&mut self, dt_s: f64, input: &PlantInput) -> ActuationReport;
    /// One (possibly noisy) measurement of the current state.
    fn sample(&mut self) -> RigidBodyState;
    /// The true state, where the backend knows it (simulation only).
    fn truth(&self) -> Option<RigidBodyState>;
    fn info(&self) -> BackendInfo;
    /// Current rotor speeds 1..4, rad/s (zeros where not modelled).
    fn motor_speeds_rad_s(&self) -> [f64; 4];
    /// The wrench acting on the plant now (after mixing, saturation and lag).
    fn applied_wrench(&self) -> Wrench;
}

/// Builds one lockstep vehicle's plant from its settings and seed. The
/// lockstep runtime takes one (`teleop_scenarios::RunOptions::plant`) so that
/// it builds without MAVLink: [`sim_plant`] by default, and
/// `teleop_pixhawk::lockstep_plant` (which adds `px4-emu`) from the binary.
pub type PlantFactory = fn(&VehicleConfig, u64) -> Result<Box<dyn PlantBackend>, ConfigError>;

/// The plant this crate has: the simulated rigid body (`vehicle.plant =
/// "sim"`). Any other plant is refused with where to find it.
pub fn sim_plant(config: &VehicleConfig, seed: u64) -> Result<Box<dyn PlantBackend>, ConfigError> {
    match config.plant {
        PlantKind::Sim => Ok(Box::new(SimulatedPlant::new(config, seed)?)),
        other => Err(ConfigError::invalid(
            "plant",
            "the Pixhawk plants are teleop_pixhawk's: run through `teleop`, or pass \
             teleop_pixhawk::lockstep_plant as RunOptions::plant",
            other,
        )),
    }
}
