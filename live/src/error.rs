//! The live crate's error type. Libraries report typed errors (thiserror);
//! the binary wraps them in anyhow and prints the whole chain once.

use std::error::Error as StdError;

/// A boxed underlying error (zenoh's own errors are this type).
pub type BoxError = Box<dyn StdError + Send + Sync + 'static>;

/// Why a live node, relay, link or run could not start or go on. `Display`
/// says what was being done; the cause, when there is one, is `source()`.
#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    /// Doing `what` failed; `source` says how.
    #[error("{what}")]
    Failed {
        what: String,
        #[source]
        source: BoxError,
    },
    /// A refusal with no underlying error (a bad value, a child process
    /// that exited, a run that cannot be scored).
    #[error("{0}")]
    Refused(String),
    /// A ground configuration the station core refused.
    #[error(transparent)]
    Ground(#[from] teleop_ground::ConfigError),
    /// A vehicle configuration the vehicle core or plant refused.
    #[error(transparent)]
    Vehicle(#[from] teleop_model::ConfigError),
    /// A link configuration the delay line refused.
    #[error(transparent)]
    Netsim(#[from] teleop_netsim::ConfigError),
    /// The live plant (a real autopilot's link) could not be opened.
    #[error(transparent)]
    Plant(#[from] crate::mavlink_link::LivePlantError),
    /// The netsim relay could not start.
    #[error(transparent)]
    Relay(#[from] crate::relay::RelayError),
}

impl LiveError {
    /// A [`LiveError::Refused`] saying `why`.
    pub fn refused(why: impl Into<String>) -> LiveError {
        LiveError::Refused(why.into())
    }
}

/// This crate's results.
pub type Result<T, E = LiveError> = std::result::Result<T, E>;

/// Says what was being done when an error happened:
/// `session.declare_subscriber(key).await.context("subscribing to states")?`.
pub trait Context<T> {
    /// The error, as a [`LiveError::Failed`] doing `what`.
    fn context(self, what: impl Into<String>) -> Result<T>;
    /// [`Context::context`] with the words made only on failure.
    fn with_context<S: Into<String>>(self, what: impl FnOnce() -> S) -> Result<T>;
}

impl<T, E: Into<BoxError>> Context<T> for std::result::Result<T, E> {
    fn context(self, what: impl Into<String>) -> Result<T> {
        self.map_err(|source| LiveError::Failed { what: what.into(), source: source.into() })
    }

    fn with_context<S: Into<String>>(self, what: impl FnOnce() -> S) -> Result<T> {
        self.map_err(|source| LiveError::Failed { what: what().into(), source: source.into() })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The words and the cause stay apart, so a printer of the chain
    /// (anyhow's `{:#}`) shows each once.
    #[test]
    fn context_keeps_the_cause_as_its_source() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        let error = Err::<(), _>(io).context("reading teleop.key").unwrap_err();
        assert_eq!(error.to_string(), "reading teleop.key");
        assert_eq!(error.source().map(|s| s.to_string()).as_deref(), Some("no such file"));
        let refused = LiveError::refused("vehicle 3 exited");
        assert!(refused.source().is_none());
        assert_eq!(refused.to_string(), "vehicle 3 exited");
    }
}
