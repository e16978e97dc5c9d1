//! Pilot to ground: a [`Setpoint`] for one vehicle. The pilot never
//! commands a vehicle; the ground in control does.

use bincode::{Decode, Encode};
use serde::{Deserialize, Serialize};

/// What a pilot asks of the ground besides the setpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Encode, Decode)]
pub enum PilotRequest {
    /// Fly to the setpoint.
    #[default]
    None,
    /// Arm the vehicle (the ground sends the Arm if it holds control).
    Arm,
    /// Disarm the vehicle now.
    Disarm,
    /// Land: descend from the setpoint's horizontal position to the
    /// ground plane, and disarm at touchdown (the ground's part, as the
    /// rest: the vehicle sees Fly commands, then a Disarm).
    Land,
}

/// A pilot's setpoint for one vehicle (world frame), read by the ground:
/// the pilot never commands the vehicle itself, the ground in control does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct Setpoint {
    pub seq: u64,
    pub position_m: [f64; 3],
    pub yaw_rad: f64,
    pub request: PilotRequest,
}

/// Everything a pilot may send its ground.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PilotToGround {
    Setpoint(Setpoint),
}
