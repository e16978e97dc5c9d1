//! Chapter 3: geometric tracking on SE(3) with the nonlinear disturbance
//! observers (3.5)-(3.6) (NDOB). With the observers off it is the
//! exponential geometric baseline ("Invernizzi and Lovera", [54]).

use super::geometric_common::{
    attitude_error, check_positive, desired_attitude, diag, elapsed_s, finite_or_zero, heading_from_yaw,
    AttitudeError, AttitudeTarget, CommandFilter, ConfigError,
};
use super::{Controller, ReferenceSample};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use teleop_model::frames::{e3, GRAVITY_M_S2};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

/// Gains of the chapter 3 controller; defaults are table 3.1.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeometricConfig {
    /// `K_x` diagonal, N/m (default 4).
    pub position_gain_n_m: [f64; 3],
    /// `K_v` diagonal, N s/m (default 10).
    pub velocity_gain_n_s_m: [f64; 3],
    /// `K` diagonal of the attitude error function `Psi`, N m (default 10).
    pub attitude_gain_nm: [f64; 3],
    /// `K_Omega` diagonal, N m s/rad (default 5).
    pub angular_rate_gain_nm_s_rad: [f64; 3],
    /// Run the disturbance observers (3.5)-(3.6); `false` is the
    /// exponential baseline (default true).
    pub observer_enabled: bool,
    /// `K_s` diagonal of `lambda(v) = K_s v` in (3.6), kg/s; the force
    /// estimate converges at `K_s / m` (default 5).
    pub force_observer_gain_kg_s: [f64; 3],
    /// `K_m` diagonal of `lambda(Omega) = K_m Omega` in (3.5), kg m^2/s; the
    /// torque estimate converges at `K_m / I` (default 5).
    pub torque_observer_gain_kg_m2_s: [f64; 3],
    /// `T_bar` diagonal of the chapter 4 command filter, 1/s (default 50).
    pub command_filter_rate_per_s: [f64; 3],
}

impl Default for GeometricConfig {
    fn default() -> Self {
        GeometricConfig {
            position_gain_n_m: [4.0; 3],
            velocity_gain_n_s_m: [10.0; 3],
            attitude_gain_nm: [10.0; 3],
            angular_rate_gain_nm_s_rad: [5.0; 3],
            observer_enabled: true,
            force_observer_gain_kg_s: [5.0; 3],
            torque_observer_gain_kg_m2_s: [5.0; 3],
            command_filter_rate_per_s: [50.0; 3],
        }
    }
}

impl GeometricConfig {
    /// Every gain must be finite and positive.
    pub fn validate(&self) -> Result<(), ConfigError> {
        check_positive("position_gain_n_m", &self.position_gain_n_m)?;
        check_positive("velocity_gain_n_s_m", &self.velocity_gain_n_s_m)?;
        check_positive("attitude_gain_nm", &self.attitude_gain_nm)?;
        check_positive("angular_rate_gain_nm_s_rad", &self.angular_rate_gain_nm_s_rad)?;
        check_positive("force_observer_gain_kg_s", &self.force_observer_gain_kg_s)?;
        check_positive("torque_observer_gain_kg_m2_s", &self.torque_observer_gain_kg_m2_s)?;
        check_positive("command_filter_rate_per_s", &self.command_filter_rate_per_s)?;
        Ok(())
    }
}

/// The observers (3.5)-(3.6). Their estimation errors obey
/// `Delta_x' = -(K_s/m) Delta_x + d_x'` and
/// `Delta_Omega' = -K_m I^{-1} Delta_Omega + d_Omega'` (lemma 3.3.1). Between
/// calls the applied wrench is held, so the observer is advanced with the
/// exact solution of that error equation for the disturbance implied by the
/// measured change of `v` and `Omega` (equal to the thesis's `z` form to
/// first order in `dt`, and stable for any step).
#[derive(Debug, Clone, PartialEq)]
pub struct DisturbanceObserver {
    force_rate_per_s: Vector3<f64>,
    torque_rate_per_s: Vector3<f64>,
    mass_kg: f64,
    inertia: Matrix3<f64>,
    force_estimate_n: Vector3<f64>,
    torque_estimate_nm: Vector3<f64>,
}

