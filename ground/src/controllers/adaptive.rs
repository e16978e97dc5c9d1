//! Chapter 4: geometric adaptive control with mass, inertia and
//! centre-of-gravity estimates: torque (4.4), symmetric inertia update
//! (SPEC 9 item 6), CG update (4.6) with the projection of section 4.3,
//! mass update (4.13), force (4.12), thrust (4.15).

use super::geometric::positive_or;
use super::geometric_common::{
    attitude_error, check_non_negative, check_positive, desired_attitude, diag, elapsed_s, finite_or_zero,
    heading_from_yaw, AttitudeTarget, CommandFilter, ConfigError,
};
use super::{Controller, ModelEstimate, ReferenceSample};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use teleop_model::dynamics::{RigidBodyModel, RotationModel, TranslationModel};
use teleop_model::frames::{e3, hat, GRAVITY_M_S2};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// Gains and initial estimates of the chapter 4 controller; defaults are
/// table 4.1 and section 4.4 (scenario I bounds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdaptiveConfig {
    /// `K_x` diagonal, N/m (default 3).
    pub position_gain_n_m: [f64; 3],
    /// `K_v` diagonal, N s/m (default 2).
    pub velocity_gain_n_s_m: [f64; 3],
    /// `K` diagonal of `Psi`, N m (default 2).
    pub attitude_gain_nm: [f64; 3],
    /// `K_Omega` diagonal, N m s/rad (default 5).
    pub angular_rate_gain_nm_s_rad: [f64; 3],
    /// `k1`, inertia adaptation rate (default 0.2; 0 freezes the estimate).
    pub inertia_adaptation_rate: f64,
    /// `k2`, CG adaptation rate (default 0.2; 0 freezes the estimate).
    pub cg_adaptation_rate: f64,
    /// `k3`, mass adaptation rate (default 0.2; 0 freezes the estimate).
    pub mass_adaptation_rate: f64,
    /// `T_bar` diagonal of the command filter, 1/s (default 50).
    pub command_filter_rate_per_s: [f64; 3],
    /// Compensate the CG offset (the `r_G` terms of (4.4) and update (4.6));
    /// `false` is the thesis's "without compensation" run (default true).
    pub cg_compensation_enabled: bool,
    /// `r_Gmin`, lower projection bound, body frame, m (default
    /// `[-0.01, -0.01, -0.005]`).
    pub cg_min_m: [f64; 3],
    /// `r_Gmax`, upper projection bound, body frame, m (default
    /// `[0.03, 0.03, 0.015]`).
    pub cg_max_m: [f64; 3],
    /// `sigma`, projection margin inside the bounds, m (default 0.005).
    pub cg_projection_margin_m: f64,
    /// `r_G_hat(0)`, body frame, m (default `[0.01, 0.01, 0.005]`).
    pub initial_cg_m: [f64; 3],
    /// `m_hat(0)` as a fraction of the nominal mass (default 0.9: 0.9 kg
    /// for the 1 kg vehicle of section 4.4).
    pub initial_mass_scale: f64,
    /// `I_hat(0)` diagonal as fractions of the nominal inertia diagonal
    /// (default `[5/6, 7/8, 4/5]`: diag(0.005, 0.007, 0.012) for table 4.1).
    pub initial_inertia_scale: [f64; 3],
}

impl Default for AdaptiveConfig {
    fn default() -> Self {
        AdaptiveConfig {
            position_gain_n_m: [3.0; 3],
            velocity_gain_n_s_m: [2.0; 3],
            attitude_gain_nm: [2.0; 3],
            angular_rate_gain_nm_s_rad: [5.0; 3],
            inertia_adaptation_rate: 0.2,
            cg_adaptation_rate: 0.2,
            mass_adaptation_rate: 0.2,
            command_filter_rate_per_s: [50.0; 3],
            cg_compensation_enabled: true,
            cg_min_m: [-0.01, -0.01, -0.005],
            cg_max_m: [0.03, 0.03, 0.015],
            cg_projection_margin_m: 0.005,
            initial_cg_m: [0.01, 0.01, 0.005],
            initial_mass_scale: 0.9,
            initial_inertia_scale: [0.005 / 0.006, 0.007 / 0.008, 0.012 / 0.015],
        }
    }
}

