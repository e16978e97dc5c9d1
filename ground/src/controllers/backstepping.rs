//! The chapter-5 backstepping controller (SPEC section 6, thesis (5.42)-(5.111)
//! with the misprint corrections of SPEC 9 items 1-3), run on the predicted
//! state in ZYX Euler angles and Euler rates.

use super::{Controller, ReferenceSample};
use crate::error::{positive, within, ConfigError};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use teleop_model::dynamics::euler_rate_transport;
use teleop_model::frames::{
    body_rates_from_euler_rates, euler_rates_from_body_rates, euler_zyx_from_world_from_body,
    world_from_body_from_euler_zyx, wrap_angle_rad, GRAVITY_M_S2,
};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// Gains and guards of [`BacksteppingController`] (`[ground.controller]
/// kind = "backstepping"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BacksteppingConfig {
    /// `c_1 .. c_12` of (5.51)-(5.110): pairs (z), (psi), (y), (x), (phi),
    /// (theta). Default table 5.1: odd 5, even 2.
    pub c: [f64; 12],
    /// Largest commanded roll and pitch `phi_d`, `theta_d` [rad]. Default 1.0
    /// (0.6 turns the pi/4 start of ch5-regulation into a large limit cycle).
    pub tilt_limit_rad: f64,
    /// `|cos(phi) cos(theta)|` is kept at least this in (5.51). Default 0.2.
    pub min_cos_tilt: f64,
    /// Thrust floor as a fraction of `m g` (keeps `U1 > 0`). Default 0.05.
    pub thrust_min_ratio: f64,
    /// Thrust ceiling as a fraction of `m g`. Default 4.
    pub thrust_max_ratio: f64,
    /// Each torque component is clamped to +- this [N m]. Default 10.
    pub torque_limit_nm: f64,
    /// Natural frequency of the second-order command filter that gives
    /// `phi_d', phi_d''` and `theta_d', theta_d''` [rad/s]. Default 50.
    pub filter_natural_freq_rad_s: f64,
    /// Damping ratio of that filter. Default 1.
    pub filter_damping: f64,
    /// Attitude model the torques are computed for: `thesis` ((5.99),
    /// (5.110), (5.62) as written, for the small-angle model (1.3)) or
    /// `rigid_body`. Default `rigid_body`.
    pub model: AttitudeModel,
    /// Scale `U1` by the alignment `b3 . b3d` of the body thrust axis with
    /// the demanded one (the large-angle guard); default true.
    pub align_thrust: bool,
}

/// The attitude dynamics the backstepping torques invert.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AttitudeModel {
    /// (1.3): body torques drive the Euler-angle rates directly.
    Thesis,
    /// The rigid body: the laws' Euler accelerations `eta''` are produced
    /// exactly, `tau = I (W(eta) eta'' + W(eta)' eta') + Omega x I Omega`.
    #[default]
    RigidBody,
}

impl Default for BacksteppingConfig {
    fn default() -> Self {
        BacksteppingConfig {
            c: [5.0, 2.0, 5.0, 2.0, 5.0, 2.0, 5.0, 2.0, 5.0, 2.0, 5.0, 2.0],
            tilt_limit_rad: 1.0,
            min_cos_tilt: 0.2,
            thrust_min_ratio: 0.05,
            thrust_max_ratio: 4.0,
            torque_limit_nm: 10.0,
            filter_natural_freq_rad_s: 50.0,
            filter_damping: 1.0,
            model: AttitudeModel::RigidBody,
            align_thrust: true,
        }
    }
}

