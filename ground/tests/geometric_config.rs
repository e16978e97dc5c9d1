//! The geometric controllers' configuration sections as they appear in
//! scenario TOML: defaults are the thesis tables, unknown fields are
//! rejected, a round trip is lossless, and validation names the field.

use teleop_ground::controllers::adaptive::AdaptiveConfig;
use teleop_ground::controllers::finite_time::FiniteTimeConfig;
use teleop_ground::controllers::geometric::GeometricConfig;
use teleop_ground::controllers::predictor_feedback::PredictorFeedbackConfig;

fn check<T>(partial: &str, unknown: &str)
where
    T: serde::de::DeserializeOwned + serde::Serialize + Default + PartialEq + std::fmt::Debug,
{
    let empty: T = toml::from_str("").unwrap();
    assert_eq!(empty, T::default());
    let parsed: T = toml::from_str(partial).unwrap();
    assert_ne!(parsed, T::default(), "{partial} changed nothing");
    let text = toml::to_string(&parsed).unwrap();
    assert_eq!(toml::from_str::<T>(&text).unwrap(), parsed);
    let err = toml::from_str::<T>(unknown).unwrap_err().to_string();
    assert!(err.contains("unknown field"), "{err}");
}

#[test]
fn sections_parse_with_defaults_and_reject_unknown_fields() {
    check::<GeometricConfig>("observer_enabled = false\nposition_gain_n_m = [1.0, 2.0, 3.0]", "k_x = 4.0");
    check::<AdaptiveConfig>("cg_max_m = [0.06, 0.06, 0.03]", "sigma = 0.005");
    check::<FiniteTimeConfig>("alpha = 0.7", "exponent = 0.8");
    check::<PredictorFeedbackConfig>("attitude_gain_nm = 1.0", "k_r = 1.0");
}

#[test]
fn defaults_are_the_thesis_tables() {
    let g = GeometricConfig::default(); // table 3.1
    assert_eq!(
        (g.position_gain_n_m, g.velocity_gain_n_s_m, g.attitude_gain_nm, g.angular_rate_gain_nm_s_rad),
        ([4.0; 3], [10.0; 3], [10.0; 3], [5.0; 3])
    );
    assert_eq!((g.force_observer_gain_kg_s, g.torque_observer_gain_kg_m2_s), ([5.0; 3], [5.0; 3]));
    let a = AdaptiveConfig::default(); // table 4.1
    assert_eq!(
        (a.position_gain_n_m, a.velocity_gain_n_s_m, a.attitude_gain_nm),
        ([3.0; 3], [2.0; 3], [2.0; 3])
    );
    assert_eq!((a.inertia_adaptation_rate, a.cg_adaptation_rate, a.mass_adaptation_rate), (0.2, 0.2, 0.2));
    assert_eq!((a.command_filter_rate_per_s, a.cg_projection_margin_m), ([50.0; 3], 0.005));
    let f = FiniteTimeConfig::default(); // table 7.1
    assert_eq!((f.alpha, f.epsilon, f.composite_attitude_gain), (0.8, 0.001, [2.0; 3]));
    let p = PredictorFeedbackConfig::default(); // SPEC 6
    assert_eq!((p.attitude_gain_nm, p.angular_rate_gain_nm_s_rad), (8.81, 2.54));
}

#[test]
fn validation_names_the_field_path() {
    let cfg: GeometricConfig = toml::from_str("angular_rate_gain_nm_s_rad = [5.0, 5.0, -1.0]").unwrap();
    let err = cfg.validate().unwrap_err().within("ground.controller").to_string();
    assert_eq!(err, "ground.controller.angular_rate_gain_nm_s_rad[2] must be finite and > 0, got -1");
    let cfg = AdaptiveConfig { mass_adaptation_rate: f64::NAN, ..Default::default() };
    assert!(cfg.validate().unwrap_err().to_string().starts_with("mass_adaptation_rate "));
    let cfg = FiniteTimeConfig { epsilon: 0.0, ..Default::default() };
    assert!(cfg.validate().unwrap_err().to_string().starts_with("epsilon "));
    for ok in [
        GeometricConfig::default().validate(),
        AdaptiveConfig::default().validate(),
        FiniteTimeConfig::default().validate(),
        PredictorFeedbackConfig::default().validate(),
    ] {
        assert!(ok.is_ok());
    }
}
