//! PX4's normalised actuator controls (group 0) against newtons and
//! newton-metres, through the vehicle's configured limits (SPEC section 1
//! "+" layout): full throttle is all four rotors at `w_max`,
//! `max thrust = 4 k_t w_max^2`; full roll (pitch) torque is one rotor of
//! the pair at `w_max` and the other stopped, `l k_t w_max^2`; full yaw is
//! one spin pair at `w_max`, the other stopped, `2 k_d w_max^2`. PX4's
//! mixer with `THR_MDL_FAC = 1` is linear in thrust, so these maps are
//! linear and the emulator's inverse matches the backend's forward map.
//! `w_min` is not modelled here (PX4's idle output plays its part).

use crate::frames::{flu_from_frd_vector, frd_from_flu_vector};
use nalgebra::Vector3;
use teleop_model::actuation::Mixer;
use teleop_model::params::VehicleParams;
use teleop_model::state::Wrench;

/// What the actuators of one vehicle can give at most.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActuatorLimits {
    /// Collective thrust at full throttle, N.
    pub max_thrust_n: f64,
    /// Torque at full normalised roll/pitch/yaw, per body axis (magnitude), N m.
    pub max_torque_nm: Vector3<f64>,
}

/// PX4 actuator-control group 0: `[roll, pitch, yaw]` about the FRD body
/// axes in [-1, 1], throttle in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NormalizedControls {
    pub roll_pitch_yaw_frd: [f64; 3],
    pub throttle: f64,
}

impl NormalizedControls {
    /// The eight floats of SET_ACTUATOR_CONTROL_TARGET group 0 (indices 0-3;
    /// the rest unused).
    pub fn to_group0(&self) -> [f32; 8] {
        let [r, p, y] = self.roll_pitch_yaw_frd;
        [r as f32, p as f32, y as f32, self.throttle as f32, 0.0, 0.0, 0.0, 0.0]
    }

    /// From received group-0 floats, clamped to their ranges as PX4 does;
    /// non-finite entries read as 0.
    pub fn from_group0(controls: &[f32; 8]) -> NormalizedControls {
        let c = |i: usize, lo: f64, hi: f64| {
            let v = controls[i] as f64;
            if v.is_finite() {
                v.clamp(lo, hi)
            } else {
                0.0
            }
        };
        NormalizedControls {
            roll_pitch_yaw_frd: [c(0, -1.0, 1.0), c(1, -1.0, 1.0), c(2, -1.0, 1.0)],
            throttle: c(3, 0.0, 1.0),
        }
    }
}

impl ActuatorLimits {
    /// From the mixer's forward model (the one statement of the "+"
    /// layout): all four rotors at `w_max` for thrust; for roll (pitch) the
    /// rotor that rolls (pitches) positive alone at `w_max`; for yaw the
    /// positive-yaw spin pair at `w_max`.
    pub fn from_params(p: &VehicleParams) -> ActuatorLimits {
        let mixer = Mixer::from_params(p);
        let w = p.motor_speed_max_rad_s;
        let at = |speeds: [f64; 4]| mixer.wrench_from_speeds(&speeds);
        ActuatorLimits {
            max_thrust_n: at([w; 4]).thrust_n,
            max_torque_nm: Vector3::new(
                at([0.0, w, 0.0, 0.0]).torque_body_nm.x,
                at([0.0, 0.0, w, 0.0]).torque_body_nm.y,
                at([0.0, w, 0.0, w]).torque_body_nm.z,
            ),
        }
    }

    /// Normalises a wrench (thrust along +b3, FLU torque) to PX4 controls,
    /// clamping each channel to its range; the flag says whether any was
    /// clamped (saturation is reported, never silent). A non-finite wrench
    /// gives zero controls and the flag.
    pub fn normalize(&self, wrench: &Wrench) -> (NormalizedControls, bool) {
        if !wrench.is_finite() {
            return (NormalizedControls::default(), true);
        }
        let frd = frd_from_flu_vector(&wrench.torque_body_nm);
        let mut saturated = false;
        let mut clamp = |v: f64, lo: f64, hi: f64| {
            let c = v.clamp(lo, hi);
            saturated |= c != v;
            c
        };
        let rpy = [
            clamp(frd.x / self.max_torque_nm.x, -1.0, 1.0),
            clamp(frd.y / self.max_torque_nm.y, -1.0, 1.0),
            clamp(frd.z / self.max_torque_nm.z, -1.0, 1.0),
        ];
        let throttle = clamp(wrench.thrust_n / self.max_thrust_n, 0.0, 1.0);
        (NormalizedControls { roll_pitch_yaw_frd: rpy, throttle }, saturated)
    }

