//! What an armed vehicle applies before the ground's first command acts:
//! the one description that the vehicle flies and the ground's replay
//! predictor models, so the dead time of a delayed link (the forward delay
//! plus the playout delay, from arming to the first command's apply time)
//! is predicted as it is flown.
//!
//! A vehicle armed in the air either holds the hover wrench open loop (the
//! thesis's runs: thrust `m g`, zero torque, so the initial attitude is kept
//! but any torque the model misses, such as a centre-of-gravity offset's
//! `m g r_G x R^T e3`, turns it freely) or holds level with a proportional
//! and derivative attitude loop on its own sensed state. Heading is not
//! held, only the yaw rate damped, so the law needs nothing but the state.

use crate::frames::{e3, GRAVITY_M_S2};
use crate::{RigidBodyState, Wrench};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// Natural frequency of the level hold, rad/s (about 10 Hz, well below the
/// motor loop's 1 kHz). A CG offset tilts the held vehicle by `m g r_G /
/// (I w^2)`, and it drifts sideways with that tilt until the first command
/// acts (two delays and the replay's idle learning, 1.5 s at 0.5 s each
/// way). At 60 rad/s a 2 cm offset on chapter 4's 1 kg, 0.006 kg m^2
/// vehicle tilts it by 0.009 rad and it drifts about 0.1 m; at the earlier
/// 20 rad/s it tilted 0.08 rad and drifted 0.8 m, which chapter 4's
/// adaptive law then had to recover from (issue 18).
pub const LEVEL_HOLD_NATURAL_FREQ_RAD_S: f64 = 60.0;
/// Damping ratio of the level hold.
pub const LEVEL_HOLD_DAMPING: f64 = 0.9;

/// The armed vehicle's wrench before its first command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IdleHold {
    /// Hover thrust, zero torque, open loop (the thesis's initial history).
    #[default]
    HoverWrench,
    /// Hover thrust and a PD loop to level on the sensed attitude:
    /// `tau = I (w^2 (e3 x R^T e3) - 2 zeta w Omega)`, per axis with the
    /// nominal inertia diagonal.
    HoldLevel,
}

impl IdleHold {
    /// The wrench at `state` for a vehicle of nominal mass `mass_kg` and
    /// inertia diagonal `inertia_diag_kg_m2` (body frame), armed in the air.
    pub fn wrench(&self, mass_kg: f64, inertia_diag_kg_m2: &Vector3<f64>, state: &RigidBodyState) -> Wrench {
        let thrust_n = mass_kg * GRAVITY_M_S2;
        let torque_body_nm = match self {
            IdleHold::HoverWrench => Vector3::zeros(),
            IdleHold::HoldLevel => {
                let w = LEVEL_HOLD_NATURAL_FREQ_RAD_S;
                let up_in_body = state.world_from_body.transpose() * e3();
                // Body z toward world up: the axis e3 x (R^T e3), of length
                // sin(tilt); no heading term.
                let tilt = e3().cross(&up_in_body);
                inertia_diag_kg_m2
                    .component_mul(&(w * w * tilt - 2.0 * LEVEL_HOLD_DAMPING * w * state.omega_body_rad_s))
            }
        };
        Wrench { thrust_n, torque_body_nm }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::rotation_about;

    #[test]
    fn hold_level_torques_back_toward_level_and_damps_the_rates() {
        let inertia = Vector3::new(0.006, 0.008, 0.015);
        // Rolled +0.3 rad about body x: the torque about x is negative,
        // I_x w^2 sin(0.3) in size (exact: the tilt axis is x alone).
        let rolled =
            RigidBodyState { world_from_body: rotation_about(&Vector3::x(), 0.3), ..Default::default() };
        let w = IdleHold::HoldLevel.wrench(1.0, &inertia, &rolled);
        let w2 = LEVEL_HOLD_NATURAL_FREQ_RAD_S * LEVEL_HOLD_NATURAL_FREQ_RAD_S;
        let expected = -0.006 * w2 * 0.3f64.sin();
        assert!((w.torque_body_nm.x - expected).abs() < 1e-12, "{w:?}");
        assert!(w.torque_body_nm.y.abs() < 1e-12 && w.torque_body_nm.z.abs() < 1e-12);
        assert!((w.thrust_n - GRAVITY_M_S2).abs() < 1e-12);
        // Level, yawed, spinning about z: no tilt torque, the rate damped.
        let spinning = RigidBodyState {
            world_from_body: rotation_about(&Vector3::z(), 1.0),
            omega_body_rad_s: Vector3::new(0.0, 0.0, 2.0),
            ..Default::default()
        };
        let w = IdleHold::HoldLevel.wrench(1.0, &inertia, &spinning);
        assert!(
            (w.torque_body_nm.z + 0.015 * 2.0 * LEVEL_HOLD_DAMPING * LEVEL_HOLD_NATURAL_FREQ_RAD_S * 2.0)
                .abs()
                < 1e-12,
            "{w:?}"
        );
        assert!(w.torque_body_nm.xy().norm() < 1e-12);
        // The open-loop hold never torques.
        assert_eq!(IdleHold::HoverWrench.wrench(1.0, &inertia, &rolled).torque_body_nm, Vector3::zeros());
    }
}
