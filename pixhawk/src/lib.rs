//! The Pixhawk plant over MAVLink (SPEC sections 2 and 4: "Plants: the
//! simulated rigid body or a Pixhawk over MAVLink"), and a PX4 emulator to
//! test it. Sans-I/O first: the offboard protocol ([`offboard`]) and the
//! emulator ([`emulator`]) are plain structs fed bytes and time; the
//! backend ([`backend`]) sits on a non-blocking byte [`transport`]; the
//! socket and serial links under it are `teleop_live::mavlink_link`'s.
//! Its own crate so that the vehicle core, the ground and the lockstep
//! runtime build without MAVLink: the lockstep runtime takes this crate's
//! [`lockstep_plant`] through `RunOptions::plant` when a scenario asks for
//! `vehicle.plant = "px4-emu"`. The settings (`[vehicle.pixhawk]`) stay in
//! `teleop_vehicle::pixhawk_config`, beside the rest of the vehicle's.
//! PX4's NED/FRD frames appear only in [`frames`] and past it.

pub mod actuators;
pub mod backend;
pub mod codec;
pub mod emulator;
pub mod frames;
pub mod gcs;
pub mod offboard;
pub mod peer_lock;
pub mod state_messages;
pub mod transport;

pub use actuators::{ActuatorLimits, NormalizedControls};
pub use backend::{load_signing_key, lockstep_plant, EmulatedPixhawk, PixhawkBackend, PixhawkStats};
pub use codec::{MavSigningKey, SigningKeyError};
pub use emulator::{EmulatorMode, Px4Emulator};
pub use offboard::{OffboardCore, OffboardError, OffboardPhase, Setpoint};
pub use peer_lock::{Admission, PeerLock, PeerLockStats, Refusal};
pub use teleop_vehicle::pixhawk_config::{
    CommandPath, EmulatorConfig, OffboardLossAction, PixhawkConfig, PlantKind,
};
pub use transport::{memory_pair, Endpoint, EndpointError, MavTransport, MemoryTransport};
