//! Configuration errors of the model and of the crates built on it
//! (`vehicle` re-exports them).

/// A configuration value out of range; the message names the field path
/// (e.g. `vehicle.params.mass_kg must be positive, got -1`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("{field} {requirement}, got {got}")]
    Invalid { field: String, requirement: String, got: String },
}

impl ConfigError {
    /// `field` fails `requirement`; `got` is shown with `Debug`.
    pub fn invalid(
        field: impl Into<String>,
        requirement: impl Into<String>,
        got: impl std::fmt::Debug,
    ) -> Self {
        ConfigError::Invalid { field: field.into(), requirement: requirement.into(), got: format!("{got:?}") }
    }
}

/// Checks used by every `validate` (here and in `vehicle`).
pub mod check {
    use super::ConfigError;

    pub fn finite(field: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(ConfigError::invalid(field, "must be finite", v))
        }
    }
    pub fn finite3(field: &str, v: &[f64; 3]) -> Result<(), ConfigError> {
        if v.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(ConfigError::invalid(field, "must be finite", v))
        }
    }
    pub fn positive(field: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(ConfigError::invalid(field, "must be positive and finite", v))
        }
    }
    pub fn non_negative(field: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v >= 0.0 {
            Ok(())
        } else {
            Err(ConfigError::invalid(field, "must be non-negative and finite", v))
        }
    }
    pub fn non_negative3(field: &str, v: &[f64; 3]) -> Result<(), ConfigError> {
        if v.iter().all(|x| x.is_finite() && *x >= 0.0) {
            Ok(())
        } else {
            Err(ConfigError::invalid(field, "must be non-negative and finite", v))
        }
    }
    pub fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
        if v.is_finite() && (lo..=hi).contains(&v) {
            Ok(())
        } else {
            Err(ConfigError::invalid(field, format!("must be within [{lo}, {hi}]"), v))
        }
    }
}
