//! The live runtime (SPEC section 2, rule 2): tokio + zenoh, wall-clock time,
//! driving the same sans-I/O cores as the lockstep runner.

pub mod session;
