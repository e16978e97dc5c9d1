//! Configuration errors: every message names the offending field path, as it
//! appears in the scenario TOML (e.g. `ground.controller.c[0]`).

/// A configuration value that cannot be used.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    /// `field` (a dotted path) holds a value outside its allowed range.
    #[error("{field} {message}")]
    Invalid { field: String, message: String },
    /// The predictor gains break the exact delay bound (SPEC 5.1).
    #[error("{0}")]
    Uncertified(String),
}

impl ConfigError {
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> ConfigError {
        ConfigError::Invalid { field: field.into(), message: message.into() }
    }

    /// The same error with `prefix.` prepended to its field path, so nested
    /// sections report their full path.
    pub fn within(self, prefix: &str) -> ConfigError {
        match self {
            ConfigError::Invalid { field, message } => {
                ConfigError::Invalid { field: format!("{prefix}.{field}"), message }
            }
            other => other,
        }
    }
}

/// `Ok` when `value` is finite and strictly positive.
pub(crate) fn positive(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, format!("must be finite and > 0, got {value}")))
    }
}

/// `Ok` when `value` is finite and not negative.
pub(crate) fn non_negative(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, format!("must be finite and >= 0, got {value}")))
    }
}

/// `Ok` when `value` is finite.
pub(crate) fn finite(field: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, format!("must be finite, got {value}")))
    }
}

/// `Ok` when `value` lies in `[lo, hi]`.
pub(crate) fn within(field: &str, value: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= lo && value <= hi {
        Ok(())
    } else {
        Err(ConfigError::invalid(field, format!("must be within [{lo}, {hi}], got {value}")))
    }
}
