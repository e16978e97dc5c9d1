//! Errors of the vehicle crate: configuration errors are the model's
//! (`teleop_model::ConfigError`), so one field-path message format serves
//! the parameters and the vehicle's own settings.

pub(crate) use teleop_model::error::check;
pub use teleop_model::error::ConfigError;