impl DisturbanceObserver {
    /// Observer for a vehicle of nominal `mass_kg` and diagonal inertia.
    pub fn new(
        force_gain_kg_s: [f64; 3],
        torque_gain_kg_m2_s: [f64; 3],
        mass_kg: f64,
        inertia_diag_kg_m2: [f64; 3],
    ) -> DisturbanceObserver {
        let mass_kg = positive_or(mass_kg, 1.0);
        let inertia_diag = inertia_diag_kg_m2.map(|i| positive_or(i, 1.0));
        DisturbanceObserver {
            force_rate_per_s: Vector3::from_fn(|i, _| force_gain_kg_s[i] / mass_kg),
            torque_rate_per_s: Vector3::from_fn(|i, _| torque_gain_kg_m2_s[i] / inertia_diag[i]),
            mass_kg,
            inertia: diag(&inertia_diag),
            force_estimate_n: Vector3::zeros(),
            torque_estimate_nm: Vector3::zeros(),
        }
    }

    /// `d_x` estimate (world frame, N).
    pub fn force_estimate_n(&self) -> Vector3<f64> {
        self.force_estimate_n
    }

    /// `d_Omega` estimate (body frame, N m).
    pub fn torque_estimate_nm(&self) -> Vector3<f64> {
        self.torque_estimate_nm
    }

    /// The per-axis convergence rates `K_s/m` and `K_m/I_ii`, 1/s.
    pub fn rates_per_s(&self) -> (Vector3<f64>, Vector3<f64>) {
        (self.force_rate_per_s, self.torque_rate_per_s)
    }

    /// Advances by `dt_s` from `prev` (where `applied` started acting) to
    /// `now`.
    pub fn update(&mut self, dt_s: f64, prev: &RigidBodyState, applied: &Wrench, now: &RigidBodyState) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let m = self.mass_kg;
        let mean_b3 = 0.5 * (prev.world_from_body + now.world_from_body) * e3();
        // m (v_k - v_{k-1}) + dt (m g e3 - R f e3): dt times the implied d_x.
        let force_impulse = m * (now.velocity_m_s - prev.velocity_m_s)
            + dt_s * (m * GRAVITY_M_S2 * e3() - mean_b3 * applied.thrust_n);
        let i = &self.inertia;
        let gyro = |w: &Vector3<f64>| w.cross(&(i * w));
        let torque_impulse = i * (now.omega_body_rad_s - prev.omega_body_rad_s)
            + dt_s
                * (0.5 * (gyro(&prev.omega_body_rad_s) + gyro(&now.omega_body_rad_s))
                    - applied.torque_body_nm);
        for k in 0..3 {
            let gx = -(-self.force_rate_per_s[k] * dt_s).exp_m1();
            self.force_estimate_n[k] += gx * (force_impulse[k] / dt_s - self.force_estimate_n[k]);
            let gw = -(-self.torque_rate_per_s[k] * dt_s).exp_m1();
            self.torque_estimate_nm[k] += gw * (torque_impulse[k] / dt_s - self.torque_estimate_nm[k]);
        }
        self.force_estimate_n = finite_or_zero(self.force_estimate_n);
        self.torque_estimate_nm = finite_or_zero(self.torque_estimate_nm);
    }
}

pub(crate) fn positive_or(v: f64, fallback: f64) -> f64 {
    if v.is_finite() && v > 0.0 {
        v
    } else {
        fallback
    }
}

/// The errors of section 3.3.1 at the last call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingErrors {
    /// `e_x = x - x_d`, m.
    pub e_x_m: Vector3<f64>,
    /// `e_v = v - v_d`, m/s.
    pub e_v_m_s: Vector3<f64>,
    /// `e_R`, `Psi`, `E`.
    pub attitude: AttitudeError,
    /// `e_Omega = Omega - Omega_d`, rad/s.
    pub e_omega_rad_s: Vector3<f64>,
    /// The attitude target the torque tracked.
    pub target: AttitudeTarget,
    /// `f_c^d` (3.7), world frame, N.
    pub force_command_n: Vector3<f64>,
}

