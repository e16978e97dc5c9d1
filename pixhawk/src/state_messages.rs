//! A rigid-body state as PX4 reports it: ATTITUDE_QUATERNION and
//! LOCAL_POSITION_NED, in NED/FRD through [`crate::frames`]. One place for
//! the PX4 emulator (its estimator's output) and the ground's GCS endpoint
//! (the state it measured).

use crate::frames::{frd_from_flu_vector, ned_from_enu_vector, px4_wxyz_from_world_from_body};
use mavlink::dialects::common::*;
use teleop_model::RigidBodyState;

/// ATTITUDE_QUATERNION: FRD body to NED, body rates in FRD.
pub fn attitude_quaternion(state: &RigidBodyState, time_boot_ms: u32) -> MavMessage {
    let q = px4_wxyz_from_world_from_body(&state.world_from_body);
    let w = frd_from_flu_vector(&state.omega_body_rad_s);
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms,
        q1: q[0] as f32,
        q2: q[1] as f32,
        q3: q[2] as f32,
        q4: q[3] as f32,
        rollspeed: w.x as f32,
        pitchspeed: w.y as f32,
        yawspeed: w.z as f32,
        repr_offset_q: [0.0; 4],
    })
}

/// LOCAL_POSITION_NED: position and velocity in the local NED frame.
pub fn local_position_ned(state: &RigidBodyState, time_boot_ms: u32) -> MavMessage {
    let p = ned_from_enu_vector(&state.position_m);
    let v = ned_from_enu_vector(&state.velocity_m_s);
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        vx: v.x as f32,
        vy: v.y as f32,
        vz: v.z as f32,
    })
}
