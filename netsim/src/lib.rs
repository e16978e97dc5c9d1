//! teleop-netsim: the netem-like delay line (SPEC section 2, "netsim"), a
//! sans-I/O core driven by virtual time. The zenoh relay (`teleop_live::relay`)
//! drives it in the live runtime, the lockstep runner in tests and sweeps;
//! this crate opens no socket and reads no clock.
//!
//! Feature anchor: Linux `tc netem` (delay/jitter/correlation/distribution,
//! `loss random`, `loss gemodel p r 1-h 1-k`, duplicate, reorder with gap,
//! rate with packet overhead, limit), plus scheduled outages and a FIFO
//! ordering option. Where this departs from netem it says so in the docs:
//! delay correlation is a Gaussian copula that keeps the marginal
//! (`distribution` module), loss is decided before duplication, and
//! reordered packets still pass the rate limiter.

pub mod config;
pub mod delay_line;
pub mod distribution;
pub mod parse;
pub mod prior;
pub mod stats;

pub use config::{ConfigError, LinkConfig, LossConfig, LossModel, NetsimConfig, Ordering};
pub use delay_line::{DelayLine, Delivery, NetsimLines};
pub use distribution::{standard_normal_cdf, Distribution, EmpiricalTable, TableError, PARETO_CAP};
pub use parse::{parse_duration_s, parse_probability, parse_rate_bytes_per_s, ParseValueError};
pub use prior::availability_delay_s;
pub use stats::LinkStatsReport;