impl Default for TrackingErrors {
    fn default() -> Self {
        TrackingErrors {
            e_x_m: Vector3::zeros(),
            e_v_m_s: Vector3::zeros(),
            attitude: AttitudeError { e_r: Vector3::zeros(), psi: 0.0, e_matrix: Matrix3::zeros() },
            e_omega_rad_s: Vector3::zeros(),
            target: AttitudeTarget::fixed(Matrix3::identity()),
            force_command_n: Vector3::zeros(),
        }
    }
}

/// The chapter 3 controller: force (3.7), torque (3.8), thrust (3.9).
#[derive(Debug, Clone)]
pub struct GeometricController {
    config: GeometricConfig,
    mass_kg: f64,
    inertia: Matrix3<f64>,
    observer: DisturbanceObserver,
    filter: CommandFilter,
    prev: Option<(Time, RigidBodyState, Wrench)>,
    last: TrackingErrors,
}

impl GeometricController {
    /// A controller for a vehicle with the given nominal parameters. The
    /// config should have passed [`GeometricConfig::validate`].
    pub fn new(config: &GeometricConfig, nominal: &NominalParams) -> GeometricController {
        let mass_kg = positive_or(nominal.mass_kg, 1.0);
        let inertia_diag = nominal.inertia_diag_kg_m2.map(|i| positive_or(i, 1.0));
        GeometricController {
            config: config.clone(),
            mass_kg,
            inertia: diag(&inertia_diag),
            observer: DisturbanceObserver::new(
                config.force_observer_gain_kg_s,
                config.torque_observer_gain_kg_m2_s,
                mass_kg,
                inertia_diag,
            ),
            filter: CommandFilter::new(config.command_filter_rate_per_s),
            prev: None,
            last: TrackingErrors::default(),
        }
    }

    /// The observers (estimates stay zero when disabled).
    pub fn observer(&self) -> &DisturbanceObserver {
        &self.observer
    }

    /// The observers, for stepping them outside [`Controller::command`]
    /// (attitude-only runs).
    pub fn observer_mut(&mut self) -> &mut DisturbanceObserver {
        &mut self.observer
    }

    /// The errors of the last call.
    pub fn last_errors(&self) -> &TrackingErrors {
        &self.last
    }

    /// Torque (3.8) for a given attitude target, with the current torque
    /// disturbance estimate:
    /// `tau = -R_d^T e_R - K_Omega e_Omega + I Omega_d' + Omega x I Omega - d_Omega_bar`.
    pub fn attitude_torque(&self, state: &RigidBodyState, target: &AttitudeTarget) -> Vector3<f64> {
        let err =
            attitude_error(&state.world_from_body, &target.world_from_desired, &self.config.attitude_gain_nm);
        let w = state.omega_body_rad_s;
        let e_w = w - target.omega_d_rad_s;
        let tau = -target.world_from_desired.transpose() * err.e_r
            - diag(&self.config.angular_rate_gain_nm_s_rad) * e_w
            + self.inertia * target.omega_d_dot_rad_s2
            + w.cross(&(self.inertia * w))
            - self.observer.torque_estimate_nm;
        finite_or_zero(tau)
    }

    /// Rotational Lyapunov function of proposition 3.1,
    /// `V_R = e_Omega^T I e_Omega / 2 + Psi + c1 e_Omega . e_R + |Delta_Omega|^2 / 2`,
    /// with `Delta_Omega = d_Omega - d_Omega_bar` for the true torque
    /// disturbance `true_torque_disturbance_nm`.
    pub fn lyapunov_rotational(
        &self,
        state: &RigidBodyState,
        target: &AttitudeTarget,
        true_torque_disturbance_nm: &Vector3<f64>,
        c1: f64,
    ) -> f64 {
        let err =
            attitude_error(&state.world_from_body, &target.world_from_desired, &self.config.attitude_gain_nm);
        let e_w = state.omega_body_rad_s - target.omega_d_rad_s;
        let delta = true_torque_disturbance_nm - self.observer.torque_estimate_nm;
        0.5 * e_w.dot(&(self.inertia * e_w)) + err.psi + c1 * e_w.dot(&err.e_r) + 0.5 * delta.norm_squared()
    }