impl BacksteppingConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (i, c) in self.c.iter().enumerate() {
            positive(&format!("c[{i}]"), *c)?;
        }
        within("tilt_limit_rad", self.tilt_limit_rad, 0.0, 1.5)?;
        within("min_cos_tilt", self.min_cos_tilt, 1e-3, 1.0)?;
        positive("thrust_min_ratio", self.thrust_min_ratio)?;
        positive("thrust_max_ratio", self.thrust_max_ratio)?;
        if self.thrust_max_ratio <= self.thrust_min_ratio {
            return Err(ConfigError::invalid(
                "thrust_max_ratio",
                format!(
                    "must exceed thrust_min_ratio ({}), got {}",
                    self.thrust_min_ratio, self.thrust_max_ratio
                ),
            ));
        }
        positive("torque_limit_nm", self.torque_limit_nm)?;
        positive("filter_natural_freq_rad_s", self.filter_natural_freq_rad_s)?;
        positive("filter_damping", self.filter_damping)
    }
}

/// Second-order command filter `y'' = wn^2 (u - y) - 2 zeta wn y'`: a smooth
/// desired angle with its first two derivatives.
#[derive(Debug, Clone, Copy)]
struct CommandFilter {
    y: f64,
    dy: f64,
}

impl CommandFilter {
    fn step(&mut self, input: f64, dt_s: f64, wn: f64, zeta: f64) {
        // Semi-implicit Euler in substeps small against 1/wn: stable.
        let h_max = (0.05 / wn).min(1e-3);
        let n = ((dt_s / h_max).ceil() as usize).clamp(1, 10_000);
        let h = dt_s / n as f64;
        for _ in 0..n {
            let ddy = wn * wn * (input - self.y) - 2.0 * zeta * wn * self.dy;
            self.dy += h * ddy;
            self.y += h * self.dy;
        }
    }

    fn output(&self, input: f64, wn: f64, zeta: f64) -> [f64; 3] {
        [self.y, self.dy, wn * wn * (input - self.y) - 2.0 * zeta * wn * self.dy]
    }
}

/// The chapter-5 controller. `U1` from the z subsystem (5.51), `U4` (5.62),
/// `u_y`, `u_x` (5.77), (5.88), desired roll and pitch (5.66)-(5.67), `U2`
/// (5.99), `U3` (5.110); output `thrust_n = U1`, `torque = [l U2, l U3, U4]`.
#[derive(Debug, Clone)]
pub struct BacksteppingController {
    config: BacksteppingConfig,
    mass_kg: f64,
    inertia: [f64; 3],
    arm_m: f64,
    last_t: Option<Time>,
    phi_filter: CommandFilter,
    theta_filter: CommandFilter,
    /// Outputs replaced by the hover wrench because they were not finite.
    fallbacks: u64,
}

/// Intermediate values of one step, for tests and diagnostics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BacksteppingTerms {
    pub u1_n: f64,
    pub u2: f64,
    pub u3: f64,
    pub u4_nm: f64,
    pub u_x: f64,
    pub u_y: f64,
    /// Raw desired roll and pitch from (5.67), before filtering.
    pub phi_d_rad: f64,
    pub theta_d_rad: f64,
}

impl BacksteppingController {
    /// A controller for `nominal`; `config` should have passed `validate`.
    pub fn new(config: &BacksteppingConfig, nominal: &NominalParams) -> BacksteppingController {
        BacksteppingController {
            config: config.clone(),
            mass_kg: nominal.mass_kg,
            inertia: nominal.inertia_diag_kg_m2,
            arm_m: nominal.arm_m,
            last_t: None,
            phi_filter: CommandFilter { y: 0.0, dy: 0.0 },
            theta_filter: CommandFilter { y: 0.0, dy: 0.0 },
            fallbacks: 0,
        }
    }

    /// How many outputs were replaced by the hover wrench.
    pub fn fallbacks(&self) -> u64 {
        self.fallbacks
    }

    fn hover_wrench(&self) -> Wrench {
        Wrench { thrust_n: self.mass_kg * GRAVITY_M_S2, torque_body_nm: Vector3::zeros() }
    }

