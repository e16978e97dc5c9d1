//! Chapter 6: predictor-feedback attitude stabilisation (proposition 6.5),
//! `U = -k_R e_R(R_P) - k_Omega P + P x I P`. The prediction `(R_P, P)` of
//! the state `D` ahead is made by the ground's predictor and arrives as the
//! `state` argument (SPEC 9 item 9: `e_R` of the predicted attitude), so the
//! law itself is memoryless. Fed the current state it is the non-predictive
//! law of proposition 6.1.

use super::geometric::positive_or;
use super::geometric_common::{attitude_error, check_positive, diag, finite_or_zero, ConfigError};
use super::{Controller, ReferenceSample};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use teleop_model::frames::{e3, rotation_about, GRAVITY_M_S2};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// Gains of the chapter 6 law. The thesis writes `k_R = 1` and never states
/// `k_Omega`; SPEC section 6 explains why its comparison needs Lee et al.'s
/// gains for this inertia, the defaults here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictorFeedbackConfig {
    /// `k_R`, N m per unit `e_R` (with `K = I`) (default 8.81).
    pub attitude_gain_nm: f64,
    /// `k_Omega`, N m s/rad (default 2.54).
    pub angular_rate_gain_nm_s_rad: f64,
    /// Thrust `m |a_d + g e3|` from the reference instead of hover thrust
    /// `m g` (default false: attitude-only, as in chapter 6).
    pub thrust_from_reference: bool,
}

impl Default for PredictorFeedbackConfig {
    fn default() -> Self {
        PredictorFeedbackConfig {
            attitude_gain_nm: 8.81,
            angular_rate_gain_nm_s_rad: 2.54,
            thrust_from_reference: false,
        }
    }
}

impl PredictorFeedbackConfig {
    /// Both gains finite and positive.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("attitude_gain_nm", &[self.attitude_gain_nm])?;
        check_positive("angular_rate_gain_nm_s_rad", &[self.angular_rate_gain_nm_s_rad])?;
        Ok(())
    }
}

/// The chapter 6 controller; the desired attitude is `R_d = Rz(yaw_d)`
/// (`I` for the thesis's zero yaw), `Omega_d = 0`.
#[derive(Debug, Clone)]
pub struct PredictorFeedbackController {
    config: PredictorFeedbackConfig,
    mass_kg: f64,
    inertia: Matrix3<f64>,
}

impl PredictorFeedbackController {
    pub fn new(config: &PredictorFeedbackConfig, nominal: &NominalParams) -> PredictorFeedbackController {
        PredictorFeedbackController {
            config: config.clone(),
            mass_kg: positive_or(nominal.mass_kg, 1.0),
            inertia: diag(&nominal.inertia_diag_kg_m2.map(|i| positive_or(i, 1.0))),
        }
    }

    fn desired(reference: &ReferenceSample) -> Matrix3<f64> {
        if reference.yaw_rad.is_finite() {
            rotation_about(&Vector3::z(), reference.yaw_rad)
        } else {
            Matrix3::identity()
        }
    }

    /// `U = -k_R R_d^T e_R(R_P) - k_Omega P + P x I P` on the (predicted)
    /// state, `K = I` (section 6.2.2).
    pub fn torque(&self, predicted: &RigidBodyState, world_from_desired: &Matrix3<f64>) -> Vector3<f64> {
        let err = attitude_error(&predicted.world_from_body, world_from_desired, &[1.0; 3]);
        let p = predicted.omega_body_rad_s;
        finite_or_zero(
            -self.config.attitude_gain_nm * world_from_desired.transpose() * err.e_r
                - self.config.angular_rate_gain_nm_s_rad * p
                + p.cross(&(self.inertia * p)),
        )
    }

    /// `V = Omega^T I Omega / 2 + k_R Psi` (`K = I`): the Lyapunov function
    /// of proposition 6.1 (its derivative is `-k_Omega |Omega|^2` for `D = 0`).
    pub fn lyapunov(&self, state: &RigidBodyState, world_from_desired: &Matrix3<f64>) -> f64 {
        let err = attitude_error(&state.world_from_body, world_from_desired, &[1.0; 3]);
        let w = state.omega_body_rad_s;
        0.5 * w.dot(&(self.inertia * w)) + self.config.attitude_gain_nm * err.psi
    }
}

impl Controller for PredictorFeedbackController {
    fn command(&mut self, _t: Time, state: &RigidBodyState, reference: &ReferenceSample) -> Wrench {
        let r_d = Self::desired(reference);
        let thrust_n = if self.config.thrust_from_reference {
            (self.mass_kg * (reference.acceleration_m_s2 + GRAVITY_M_S2 * e3())).norm()
        } else {
            self.mass_kg * GRAVITY_M_S2
        };
        Wrench {
            thrust_n: if thrust_n.is_finite() { thrust_n } else { self.mass_kg * GRAVITY_M_S2 },
            torque_body_nm: self.torque(state, &r_d),
        }
    }

    fn name(&self) -> &'static str {
        "predictor_feedback"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zero_error_commands_exact_hover() {
        // f = m g, tau = 0 exactly at R = R_d, Omega = 0.
        let n = NominalParams {
            mass_kg: 4.34,
            inertia_diag_kg_m2: [0.082, 0.0845, 0.1377],
            arm_m: 0.315,
            thrust_coeff_n_s2: 1e-5,
            drag_coeff_nm_s2: 1e-7,
            motor_speed_min_rad_s: 0.0,
            motor_speed_max_rad_s: 2000.0,
        };
        let mut c = PredictorFeedbackController::new(&PredictorFeedbackConfig::default(), &n);
        let r = ReferenceSample::hover(Vector3::zeros(), 0.3);
        let s = RigidBodyState { world_from_body: rotation_about(&Vector3::z(), 0.3), ..Default::default() };
        let w = c.command(Time::ZERO, &s, &r);
        assert!((w.thrust_n - 4.34 * GRAVITY_M_S2).abs() < 1e-12);
        assert!(w.torque_body_nm.norm() < 1e-12);
    }

    #[test]
    fn validate_names_the_field() {
        let err = PredictorFeedbackConfig { angular_rate_gain_nm_s_rad: 0.0, ..Default::default() }
            .validate()
            .unwrap_err();
        assert!(err.to_string().contains("angular_rate_gain_nm_s_rad"));
    }
}
