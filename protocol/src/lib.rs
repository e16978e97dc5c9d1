//! The teleop wire protocol: message types, the one encode/decode entry point,
//! key expressions and authentication. No I/O (SPEC section 2, rule 3).

pub mod auth;
pub mod codec;
pub mod keys;
pub mod messages;
pub mod ros2;
pub mod time;
pub mod window;

pub use auth::{Key, KeyError, KeyRing, ReplayReason, Role, Signer, Verifier};
pub use codec::{decode, encode, encode_into, DecodeError, Decoded, EncodeError, Envelope, SignatureInfo};
pub use messages::*;
pub use time::Time;
pub use window::{SeqWindow, SlidingWindow, TimestampWindow, WindowVerdict, SEQ_MAX_STEP};