    /// Translational Lyapunov function of proposition 3.2,
    /// `V_x = m |e_v|^2 / 2 + e_x^T K_x e_x / 2 + c2 e_x . e_v + |Delta_x|^2 / 2`.
    pub fn lyapunov_translational(
        &self,
        state: &RigidBodyState,
        reference: &ReferenceSample,
        true_force_disturbance_n: &Vector3<f64>,
        c2: f64,
    ) -> f64 {
        let e_x = state.position_m - reference.position_m;
        let e_v = state.velocity_m_s - reference.velocity_m_s;
        let delta = true_force_disturbance_n - self.observer.force_estimate_n;
        0.5 * self.mass_kg * e_v.norm_squared()
            + 0.5 * e_x.dot(&(diag(&self.config.position_gain_n_m) * e_x))
            + c2 * e_x.dot(&e_v)
            + 0.5 * delta.norm_squared()
    }
}

impl Controller for GeometricController {
    fn command(&mut self, t: Time, state: &RigidBodyState, reference: &ReferenceSample) -> Wrench {
        let dt = elapsed_s(self.prev.map(|p| p.0), t);
        if let Some((_, prev_state, applied)) = self.prev {
            if self.config.observer_enabled {
                self.observer.update(dt, &prev_state, &applied, state);
            }
        }
        let e_x = state.position_m - reference.position_m;
        let e_v = state.velocity_m_s - reference.velocity_m_s;
        // (3.7)
        let f_c = finite_or_zero(
            -diag(&self.config.position_gain_n_m) * e_x - diag(&self.config.velocity_gain_n_s_m) * e_v
                + self.mass_kg * (reference.acceleration_m_s2 + GRAVITY_M_S2 * e3())
                - self.observer.force_estimate_n,
        );
        // (3.9) and section 3.4.1
        let thrust_n = f_c.norm();
        let r_d = desired_attitude(
            &f_c,
            &heading_from_yaw(reference.yaw_rad),
            &(state.world_from_body * Vector3::x()),
        );
        let target = self.filter.update(dt, &r_d);
        let torque = self.attitude_torque(state, &target);
        let wrench =
            Wrench { thrust_n: if thrust_n.is_finite() { thrust_n } else { 0.0 }, torque_body_nm: torque };
        self.last = TrackingErrors {
            e_x_m: e_x,
            e_v_m_s: e_v,
            attitude: attitude_error(&state.world_from_body, &r_d, &self.config.attitude_gain_nm),
            e_omega_rad_s: state.omega_body_rad_s - target.omega_d_rad_s,
            target,
            force_command_n: f_c,
        };
        self.prev = Some((t, *state, wrench));
        wrench
    }

