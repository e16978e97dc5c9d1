//! The live runtime (SPEC section 2, rule 2): tokio + zenoh, wall-clock time,
//! driving the same sans-I/O cores as the lockstep runner.

pub mod auth;
pub mod clock;
pub mod ground_node;
pub mod orchestrator;
pub mod run;
pub mod score;
pub mod session;
pub mod spawn;
pub mod telemetry;
pub mod vehicle_node;

pub use clock::LiveClock;