    /// The wrench normalised controls stand for (the inverse of [`Self::normalize`] within range).
    pub fn wrench_from_controls(&self, c: &NormalizedControls) -> Wrench {
        let [r, p, y] = c.roll_pitch_yaw_frd;
        let frd = Vector3::new(r, p, y).component_mul(&self.max_torque_nm);
        Wrench { thrust_n: c.throttle * self.max_thrust_n, torque_body_nm: flu_from_frd_vector(&frd) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_model::params::Preset;

    #[test]
    fn limits_follow_the_rotor_constants_and_normalisation_inverts() {
        let p = Preset::F4501kg.params();
        let l = ActuatorLimits::from_params(&p);
        let w2 = p.motor_speed_max_rad_s.powi(2);
        // The closed forms of the "+" layout, to rounding (the mixer sums
        // four squared speeds: a few ulps, 1e-14 relative is ample).
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-14 * b.abs();
        assert!(close(l.max_thrust_n, 4.0 * p.thrust_coeff_n_s2 * w2), "{l:?}");
        assert!(close(l.max_torque_nm.x, p.arm_m * p.thrust_coeff_n_s2 * w2), "{l:?}");
        assert!(close(l.max_torque_nm.y, p.arm_m * p.thrust_coeff_n_s2 * w2), "{l:?}");
        assert!(close(l.max_torque_nm.z, 2.0 * p.drag_coeff_nm_s2 * w2), "{l:?}");
        // F450: about 31.8 N at full throttle (thrust-to-weight 3.2).
        assert!((l.max_thrust_n - 31.8).abs() < 0.1, "{}", l.max_thrust_n);
        let w = Wrench { thrust_n: 9.81, torque_body_nm: Vector3::new(0.3, -0.2, 0.05) };
        let (c, sat) = l.normalize(&w);
        assert!(!sat);
        // FRD: pitch and yaw change sign.
        assert!(
            c.roll_pitch_yaw_frd[0] > 0.0 && c.roll_pitch_yaw_frd[1] > 0.0 && c.roll_pitch_yaw_frd[2] < 0.0
        );
        let back = l.wrench_from_controls(&c);
        // Division then multiplication: round-off only.
        assert!((back.thrust_n - w.thrust_n).abs() < 1e-12);
        assert!((back.torque_body_nm - w.torque_body_nm).norm() < 1e-12);
        // Through the f32 wire floats: relative error of f32 (6e-8) on values up to 1.
        let wire = NormalizedControls::from_group0(&c.to_group0());
        assert!((l.wrench_from_controls(&wire).thrust_n - w.thrust_n).abs() < 1e-5);
    }

    #[test]
    fn out_of_range_requests_saturate_and_say_so() {
        let l = ActuatorLimits::from_params(&Preset::F4501kg.params());
        let (c, sat) =
            l.normalize(&Wrench { thrust_n: 100.0, torque_body_nm: Vector3::new(0.0, 0.0, -50.0) });
        assert!(sat);
        assert_eq!(c.throttle, 1.0);
        assert_eq!(c.roll_pitch_yaw_frd, [0.0, 0.0, 1.0]);
        let (c, sat) = l.normalize(&Wrench { thrust_n: -1.0, torque_body_nm: Vector3::zeros() });
        assert!(sat && c.throttle == 0.0);
        let (c, sat) = l.normalize(&Wrench { thrust_n: f64::NAN, torque_body_nm: Vector3::zeros() });
        assert!(sat && c == NormalizedControls::default());
        // Received garbage is clamped the way PX4 clamps it.
        let c = NormalizedControls::from_group0(&[2.0, -3.0, f32::NAN, 1.5, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(c.roll_pitch_yaw_frd, [1.0, -1.0, 0.0]);
        assert_eq!(c.throttle, 1.0);
    }
}
