//! Scenarios (SPEC sections 2 and 7): scenario files and their overrides, the
//! lockstep runtime, the run pipeline every runtime shares, metrics, traces
//! and sweeps.

pub mod lockstep;
pub mod metrics;
pub mod pipeline;
pub mod plot;
pub mod recorder;
pub mod report;
pub mod scenario;
pub mod sweep;
pub mod trace;

pub use lockstep::{
    run_lockstep, run_lockstep_observed, run_lockstep_timed, RunError, RunOptions, RunOutput, Stage,
    StageLaps,
};
pub use metrics::{PacketCounts, RunMetrics, VehicleMetrics};
pub use scenario::{Override, Scenario, ScenarioError};
pub use trace::{RunObserver, Trace};
