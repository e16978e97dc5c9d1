//! Closed-loop harness for the geometric controller tests: ideal actuation,
//! no network delay, controller and plant (`step_rigid_body`, RK4) both at
//! `dt`, disturbances as the plant's `ExternalWrench`.
#![allow(dead_code)]

use nalgebra::Vector3;
use teleop_ground::controllers::{Controller, ReferenceSample};
use teleop_model::dynamics::{step_rigid_body, ExternalWrench, RigidBodyModel};
use teleop_model::{RigidBodyState, Wrench};
use teleop_protocol::{NominalParams, Time};

pub const LEE_INERTIA: [f64; 3] = [0.082, 0.0845, 0.1377];
pub const F450_INERTIA: [f64; 3] = [0.006, 0.008, 0.015];
pub const DIST: [f64; 3] = [0.13, 0.2, 0.26];

pub fn nominal(mass_kg: f64, inertia_diag_kg_m2: [f64; 3]) -> NominalParams {
    NominalParams {
        mass_kg,
        inertia_diag_kg_m2,
        arm_m: 0.315,
        thrust_coeff_n_s2: 1e-5,
        drag_coeff_nm_s2: 1e-7,
        motor_speed_min_rad_s: 0.0,
        motor_speed_max_rad_s: 3000.0,
    }
}

/// The thesis's helix `x_d = [2 cos(pi t/10), 2 sin(pi t/10), t/2]` with
/// `b1d` along `x_d'` (chapters 3, 4, 7).
pub fn helix(t_s: f64) -> ReferenceSample {
    teleop_ground::reference::ReferenceConfig::Helix(teleop_ground::reference::HelixReference::default())
        .sample(t_s)
}

/// Disturbance profiles of SPEC section 7.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Disturbance {
    None,
    /// `[0.13, 0.2, 0.26] atan(t/2)` on force and torque.
    Ramp,
    /// `[0.13, 0.2, 0.26]` on force and torque.
    Constant,
}

impl Disturbance {
    pub fn at(self, t_s: f64) -> ExternalWrench {
        let d = Vector3::from(DIST);
        let v = match self {
            Disturbance::None => Vector3::zeros(),
            Disturbance::Ramp => d * (t_s / 2.0).atan(),
            Disturbance::Constant => d,
        };
        ExternalWrench { force_world_n: v, torque_body_nm: v }
    }
}

/// Per-axis results of one run.
#[derive(Debug, Clone, Copy)]
pub struct RunStats {
    /// RMS of `x - x_d` per axis over the horizon, m.
    pub rms_m: [f64; 3],
    /// Time after which `|x_i - x_d,i| <= band` for the rest of the run, s.
    pub settle_s: [f64; 3],
    pub final_state: RigidBodyState,
    /// Largest `|Omega|` seen (a divergence indicator), rad/s.
    pub max_omega_rad_s: f64,
}

/// One closed-loop setup.
#[derive(Debug, Clone, Copy)]
pub struct Scenario {
    pub model: RigidBodyModel,
    pub initial: RigidBodyState,
    pub disturbance: Disturbance,
    pub horizon_s: f64,
    pub dt_s: f64,
    /// Band for [`RunStats::settle_s`], m.
    pub band_m: f64,
}

impl Scenario {
    /// 60 s at 1 kHz from rest at the origin, 0.02 m band (SPEC 7).
    pub fn thesis(model: RigidBodyModel, disturbance: Disturbance) -> Scenario {
        Scenario {
            model,
            initial: RigidBodyState::default(),
            disturbance,
            horizon_s: 60.0,
            dt_s: 1e-3,
            band_m: 0.02,
        }
    }

    /// Runs `controller`; `observe` is called after each control step with
    /// the time, the state the controller saw, the controller and the wrench.
    pub fn run<C: Controller>(
        &self,
        controller: &mut C,
        reference: impl Fn(f64) -> ReferenceSample,
        mut observe: impl FnMut(f64, &RigidBodyState, &C, &Wrench),
    ) -> RunStats {
        let dt_s = self.dt_s;
        let steps = (self.horizon_s / dt_s).round() as i64;
        let mut state = self.initial;
        let mut sum_sq = [0.0; 3];
        let mut settle = [0.0; 3];
        let mut max_omega: f64 = 0.0;
        for k in 0..steps {
            let t_s = k as f64 * dt_s;
            let r = reference(t_s);
            let e = state.position_m - r.position_m;
            for i in 0..3 {
                sum_sq[i] += e[i] * e[i];
                if e[i].abs() > self.band_m {
                    settle[i] = t_s + dt_s;
                }
            }
            max_omega = max_omega.max(state.omega_body_rad_s.norm());
            let t = Time::from_nanos((t_s * 1e9).round() as i64);
            let w = controller.command(t, &state, &r);
            assert!(w.is_finite(), "non-finite wrench at t = {t_s}");
            observe(t_s, &state, controller, &w);
            state = step_rigid_body(&self.model, &state, &w, &self.disturbance.at(t_s), dt_s);
        }
        let rms_m = sum_sq.map(|s| (s / steps as f64).sqrt());
        RunStats { rms_m, settle_s: settle, final_state: state, max_omega_rad_s: max_omega }
    }
}
