//! Chapter 7: finite-time geometric tracking: torque (7.15) with the last
//! term as SPEC 9 item 8 corrects it, force (7.34), thrust (7.20), both with
//! `|.|` replaced by `|.| + epsilon` to remove the singularity at zero error.

use super::geometric::positive_or;
use super::geometric_common::{
    attitude_error, check_positive, desired_attitude, diag, elapsed_s, finite_or_zero, heading_from_yaw,
    AttitudeTarget, CommandFilter, ConfigError,
};
use super::{Controller, ReferenceSample};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use teleop_model::frames::{e3, hat, GRAVITY_M_S2};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// Gains of the chapter 7 controller; defaults are table 7.1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FiniteTimeConfig {
    /// `K_x` diagonal, N/m (default 2).
    pub position_gain_n_m: [f64; 3],
    /// `K_p` diagonal on the composite error `p = e_v + e_x |e_x|^(alpha-1)`
    /// (default 2).
    pub composite_position_gain: [f64; 3],
    /// `K` diagonal of `Psi`, N m (default 1).
    pub attitude_gain_nm: [f64; 3],
    /// `K_l` diagonal on the composite error
    /// `l = e_Omega + R_d^T e_R |e_R|^(alpha-1)` (default 2).
    pub composite_attitude_gain: [f64; 3],
    /// `alpha`, the exponent, within (0, 1) (default 0.8).
    pub alpha: f64,
    /// `epsilon` added to every norm raised to a negative power (default 0.001).
    pub epsilon: f64,
    /// `T_bar` diagonal of the chapter 4 command filter, 1/s (default 50).
    pub command_filter_rate_per_s: [f64; 3],
}

impl Default for FiniteTimeConfig {
    fn default() -> Self {
        FiniteTimeConfig {
            position_gain_n_m: [2.0; 3],
            composite_position_gain: [2.0; 3],
            attitude_gain_nm: [1.0; 3],
            composite_attitude_gain: [2.0; 3],
            alpha: 0.8,
            epsilon: 0.001,
            command_filter_rate_per_s: [50.0; 3],
        }
    }
}

impl FiniteTimeConfig {
    /// Gains positive, `alpha` in (0, 1), `epsilon > 0`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("position_gain_n_m", &self.position_gain_n_m)?;
        check_positive("composite_position_gain", &self.composite_position_gain)?;
        check_positive("attitude_gain_nm", &self.attitude_gain_nm)?;
        check_positive("composite_attitude_gain", &self.composite_attitude_gain)?;
        if !(self.alpha.is_finite() && self.alpha > 0.0 && self.alpha < 1.0) {
            return Err(ConfigError::invalid("alpha", format!("must be within (0, 1), got {}", self.alpha)));
        }
        check_positive("epsilon", &[self.epsilon])?;
        check_positive("command_filter_rate_per_s", &self.command_filter_rate_per_s)?;
        Ok(())
    }
}

/// The chapter 7 controller.
#[derive(Debug, Clone)]
pub struct FiniteTimeController {
    config: FiniteTimeConfig,
    mass_kg: f64,
    inertia: Matrix3<f64>,
    filter: CommandFilter,
    prev: Option<Time>,
}

impl FiniteTimeController {
    pub fn new(config: &FiniteTimeConfig, nominal: &NominalParams) -> FiniteTimeController {
        FiniteTimeController {
            config: config.clone(),
            mass_kg: positive_or(nominal.mass_kg, 1.0),
            inertia: diag(&nominal.inertia_diag_kg_m2.map(|i| positive_or(i, 1.0))),
            filter: CommandFilter::new(config.command_filter_rate_per_s),
            prev: None,
        }
    }

    /// `(|v| + epsilon)^(alpha - 1)`.
    fn soft_pow(&self, norm: f64) -> f64 {
        (norm + self.config.epsilon).powf(self.config.alpha - 1.0)
    }

    /// The composite attitude error `l` (7.4), rad/s.
    pub fn composite_attitude_error(&self, state: &RigidBodyState, target: &AttitudeTarget) -> Vector3<f64> {
        let err =
            attitude_error(&state.world_from_body, &target.world_from_desired, &self.config.attitude_gain_nm);
        let e_w = state.omega_body_rad_s - target.omega_d_rad_s;
        e_w + target.world_from_desired.transpose() * err.e_r * self.soft_pow(err.e_r.norm())
    }

    /// The composite translational error `p` (7.18), m/s.
    pub fn composite_position_error(
        &self,
        state: &RigidBodyState,
        reference: &ReferenceSample,
    ) -> Vector3<f64> {
        let e_x = state.position_m - reference.position_m;
        let e_v = state.velocity_m_s - reference.velocity_m_s;
        e_v + e_x * self.soft_pow(e_x.norm())
    }

