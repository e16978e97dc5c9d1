//! The teleop wire protocol: message types, the one encode/decode entry point,
//! key expressions and authentication. No I/O (SPEC section 2, rule 3).

pub mod messages;
pub mod time;

pub use messages::*;
pub use time::Time;