impl AdaptiveConfig {
    /// Gains positive, rates non-negative, and
    /// `cg_min + sigma < initial_cg < cg_max - sigma` per axis (assumption 2).
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("position_gain_n_m", &self.position_gain_n_m)?;
        check_positive("velocity_gain_n_s_m", &self.velocity_gain_n_s_m)?;
        check_positive("attitude_gain_nm", &self.attitude_gain_nm)?;
        check_positive("angular_rate_gain_nm_s_rad", &self.angular_rate_gain_nm_s_rad)?;
        check_non_negative("inertia_adaptation_rate", &[self.inertia_adaptation_rate])?;
        check_non_negative("cg_adaptation_rate", &[self.cg_adaptation_rate])?;
        check_non_negative("mass_adaptation_rate", &[self.mass_adaptation_rate])?;
        check_positive("command_filter_rate_per_s", &self.command_filter_rate_per_s)?;
        check_non_negative("cg_projection_margin_m", &[self.cg_projection_margin_m])?;
        check_positive("initial_mass_scale", &[self.initial_mass_scale])?;
        check_positive("initial_inertia_scale", &self.initial_inertia_scale)?;
        let s = self.cg_projection_margin_m;
        for i in 0..3 {
            let (lo, hi, r0) = (self.cg_min_m[i], self.cg_max_m[i], self.initial_cg_m[i]);
            if !(lo.is_finite() && hi.is_finite() && r0.is_finite()) {
                return Err(ConfigError::invalid(
                    format!("initial_cg_m[{i}]"),
                    format!("and cg_min_m[{i}], cg_max_m[{i}] must be finite, got {r0}, {lo}, {hi}"),
                ));
            }
            if !(lo + s < r0 && r0 < hi - s) {
                return Err(ConfigError::invalid(
                    format!("initial_cg_m[{i}]"),
                    format!(
                        "must lie within (cg_min_m[{i}] + cg_projection_margin_m, \
                     cg_max_m[{i}] - cg_projection_margin_m) = ({}, {}), got {r0}",
                        lo + s,
                        hi - s
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// The adaptive estimates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdaptiveEstimates {
    /// `m_hat`, kg.
    pub mass_kg: f64,
    /// `I_o_hat`, body frame, kg m^2 (kept symmetric).
    pub inertia_kg_m2: Matrix3<f64>,
    /// `r_G_hat`, body frame, m.
    pub cg_body_m: Vector3<f64>,
}

/// The chapter 4 controller.
#[derive(Debug, Clone)]
pub struct AdaptiveController {
    config: AdaptiveConfig,
    estimates: AdaptiveEstimates,
    /// The nominal inertia (diagonal), for [`Controller::model_estimate`].
    nominal_inertia: Matrix3<f64>,
    filter: CommandFilter,
    prev: Option<(Time, Wrench)>,
}

impl AdaptiveController {
    /// Estimates start from the nominal parameters scaled as configured.
    pub fn new(config: &AdaptiveConfig, nominal: &NominalParams) -> AdaptiveController {
        let m = positive_or(nominal.mass_kg, 1.0);
        let i: [f64; 3] = std::array::from_fn(|k| {
            positive_or(nominal.inertia_diag_kg_m2[k], 1.0) * config.initial_inertia_scale[k]
        });
        AdaptiveController {
            config: config.clone(),
            estimates: AdaptiveEstimates {
                mass_kg: m * config.initial_mass_scale,
                inertia_kg_m2: diag(&i),
                cg_body_m: if config.cg_compensation_enabled {
                    Vector3::from(config.initial_cg_m)
                } else {
                    Vector3::zeros()
                },
            },
            nominal_inertia: diag(&nominal.inertia_diag_kg_m2.map(|v| positive_or(v, 1.0))),
            filter: CommandFilter::new(config.command_filter_rate_per_s),
            prev: None,
        }
    }

    /// The current estimates.
    pub fn estimates(&self) -> &AdaptiveEstimates {
        &self.estimates
    }

    /// `v_o'` in the body frame from the thesis's translational model (4.2):
    /// `R^T v_o' = -g R^T e3 + f e3 / m_hat`, with the thrust last applied
    /// (none yet: hover thrust).
    pub fn body_acceleration_m_s2(&self, state: &RigidBodyState) -> Vector3<f64> {
        let m = positive_or(self.estimates.mass_kg, 1e-6);
        let f = self.prev.map(|p| p.1.thrust_n).unwrap_or(m * GRAVITY_M_S2);
        finite_or_zero(-GRAVITY_M_S2 * state.world_from_body.transpose() * e3() + e3() * (f / m))
    }

    /// Torque (4.4) for an attitude target:
    /// `tau = -R_d^T e_R - K_Omega e_Omega + I_hat Omega_d' + Omega x I_hat Omega
    ///        + m_hat g (r_hat x R^T e3) + m_hat (r_hat x v_o')`.
    pub fn attitude_torque(
        &self,
        state: &RigidBodyState,
        target: &AttitudeTarget,
        body_accel_m_s2: &Vector3<f64>,
    ) -> Vector3<f64> {
        let est = &self.estimates;
        let err =
            attitude_error(&state.world_from_body, &target.world_from_desired, &self.config.attitude_gain_nm);
        let w = state.omega_body_rad_s;
        let e_w = w - target.omega_d_rad_s;
        let up_in_body = state.world_from_body.transpose() * e3();
        let tau = -target.world_from_desired.transpose() * err.e_r
            - diag(&self.config.angular_rate_gain_nm_s_rad) * e_w
            + est.inertia_kg_m2 * target.omega_d_dot_rad_s2
            + w.cross(&(est.inertia_kg_m2 * w))
            + est.mass_kg * GRAVITY_M_S2 * est.cg_body_m.cross(&up_in_body)
            + est.mass_kg * est.cg_body_m.cross(body_accel_m_s2);
        finite_or_zero(tau)
    }

    /// One explicit step of the attitude adaptive laws over `dt_s`: the
    /// symmetric inertia update of SPEC 9 item 6 and the CG update (4.6)
    /// with the projection of section 4.3.
    pub fn adapt_attitude(
        &mut self,
        dt_s: f64,
        state: &RigidBodyState,
        target: &AttitudeTarget,
        body_accel_m_s2: &Vector3<f64>,
    ) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let w = state.omega_body_rad_s;
        let e = w - target.omega_d_rad_s;
        let wd_dot = target.omega_d_dot_rad_s2;
        let ww = w * w.transpose();
        let e_hat = hat(&e);
        let k1 = self.config.inertia_adaptation_rate;
        let i_dot = 0.5 * k1 * (ww * e_hat - e_hat * ww - wd_dot * e.transpose() - e * wd_dot.transpose());
        let i_new = self.estimates.inertia_kg_m2 + i_dot * dt_s;
        // Symmetric by construction; re-symmetrise against rounding drift.
        let i_new = 0.5 * (i_new + i_new.transpose());
        if i_new.iter().all(|v| v.is_finite()) {
            self.estimates.inertia_kg_m2 = i_new;
        }
        if self.config.cg_compensation_enabled {
            let up_in_body = state.world_from_body.transpose() * e3();
            let r_est = -body_accel_m_s2.cross(&e) - GRAVITY_M_S2 * up_in_body.cross(&e);
            let gain = self.estimates.mass_kg * self.config.cg_adaptation_rate;
            let s = self.config.cg_projection_margin_m;
            for i in 0..3 {
                let r = self.estimates.cg_body_m[i];
                let q = r_est[i];
                let rate = if r <= self.config.cg_min_m[i] + s {
                    gain * (q + 0.5 * (1.0 + q * q))
                } else if r >= self.config.cg_max_m[i] - s {
                    gain * (q - 0.5 * (1.0 + q * q))
                } else {
                    gain * q
                };
                let next = r + rate * dt_s;
                if next.is_finite() {
                    self.estimates.cg_body_m[i] = next;
                }
            }
        }
    }

    /// Rotational Lyapunov function (4.7) against the true parameters:
    /// `e_Omega^T I_o e_Omega / 2 + Psi + |I_o - I_hat|_F^2 / (2 k1) + |r_G - r_hat|^2 / (2 k2)`
    /// (a zero rate drops its term: that estimate is frozen).
    pub fn lyapunov_rotational(
        &self,
        state: &RigidBodyState,
        target: &AttitudeTarget,
        true_inertia_kg_m2: &Matrix3<f64>,
        true_cg_body_m: &Vector3<f64>,
    ) -> f64 {
        let err =
            attitude_error(&state.world_from_body, &target.world_from_desired, &self.config.attitude_gain_nm);
        let e = state.omega_body_rad_s - target.omega_d_rad_s;
        let mut v = 0.5 * e.dot(&(true_inertia_kg_m2 * e)) + err.psi;
        if self.config.inertia_adaptation_rate > 0.0 {
            let d = true_inertia_kg_m2 - self.estimates.inertia_kg_m2;
            v += (d.transpose() * d).trace() / (2.0 * self.config.inertia_adaptation_rate);
        }
        if self.config.cg_adaptation_rate > 0.0 && self.config.cg_compensation_enabled {
            v += (true_cg_body_m - self.estimates.cg_body_m).norm_squared()
                / (2.0 * self.config.cg_adaptation_rate);
        }
        v
    }

    /// Translational Lyapunov function (4.14):
    /// `m |e_v|^2 / 2 + e_x^T K_x e_x / 2 + (m - m_hat)^2 / (2 k3)`.
    pub fn lyapunov_translational(
        &self,
        state: &RigidBodyState,
        reference: &ReferenceSample,
        true_mass_kg: f64,
    ) -> f64 {
        let e_x = state.position_m - reference.position_m;
        let e_v = state.velocity_m_s - reference.velocity_m_s;
        let mut v = 0.5 * true_mass_kg * e_v.norm_squared()
            + 0.5 * e_x.dot(&(diag(&self.config.position_gain_n_m) * e_x));
        if self.config.mass_adaptation_rate > 0.0 {
            v += (true_mass_kg - self.estimates.mass_kg).powi(2) / (2.0 * self.config.mass_adaptation_rate);
        }
        v
    }
}

impl Controller for AdaptiveController {
    fn command(&mut self, t: Time, state: &RigidBodyState, reference: &ReferenceSample) -> Wrench {
        let dt = elapsed_s(self.prev.map(|p| p.0), t);
        let e_x = state.position_m - reference.position_m;
        let e_v = state.velocity_m_s - reference.velocity_m_s;
        // (4.13), explicit step on the current error.
        if dt > 0.0 {
            let m_dot = -self.config.mass_adaptation_rate
                * (GRAVITY_M_S2 * e_v.dot(&e3()) + e_v.dot(&reference.acceleration_m_s2));
            let next = self.estimates.mass_kg + m_dot * dt;
            if next.is_finite() {
                self.estimates.mass_kg = next;
            }
        }
        // (4.12)
        let f_c = finite_or_zero(
            -diag(&self.config.position_gain_n_m) * e_x - diag(&self.config.velocity_gain_n_s_m) * e_v
                + self.estimates.mass_kg * (reference.acceleration_m_s2 + GRAVITY_M_S2 * e3()),
        );
        let thrust_n = f_c.norm();
        let r_d = desired_attitude(
            &f_c,
            &heading_from_yaw(reference.yaw_rad),
            &(state.world_from_body * Vector3::x()),
        );
        let target = self.filter.update(dt, &r_d);
        let accel = self.body_acceleration_m_s2(state);
        self.adapt_attitude(dt, state, &target, &accel);
        let torque = self.attitude_torque(state, &target, &accel);
        let wrench =
            Wrench { thrust_n: if thrust_n.is_finite() { thrust_n } else { 0.0 }, torque_body_nm: torque };
        self.prev = Some((t, wrench));
        wrench
    }

    /// Its estimates, on the model it is designed for: (4.2) for
    /// translation (the `r_G` terms dropped), (4.1) for rotation.
    fn model_estimate(&self) -> Option<ModelEstimate> {
        let est = &self.estimates;
        // The inertia update (4.5) follows the Lyapunov function, not the
        // truth: within tens of ms its off-diagonal terms reach the size of
        // the diagonal and it can stop being a physical inertia; then the
        // nominal one stands in.
        let inertia =
            if est.inertia_kg_m2.cholesky().is_some() { est.inertia_kg_m2 } else { self.nominal_inertia };
        Some(ModelEstimate {
            model: RigidBodyModel {
                mass_kg: est.mass_kg,
                inertia_kg_m2: inertia,
                r_g_body_m: est.cg_body_m,
                translation: TranslationModel::SimplifiedCh4,
                rotation: RotationModel::RigidBody,
            },
        })
    }

    fn name(&self) -> &'static str {
        if self.config.cg_compensation_enabled {
            "geometric_adaptive"
        } else {
            "geometric_adaptive_no_cg"
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn nominal() -> NominalParams {
        NominalParams {
            mass_kg: 1.0,
            inertia_diag_kg_m2: [0.006, 0.008, 0.015],
            arm_m: 0.225,
            thrust_coeff_n_s2: 1e-5,
            drag_coeff_nm_s2: 1e-7,
            motor_speed_min_rad_s: 0.0,
            motor_speed_max_rad_s: 2000.0,
        }
    }

    #[test]
    fn zero_error_commands_exact_hover_with_exact_estimates() {
        // With m_hat = m and the CG estimate at zero (compensation off) a
        // vehicle at rest on the reference gets f = m g, tau = 0 (rounding).
        let cfg =
            AdaptiveConfig { initial_mass_scale: 1.0, cg_compensation_enabled: false, ..Default::default() };
        let mut c = AdaptiveController::new(&cfg, &nominal());
        let r = ReferenceSample::hover(Vector3::new(0.0, 0.0, 2.0), 0.0);
        let s = RigidBodyState { position_m: r.position_m, ..Default::default() };
        for k in 0..5 {
            let w = c.command(Time::from_millis(k), &s, &r);
            assert!((w.thrust_n - GRAVITY_M_S2).abs() < 1e-12);
            assert!(w.torque_body_nm.norm() < 1e-12);
        }
        assert!((c.estimates().mass_kg - 1.0).abs() < 1e-15);
    }

    #[test]
    fn inertia_update_stays_symmetric() {
        let mut c = AdaptiveController::new(&AdaptiveConfig::default(), &nominal());
        let target = AttitudeTarget {
            world_from_desired: Matrix3::identity(),
            omega_d_rad_s: Vector3::new(0.1, 0.2, -0.3),
            omega_d_dot_rad_s2: Vector3::new(1.0, -2.0, 0.5),
        };
        let s = RigidBodyState { omega_body_rad_s: Vector3::new(2.0, -1.0, 3.0), ..Default::default() };
        for _ in 0..1000 {
            c.adapt_attitude(1e-3, &s, &target, &Vector3::new(0.3, 0.1, 9.0));
        }
        let i = c.estimates().inertia_kg_m2;
        assert!((i - i.transpose()).norm() < 1e-15);
        assert!((i - diag(&[0.005, 0.007, 0.012])).norm() > 1e-3, "the update did act");
    }

    #[test]
    fn validate_rejects_initial_cg_outside_the_projection_set() {
        assert!(AdaptiveConfig::default().validate().is_ok());
        let cfg = AdaptiveConfig { initial_cg_m: [0.01, 0.029, 0.005], ..Default::default() };
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("initial_cg_m[1]"), "{err}");
    }
}
