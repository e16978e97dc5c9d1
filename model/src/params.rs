//! Vehicle parameter presets (SPEC section 4) and their overrides.

use crate::error::{check, ConfigError};
use crate::frames::GRAVITY_M_S2;
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};
use teleop_protocol::NominalParams;

/// A named parameter set of SPEC section 4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Preset {
    /// Chapter 5 vehicle (table 5.1): m 0.468 kg, I diag (4.1e-3, 4.1e-3,
    /// 8.8e-3) kg m^2, l 0.225 m, k_t 2.98e-6 N s^2, k_d 1.14e-7 N m s^2.
    /// The thesis gives no speed limit: `w_max` 880 rad/s is assumed, a
    /// thrust-to-weight ratio of about 2 (hover is at 620 rad/s).
    #[default]
    #[serde(rename = "thesis-ch5")]
    ThesisCh5,
    /// Lee et al. 2010's vehicle (chapters 3, 6, 7): m 4.34 kg, I diag
    /// (0.082, 0.0845, 0.1377) kg m^2, arm 0.315 m, yaw-torque-to-thrust ratio
    /// 8.004e-4 m (Lee, Leok, McClamroch 2010). They give no rotor constants:
    /// assumed `w_max` = 1000 rad/s at thrust-to-weight 2, so
    /// `k_t = 2 m g / (4 w_max^2)` = 2.1288e-5 N s^2 and `k_d = 8.004e-4 k_t`.
    #[serde(rename = "lee-4.34")]
    Lee434,
    /// The F450 of appendix A / chapter 4: m 1.0 kg, I diag (0.006, 0.008,
    /// 0.015) kg m^2 (table 3.3's hardware has I_zz 0.02), arm 0.225 m,
    /// 10x4.5 propellers on 1000 KV motors with a 3-cell battery. Assumed from
    /// typical static coefficients of a 10x4.5 propeller (C_T ~ 0.10,
    /// C_P ~ 0.04, rho 1.225 kg/m^3, D 0.254 m): `k_t = C_T rho D^4 / (2 pi)^2`
    /// = 1.29e-5 N s^2, `k_d = C_P rho D^5 / (2 pi)^3` = 2.09e-7 N m s^2; loaded
    /// speed about 7500 rpm on 11.1 V gives `w_max` = 785 rad/s (about 0.8 kgf
    /// per rotor, thrust-to-weight 3.2).
    #[serde(rename = "f450-1kg")]
    F4501kg,
}

/// Fully resolved physical parameters of one vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleParams {
    pub mass_kg: f64,
    /// Diagonal of `I_o` about the geometric centre, body frame.
    pub inertia_diag_kg_m2: [f64; 3],
    /// Products of inertia `[I_xy, I_xz, I_yz]` (the off-diagonal entries of `I_o`).
    pub inertia_products_kg_m2: [f64; 3],
    /// `r_G`, CG relative to the geometric centre, body frame.
    pub r_g_body_m: [f64; 3],
    pub arm_m: f64,
    /// `k_t` in `T_i = k_t w_i^2`.
    pub thrust_coeff_n_s2: f64,
    /// `k_d` in the yaw torque of SPEC section 1.
    pub drag_coeff_nm_s2: f64,
    pub motor_speed_min_rad_s: f64,
    pub motor_speed_max_rad_s: f64,
}

impl Preset {
    pub fn params(self) -> VehicleParams {
        match self {
            Preset::ThesisCh5 => VehicleParams {
                mass_kg: 0.468,
                inertia_diag_kg_m2: [4.1e-3, 4.1e-3, 8.8e-3],
                inertia_products_kg_m2: [0.0; 3],
                r_g_body_m: [0.0; 3],
                arm_m: 0.225,
                thrust_coeff_n_s2: 2.98e-6,
                drag_coeff_nm_s2: 1.14e-7,
                motor_speed_min_rad_s: 0.0,
                motor_speed_max_rad_s: 880.0,
            },
            Preset::Lee434 => {
                let w_max = 1000.0;
                let k_t = 2.0 * 4.34 * GRAVITY_M_S2 / (4.0 * w_max * w_max);
                VehicleParams {
                    mass_kg: 4.34,
                    inertia_diag_kg_m2: [0.082, 0.0845, 0.1377],
                    inertia_products_kg_m2: [0.0; 3],
                    r_g_body_m: [0.0; 3],
                    arm_m: 0.315,
                    thrust_coeff_n_s2: k_t,
                    drag_coeff_nm_s2: 8.004e-4 * k_t,
                    motor_speed_min_rad_s: 0.0,
                    motor_speed_max_rad_s: w_max,
                }
            }
            Preset::F4501kg => VehicleParams {
                mass_kg: 1.0,
                inertia_diag_kg_m2: [0.006, 0.008, 0.015],
                inertia_products_kg_m2: [0.0; 3],
                r_g_body_m: [0.0; 3],
                arm_m: 0.225,
                thrust_coeff_n_s2: 1.29e-5,
                drag_coeff_nm_s2: 2.09e-7,
                motor_speed_min_rad_s: 0.0,
                motor_speed_max_rad_s: 785.0,
            },
        }
    }
}