    /// One step: the terms of (5.51)-(5.110) at time `t`.
    pub fn terms(
        &mut self,
        t: Time,
        state: &RigidBodyState,
        reference: &ReferenceSample,
    ) -> BacksteppingTerms {
        let cfg = &self.config;
        let c = &cfg.c;
        let (m, g, l) = (self.mass_kg, GRAVITY_M_S2, self.arm_m);
        let [ix, iy, iz] = self.inertia;
        let (a, b, cc) = ((iy - iz) / ix, (iz - ix) / iy, (ix - iy) / iz);
        let eta = euler_zyx_from_world_from_body(&state.world_from_body);
        let rates = euler_rates_from_body_rates(&eta, &state.omega_body_rad_s);
        let (x1, x2, x3, x4, x5, x6) = (eta.x, rates.x, eta.y, rates.y, eta.z, rates.z);
        let p = state.position_m;
        let v = state.velocity_m_s;
        let (pd, vd, ad) = (reference.position_m, reference.velocity_m_s, reference.acceleration_m_s2);

        // z subsystem (5.43)-(5.51), with cos(phi) cos(theta) (SPEC 9 item 1).
        let z1 = p.z - pd.z;
        let z2 = v.z + c[0] * z1 - vd.z;
        let cos_tilt = (x1.cos() * x3.cos()).max(cfg.min_cos_tilt);
        let u1_raw = m / cos_tilt * (g - z1 - c[1] * z2 - c[0] * v.z + c[0] * vd.z + ad.z);
        let u1 = u1_raw.clamp(cfg.thrust_min_ratio * m * g, cfg.thrust_max_ratio * m * g);
        let u1 = if u1.is_finite() { u1 } else { m * g };

        // Heading (5.54)-(5.62); yaw error wrapped (SPEC section 1).
        let z3 = wrap_angle_rad(x5 - reference.yaw_rad);
        let z4 = x6 + c[2] * z3 - reference.yaw_rate_rad_s;
        // The Euler acceleration (5.62) asks of psi.
        let psi_accel =
            -c[2] * x6 + c[2] * reference.yaw_rate_rad_s + reference.yaw_accel_rad_s2 - z3 - c[3] * z4;

        // y (5.69)-(5.77) and x (5.80)-(5.88).
        let z5 = p.y - pd.y;
        let z6 = v.y + c[4] * z5 - vd.y;
        let u_y = m / u1 * (-c[4] * v.y + c[4] * vd.y + ad.y - c[5] * z6 - z5);
        let z7 = p.x - pd.x;
        let z8 = v.x + c[6] * z7 - vd.x;
        let u_x = m / u1 * (-c[6] * v.x + c[6] * vd.x + ad.x - c[7] * z8 - z7);

        // Desired roll/pitch (5.66)-(5.67): v = M u (M is its own inverse).
        let (s5, c5) = x5.sin_cos();
        let v1 = c5 * u_x + s5 * u_y;
        let v2 = s5 * u_x - c5 * u_y;
        let clamp1 = |x: f64| if x.is_finite() { x.clamp(-1.0, 1.0) } else { 0.0 };
        let tilt = cfg.tilt_limit_rad;
        let phi_d = clamp1(v2).asin().clamp(-tilt, tilt);
        let theta_d = clamp1(v1 / phi_d.cos()).asin().clamp(-tilt, tilt);

        // Large-angle guard: the thrust (5.51) asks for acts along the body
        // axis the vehicle has, not the one it is turning to; far from its
        // attitude demand (a tilted start, a long dead time) that pushes it
        // sideways at up to the thrust ceiling. Scaling U1 by the alignment
        // of the two axes `b3 . b3d` (floored at the thrust floor) spends
        // thrust only where it helps; near the demand it is 1 to second order.
        let u1 = if cfg.align_thrust {
            let b3 = state.world_from_body.column(2).into_owned();
            let b3d =
                world_from_body_from_euler_zyx(&Vector3::new(phi_d, theta_d, x5)).column(2).into_owned();
            (u1 * b3.dot(&b3d).clamp(0.0, 1.0)).max(cfg.thrust_min_ratio * m * g)
        } else {
            u1
        };

        // Command filter over the time since the previous call.
        let (wn, zeta) = (cfg.filter_natural_freq_rad_s, cfg.filter_damping);
        match self.last_t {
            None => {
                self.phi_filter = CommandFilter { y: phi_d, dy: 0.0 };
                self.theta_filter = CommandFilter { y: theta_d, dy: 0.0 };
            }
            Some(last) => {
                let dt_s = (t - last).as_secs_f64();
                if dt_s > 1.0 {
                    self.phi_filter = CommandFilter { y: phi_d, dy: 0.0 };
                    self.theta_filter = CommandFilter { y: theta_d, dy: 0.0 };
                } else if dt_s > 0.0 {
                    self.phi_filter.step(phi_d, dt_s, wn, zeta);
                    self.theta_filter.step(theta_d, dt_s, wn, zeta);
                }
            }
        }
        self.last_t = Some(t);
        let [phf, dphf, ddphf] = self.phi_filter.output(phi_d, wn, zeta);
        let [thf, dthf, ddthf] = self.theta_filter.output(theta_d, wn, zeta);

        // Roll (5.91)-(5.99), with z9' = x2 - phi_d' (SPEC 9 item 3).
        let z9 = x1 - phf;
        let z10 = x2 + c[8] * z9 - dphf;
        let phi_accel = -c[8] * x2 + c[8] * dphf + ddphf - z9 - c[9] * z10;
        // Pitch (5.102)-(5.110), with l/Iy (SPEC 9 item 2).
        let z11 = x3 - thf;
        let z12 = x4 + c[10] * z11 - dthf;
        let theta_accel = -c[10] * x4 + c[10] * dthf + ddthf - z11 - c[11] * z12;
        let (u2, u3, u4) = match cfg.model {
            // (5.99), (5.110), (5.62): cancel (1.3)'s coupling terms.
            AttitudeModel::Thesis => (
                ix / l * (-a * x4 * x6 + phi_accel),
                iy / l * (-b * x2 * x6 + theta_accel),
                iz * (-cc * x2 * x4 + psi_accel),
            ),
            // The same Euler accelerations, produced on the rigid body.
            AttitudeModel::RigidBody => {
                let eta_ddot = Vector3::new(phi_accel, theta_accel, psi_accel);
                let inertia = Vector3::new(ix, iy, iz);
                let omega = &state.omega_body_rad_s;
                let omega_dot =
                    body_rates_from_euler_rates(&eta, &eta_ddot) + euler_rate_transport(&eta, &rates);
                let tau = inertia.component_mul(&omega_dot) + omega.cross(&inertia.component_mul(omega));
                (tau.x / l, tau.y / l, tau.z)
            }
        };

        BacksteppingTerms { u1_n: u1, u2, u3, u4_nm: u4, u_x, u_y, phi_d_rad: phi_d, theta_d_rad: theta_d }
    }
}

impl Controller for BacksteppingController {
    fn command(&mut self, t: Time, state: &RigidBodyState, reference: &ReferenceSample) -> Wrench {
        let terms = self.terms(t, state, reference);
        let lim = self.config.torque_limit_nm;
        let wrench = Wrench {
            thrust_n: terms.u1_n,
            torque_body_nm: Vector3::new(
                (self.arm_m * terms.u2).clamp(-lim, lim),
                (self.arm_m * terms.u3).clamp(-lim, lim),
                terms.u4_nm.clamp(-lim, lim),
            ),
        };
        if wrench.is_finite() {
            wrench
        } else {
            // Only reachable through overflow of huge finite inputs (or a
            // non-finite state); the filters are reset with the next call.
            self.fallbacks += 1;
            self.last_t = None;
            self.hover_wrench()
        }
    }

    fn name(&self) -> &'static str {
        "backstepping"
    }
}