    /// Torque (7.15) (last term per SPEC 9 item 8).
    pub fn attitude_torque(&self, state: &RigidBodyState, target: &AttitudeTarget) -> Vector3<f64> {
        let a = self.config.alpha;
        let eps = self.config.epsilon;
        let i = &self.inertia;
        let r_d = &target.world_from_desired;
        let err = attitude_error(&state.world_from_body, r_d, &self.config.attitude_gain_nm);
        let w = state.omega_body_rad_s;
        let e_w = w - target.omega_d_rad_s;
        let n_er = err.e_r.norm();
        let pw = self.soft_pow(n_er);
        let l = e_w + r_d.transpose() * err.e_r * pw;
        let e_dot = err.e_matrix * e_w; // e_R' = E e_Omega
        let tau = -r_d.transpose() * err.e_r
            - diag(&self.config.composite_attitude_gain) * l * self.soft_pow(l.norm())
            + i * target.omega_d_dot_rad_s2
            + w.cross(&(i * w))
            + i * hat(&target.omega_d_rad_s) * r_d.transpose() * err.e_r * pw
            - i * r_d.transpose() * e_dot * pw
            - (a - 1.0) * i * r_d.transpose() * err.e_r * err.e_r.dot(&e_dot) / (n_er + eps).powf(3.0 - a);
        finite_or_zero(tau)
    }

    /// Force `f_c^d` (7.34), world frame, N.
    pub fn force_command_n(&self, state: &RigidBodyState, reference: &ReferenceSample) -> Vector3<f64> {
        let a = self.config.alpha;
        let eps = self.config.epsilon;
        let m = self.mass_kg;
        let e_x = state.position_m - reference.position_m;
        let e_v = state.velocity_m_s - reference.velocity_m_s;
        let n_ex = e_x.norm();
        let p = e_v + e_x * self.soft_pow(n_ex);
        let f = -diag(&self.config.position_gain_n_m) * e_x
            - diag(&self.config.composite_position_gain) * p * self.soft_pow(p.norm())
            + m * (reference.acceleration_m_s2 + GRAVITY_M_S2 * e3())
            - m * e_v * self.soft_pow(n_ex)
            - m * (a - 1.0) * e_x.dot(&e_v) * e_x / (n_ex + eps).powf(3.0 - a);
        finite_or_zero(f)
    }

    /// Attitude Lyapunov function (7.6) as the proof uses it,
    /// `V_R = l^T I l / 2 + Psi`.
    pub fn lyapunov_rotational(&self, state: &RigidBodyState, target: &AttitudeTarget) -> f64 {
        let l = self.composite_attitude_error(state, target);
        let err =
            attitude_error(&state.world_from_body, &target.world_from_desired, &self.config.attitude_gain_nm);
        0.5 * l.dot(&(self.inertia * l)) + err.psi
    }

    /// Translational Lyapunov function (7.19), `V_T = m |p|^2 / 2 + e_x^T K_x e_x / 2`.
    pub fn lyapunov_translational(&self, state: &RigidBodyState, reference: &ReferenceSample) -> f64 {
        let p = self.composite_position_error(state, reference);
        let e_x = state.position_m - reference.position_m;
        0.5 * self.mass_kg * p.norm_squared() + 0.5 * e_x.dot(&(diag(&self.config.position_gain_n_m) * e_x))
    }
}

impl Controller for FiniteTimeController {
    fn command(&mut self, t: Time, state: &RigidBodyState, reference: &ReferenceSample) -> Wrench {
        let dt = elapsed_s(self.prev, t);
        let f_c = self.force_command_n(state, reference);
        let thrust_n = f_c.norm();
        let r_d = desired_attitude(
            &f_c,
            &heading_from_yaw(reference.yaw_rad),
            &(state.world_from_body * Vector3::x()),
        );
        let target = self.filter.update(dt, &r_d);
        let torque = self.attitude_torque(state, &target);
        self.prev = Some(t);
        Wrench { thrust_n: if thrust_n.is_finite() { thrust_n } else { 0.0 }, torque_body_nm: torque }
    }

    fn name(&self) -> &'static str {
        "geometric_finite_time"
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nominal() -> NominalParams {
        NominalParams {
            mass_kg: 1.0,
            inertia_diag_kg_m2: [0.082, 0.0845, 0.1377],
            arm_m: 0.315,
            thrust_coeff_n_s2: 1e-5,
            drag_coeff_nm_s2: 1e-7,
            motor_speed_min_rad_s: 0.0,
            motor_speed_max_rad_s: 2000.0,
        }
    }

    #[test]
    fn zero_error_commands_exact_hover() {
        // f = m g, tau = 0 to rounding at the reference.
        let mut c = FiniteTimeController::new(&FiniteTimeConfig::default(), &nominal());
        let r = ReferenceSample::hover(Vector3::new(0.0, 1.0, 2.0), 0.0);
        let s = RigidBodyState { position_m: r.position_m, ..Default::default() };
        for k in 0..5 {
            let w = c.command(Time::from_millis(k), &s, &r);
            assert!((w.thrust_n - GRAVITY_M_S2).abs() < 1e-12);
            assert!(w.torque_body_nm.norm() < 1e-12);
        }
    }

    #[test]
    fn validate_checks_alpha() {
        assert!(FiniteTimeConfig::default().validate().is_ok());
        let err = FiniteTimeConfig { alpha: 1.5, ..Default::default() }.validate().unwrap_err();
        assert!(err.to_string().contains("alpha must be within (0, 1), got 1.5"));
    }
}