    fn name(&self) -> &'static str {
        if self.config.observer_enabled {
            "geometric_ndob"
        } else {
            "geometric_exponential"
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_model::frames::rotation_about;

    fn nominal(m: f64, i: [f64; 3]) -> NominalParams {
        NominalParams {
            mass_kg: m,
            inertia_diag_kg_m2: i,
            arm_m: 0.315,
            thrust_coeff_n_s2: 1e-5,
            drag_coeff_nm_s2: 1e-7,
            motor_speed_min_rad_s: 0.0,
            motor_speed_max_rad_s: 2000.0,
        }
    }

    #[test]
    fn zero_error_commands_exact_hover() {
        // f = m g and tau = 0 to rounding (1e-12 relative) at the reference.
        let n = nominal(4.34, [0.082, 0.0845, 0.1377]);
        for observer_enabled in [true, false] {
            let cfg = GeometricConfig { observer_enabled, ..Default::default() };
            let mut c = GeometricController::new(&cfg, &n);
            let r = ReferenceSample::hover(Vector3::new(1.0, 2.0, 3.0), 0.0);
            let s = RigidBodyState { position_m: r.position_m, ..Default::default() };
            for k in 0..5 {
                let w = c.command(Time::from_millis(k), &s, &r);
                assert!((w.thrust_n - 4.34 * GRAVITY_M_S2).abs() < 1e-12 * 43.0);
                assert!(w.torque_body_nm.norm() < 1e-12);
            }
        }
    }

    #[test]
    fn force_observer_error_decays_at_ks_over_m() {
        // Constant tilt, constant thrust and a constant force disturbance give
        // a velocity linear in time, sampled exactly; the estimate must follow
        // d (1 - exp(-K_s t / m)) per axis (1e-9 N: rounding only).
        let m = 4.34;
        let mut obs = DisturbanceObserver::new([5.0, 3.0, 8.0], [5.0; 3], m, [0.1; 3]);
        let r = rotation_about(&Vector3::new(1.0, 1.0, 0.0), 0.2);
        let wrench = Wrench { thrust_n: 40.0, torque_body_nm: Vector3::zeros() };
        let d = Vector3::new(0.13, 0.2, 0.26);
        let accel = -GRAVITY_M_S2 * e3() + r * e3() * 40.0 / m + d / m;
        let at =
            |t: f64| RigidBodyState { velocity_m_s: accel * t, world_from_body: r, ..Default::default() };
        let dt = 1e-3;
        for k in 0..1000 {
            let t = k as f64 * dt;
            obs.update(dt, &at(t), &wrench, &at(t + dt));
            if (k + 1) % 250 == 0 {
                let t = t + dt;
                for (i, gain) in [5.0f64, 3.0, 8.0].iter().enumerate() {
                    let expected = d[i] * (1.0 - (-gain / m * t).exp());
                    assert!((obs.force_estimate_n()[i] - expected).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn torque_observer_error_decays_at_km_over_i() {
        // Constant Omega held by tau = Omega x I Omega - d: the estimate must
        // follow d (1 - exp(-K_m t / I_ii)) per axis (1e-9 N m: rounding).
        let inertia = [0.082, 0.0845, 0.1377];
        let mut obs = DisturbanceObserver::new([5.0; 3], [5.0; 3], 4.34, inertia);
        let w = Vector3::new(0.3, -0.2, 0.5);
        let d = Vector3::new(0.13, 0.2, 0.26);
        let i = diag(&inertia);
        let wrench = Wrench { thrust_n: 0.0, torque_body_nm: w.cross(&(i * w)) - d };
        let s = RigidBodyState { omega_body_rad_s: w, ..Default::default() };
        let dt = 1e-3;
        for k in 1..=100 {
            obs.update(dt, &s, &wrench, &s);
            let t = k as f64 * dt;
            for a in 0..3 {
                let expected = d[a] * (1.0 - (-5.0 / inertia[a] * t).exp());
                assert!((obs.torque_estimate_nm()[a] - expected).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn validate_names_the_field() {
        let cfg = GeometricConfig { velocity_gain_n_s_m: [1.0, -1.0, 1.0], ..Default::default() };
        let err = cfg.validate().unwrap_err().to_string();
        assert!(err.contains("velocity_gain_n_s_m[1]"), "{err}");
        assert!(GeometricConfig::default().validate().is_ok());
    }

    #[test]
    fn finite_output_for_extreme_finite_input() {
        let n = nominal(4.34, [0.082, 0.0845, 0.1377]);
        let mut c = GeometricController::new(&GeometricConfig::default(), &n);
        let r = ReferenceSample::hover(Vector3::zeros(), 0.0);
        let s = RigidBodyState {
            position_m: Vector3::new(1e150, -1e150, 0.0),
            velocity_m_s: Vector3::new(0.0, 1e200, 0.0),
            world_from_body: Matrix3::zeros(),
            omega_body_rad_s: Vector3::new(1e150, 0.0, 0.0),
        };
        for k in 0..3 {
            assert!(c.command(Time::from_millis(k), &s, &r).is_finite());
        }
    }
}