/// Per-parameter overrides of a preset; an absent field keeps the preset's value.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ParamOverrides {
    /// Mass, kg.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mass_kg: Option<f64>,
    /// Diagonal of the inertia about the geometric centre, kg m^2.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inertia_diag_kg_m2: Option<[f64; 3]>,
    /// Products of inertia `[I_xy, I_xz, I_yz]`, kg m^2 (default zero).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub inertia_products_kg_m2: Option<[f64; 3]>,
    /// CG offset from the geometric centre, body frame, m (default zero;
    /// chapter 4 uses [0.02, 0.02, 0.01] and [0.04, 0.04, 0.02]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub r_g_body_m: Option<[f64; 3]>,
    /// Rotor arm length, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arm_m: Option<f64>,
    /// Rotor thrust coefficient `k_t`, N s^2.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub thrust_coeff_n_s2: Option<f64>,
    /// Rotor drag coefficient `k_d`, N m s^2.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drag_coeff_nm_s2: Option<f64>,
    /// Lowest rotor speed while armed, rad/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motor_speed_min_rad_s: Option<f64>,
    /// Highest rotor speed, rad/s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub motor_speed_max_rad_s: Option<f64>,
}

impl ParamOverrides {
    /// `base` with every present override applied.
    pub fn apply(&self, base: VehicleParams) -> VehicleParams {
        VehicleParams {
            mass_kg: self.mass_kg.unwrap_or(base.mass_kg),
            inertia_diag_kg_m2: self.inertia_diag_kg_m2.unwrap_or(base.inertia_diag_kg_m2),
            inertia_products_kg_m2: self.inertia_products_kg_m2.unwrap_or(base.inertia_products_kg_m2),
            r_g_body_m: self.r_g_body_m.unwrap_or(base.r_g_body_m),
            arm_m: self.arm_m.unwrap_or(base.arm_m),
            thrust_coeff_n_s2: self.thrust_coeff_n_s2.unwrap_or(base.thrust_coeff_n_s2),
            drag_coeff_nm_s2: self.drag_coeff_nm_s2.unwrap_or(base.drag_coeff_nm_s2),
            motor_speed_min_rad_s: self.motor_speed_min_rad_s.unwrap_or(base.motor_speed_min_rad_s),
            motor_speed_max_rad_s: self.motor_speed_max_rad_s.unwrap_or(base.motor_speed_max_rad_s),
        }
    }
}

impl VehicleParams {
    /// `I_o` as a matrix.
    pub fn inertia_matrix_kg_m2(&self) -> Matrix3<f64> {
        let [ixx, iyy, izz] = self.inertia_diag_kg_m2;
        let [ixy, ixz, iyz] = self.inertia_products_kg_m2;
        Matrix3::new(ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)
    }

    pub fn r_g(&self) -> Vector3<f64> {
        Vector3::from(self.r_g_body_m)
    }

    /// What the vehicle reports to the ground (the protocol's view).
    pub fn nominal(&self) -> NominalParams {
        NominalParams {
            mass_kg: self.mass_kg,
            inertia_diag_kg_m2: self.inertia_diag_kg_m2,
            arm_m: self.arm_m,
            thrust_coeff_n_s2: self.thrust_coeff_n_s2,
            drag_coeff_nm_s2: self.drag_coeff_nm_s2,
            motor_speed_min_rad_s: self.motor_speed_min_rad_s,
            motor_speed_max_rad_s: self.motor_speed_max_rad_s,
        }
    }

