//! teleop-live: the live runtime and every piece of I/O (SPEC section 2,
//! rule 2; issue 16). The deterministic crates (`protocol`, `model`,
//! `netsim`, `vehicle`, `ground`, `scenarios`) open no socket, spawn no
//! thread and read no clock; this crate drives their cores over zenoh
//! (tokio), the wall clock, MAVLink sockets and serial ports, child
//! processes and key files. The `teleop` binary is a thin command line over
//! it, and end-to-end tests can run its nodes in-process.
//!
//! - [`session`]: the one place a zenoh session is opened (QoS, bounds);
//! - [`relay`]: the netsim relay between the ground and vehicle networks;
//! - [`vehicle_node`], [`ground_node`]: the nodes around the cores;
//! - [`run`]: every node in one process; [`spawn`]: each in its own;
//! - [`telemetry`]: the observer messages a spawned run is scored from;
//! - [`mavlink_link`]: UDP, TCP and serial links to an autopilot;
//! - [`clock`], [`orchestrator`]: shared start, tickers, stdin control;
//! - [`auth`], [`key_file`]: keys on disk and per-link authentication;
//! - [`tls`]: certificates for TLS and mutual TLS on every session.

pub mod acl;
pub mod auth;
pub mod clock;
pub mod error;
pub mod fleet_bench;
pub mod gcs_link;
pub mod ground_node;
pub mod key_file;
pub mod mavlink_link;
pub mod orchestrator;
pub mod relay;
pub mod ros2_link;
pub mod run;
pub mod sched;
pub mod session;
pub mod spawn;
pub mod telemetry;
pub mod tls;
pub mod vehicle_node;

pub use clock::LiveClock;
pub use error::{Context, LiveError, Result};

/// The tokio runtime every live command runs on (multi-threaded, timers and
/// I/O on): built in this one place.
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("starting the tokio runtime")
}