    /// Physical sanity: positive mass and rotor constants, speed range,
    /// inertia about O and about the CG positive definite. `path` prefixes
    /// field names in errors.
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        let f = |name: &str| format!("{path}.{name}");
        check::positive(&f("mass_kg"), self.mass_kg)?;
        check::finite3(&f("inertia_diag_kg_m2"), &self.inertia_diag_kg_m2)?;
        check::finite3(&f("inertia_products_kg_m2"), &self.inertia_products_kg_m2)?;
        check::finite3(&f("r_g_body_m"), &self.r_g_body_m)?;
        check::positive(&f("arm_m"), self.arm_m)?;
        check::positive(&f("thrust_coeff_n_s2"), self.thrust_coeff_n_s2)?;
        check::non_negative(&f("drag_coeff_nm_s2"), self.drag_coeff_nm_s2)?;
        check::non_negative(&f("motor_speed_min_rad_s"), self.motor_speed_min_rad_s)?;
        check::positive(&f("motor_speed_max_rad_s"), self.motor_speed_max_rad_s)?;
        if self.motor_speed_max_rad_s <= self.motor_speed_min_rad_s {
            return Err(ConfigError::invalid(
                f("motor_speed_max_rad_s"),
                "must exceed motor_speed_min_rad_s",
                self.motor_speed_max_rad_s,
            ));
        }
        let i_o = self.inertia_matrix_kg_m2();
        if i_o.cholesky().is_none() {
            return Err(ConfigError::invalid(
                f("inertia_diag_kg_m2"),
                "must give a positive-definite inertia",
                i_o,
            ));
        }
        let hat_rg = crate::frames::hat(&self.r_g());
        let i_g = i_o + self.mass_kg * hat_rg * hat_rg;
        if i_g.cholesky().is_none() {
            return Err(ConfigError::invalid(
                f("r_g_body_m"),
                "must leave the inertia about the CG (I_o + m hat(r_G)^2) positive definite",
                self.r_g_body_m,
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_hold_the_spec_values_and_hover_within_their_speed_range() {
        let ch5 = Preset::ThesisCh5.params();
        assert_eq!(
            (ch5.mass_kg, ch5.arm_m, ch5.thrust_coeff_n_s2, ch5.drag_coeff_nm_s2),
            (0.468, 0.225, 2.98e-6, 1.14e-7)
        );
        let lee = Preset::Lee434.params();
        assert_eq!(lee.inertia_diag_kg_m2, [0.082, 0.0845, 0.1377]);
        // Lee et al.'s yaw-torque-to-thrust ratio, exactly.
        assert!((lee.drag_coeff_nm_s2 / lee.thrust_coeff_n_s2 - 8.004e-4).abs() < 1e-15);
        assert_eq!(Preset::F4501kg.params().inertia_diag_kg_m2, [0.006, 0.008, 0.015]);
        for p in [Preset::ThesisCh5, Preset::Lee434, Preset::F4501kg] {
            let v = p.params();
            v.validate("vehicle.params").unwrap();
            let hover_w = (v.mass_kg * GRAVITY_M_S2 / (4.0 * v.thrust_coeff_n_s2)).sqrt();
            let ratio =
                4.0 * v.thrust_coeff_n_s2 * v.motor_speed_max_rad_s.powi(2) / (v.mass_kg * GRAVITY_M_S2);
            assert!(hover_w < v.motor_speed_max_rad_s, "{p:?}");
            assert!((1.9..3.5).contains(&ratio), "{p:?}: thrust-to-weight {ratio}");
        }
    }

    #[test]
    fn overrides_apply_and_bad_values_name_their_field() {
        let o =
            ParamOverrides { mass_kg: Some(2.0), r_g_body_m: Some([0.02, 0.02, 0.01]), ..Default::default() };
        let p = o.apply(Preset::F4501kg.params());
        assert_eq!((p.mass_kg, p.r_g_body_m, p.arm_m), (2.0, [0.02, 0.02, 0.01], 0.225));
        let bad = ParamOverrides { mass_kg: Some(-1.0), ..Default::default() }.apply(p);
        let e = bad.validate("vehicle.params").unwrap_err().to_string();
        assert!(e.starts_with("vehicle.params.mass_kg must be positive"), "{e}");
        let bad =
            ParamOverrides { inertia_diag_kg_m2: Some([0.01, -0.01, 0.02]), ..Default::default() }.apply(p);
        assert!(bad.validate("p").unwrap_err().to_string().starts_with("p.inertia_diag_kg_m2"));
        // A CG so far out that the inertia about it is no longer positive definite.
        let bad = ParamOverrides { r_g_body_m: Some([0.0, 0.0, 0.2]), ..Default::default() }.apply(p);
        assert!(bad.validate("p").unwrap_err().to_string().starts_with("p.r_g_body_m"));
    }
}
