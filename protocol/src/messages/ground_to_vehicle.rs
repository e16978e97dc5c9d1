//! Ground to vehicle (forward link): thrust/torque [`Command`]s with the
//! earlier commands they repeat, and the clock-offset [`Ping`].

use super::*;
use crate::time::Time;
use bincode::{Decode, Encode};
use serde::{Deserialize, Serialize};

/// What the vehicle is told to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
pub enum CommandMode {
    /// Apply thrust and torque (from its apply time, armed vehicles only).
    Fly,
    /// Stop the motors now.
    Disarm,
    /// Arm now (motors to idle), when disarmed; claims the control lease if
    /// no ground holds it. Thrust and torque are ignored.
    Arm,
    /// Take the control lease from whichever ground holds it, now (an
    /// operator's explicit hand-over). Thrust and torque are ignored.
    Takeover,
}

/// A thrust/torque command (SPEC sections 3 and 8).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode)]
pub struct Command {
    /// Strictly increasing per vehicle, in issue order. The vehicle orders
    /// commands by apply time, whatever order they arrive in; a repeated
    /// sequence is a duplicate and dropped.
    pub seq: u64,
    /// When the ground issued it, ground clock.
    pub issue_time_ground: Time,
    /// The issuing ground, for the control lease.
    pub ground_id: GroundId,
    /// When it must act on the plant, vehicle clock.
    pub apply_at_vehicle: Time,
    /// Collective thrust along `+b3`.
    pub thrust_n: f64,
    /// Body torque about the geometric centre.
    pub torque_body_nm: [f64; 3],
    pub mode: CommandMode,
    /// Forward error correction: the Fly commands issued just before this
    /// one (newest first; sequence 0: none). A burst of up to
    /// [`EARLIER_COMMANDS`] lost packets then costs nothing when a later
    /// packet arrives before their apply times, as it does whenever the
    /// playout delay covers the jitter (under jitter a packet issued several
    /// periods later often arrives first, so a long list helps even past
    /// the next packet).
    pub earlier: [EarlierCommand; EARLIER_COMMANDS],
}

/// How many earlier commands each command repeats: 12 (576 bytes).
///
/// Gilbert-Elliott bursts with r = 0.3 last 1 / r = 3.3 packets on average
/// and longer than k with probability 0.7^k: longer than 4 in 24 % of
/// bursts, longer than 12 in 1.4 %. With 4 repeats, a lost burst of 7
/// commands that held a torque pulse flew the waypoint flight at 1.0 s each
/// way with 50 ms jitter 2.3 m off its reference (seed 12), and one with
/// 30 ms jitter diverged (seed 8); with 12 both hold within 0.04 m.
pub const EARLIER_COMMANDS: usize = 12;

/// An earlier command, repeated in a later one ([`Command::earlier`]).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Encode)]
pub struct EarlierCommand {
    /// Its sequence; 0: no command in this slot.
    pub seq: u64,
    pub apply_at_vehicle: Time,
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
}

/// Clock-offset probe, ground to vehicle (NTP-style, SPEC section 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Encode, Decode)]
pub struct Ping {
    pub seq: u64,
    /// When the ground sent it, ground clock.
    pub sent_ground: Time,
}

/// Everything a ground may send a vehicle: what the vehicle's core handles
/// (`VehicleCore::on_message`).
// Plain data like `Message`, moved once per packet: boxing the large
// variant would allocate for every command.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GroundToVehicle {
    Command(Command),
    Ping(Ping),
}

/// The derive's bytes, decoded in place: bincode's array decoding collects
/// the twelve repeats through a fallible iterator, which made a command's
/// decode 1.4 times slower than serde's (the codec bench). Fields in
/// declaration order, as `Encode` writes them.
impl<Context> Decode<Context> for Command {
    fn decode<D: bincode::de::Decoder<Context = Context>>(
        decoder: &mut D,
    ) -> Result<Self, bincode::error::DecodeError> {
        let seq = u64::decode(decoder)?;
        let issue_time_ground = Time::decode(decoder)?;
        let ground_id = GroundId::decode(decoder)?;
        let apply_at_vehicle = Time::decode(decoder)?;
        let thrust_n = f64::decode(decoder)?;
        let torque_body_nm = decode_f64s(decoder)?;
        let mode = CommandMode::decode(decoder)?;
        let mut earlier = [EarlierCommand::default(); EARLIER_COMMANDS];
        for slot in &mut earlier {
            *slot = EarlierCommand::decode(decoder)?;
        }
        Ok(Command {
            seq,
            issue_time_ground,
            ground_id,
            apply_at_vehicle,
            thrust_n,
            torque_body_nm,
            mode,
            earlier,
        })
    }
}
bincode::impl_borrow_decode!(Command);

/// As the derive would, with the torque decoded in place (see [`Command`]'s).
impl<Context> Decode<Context> for EarlierCommand {
    fn decode<D: bincode::de::Decoder<Context = Context>>(
        decoder: &mut D,
    ) -> Result<Self, bincode::error::DecodeError> {
        Ok(EarlierCommand {
            seq: u64::decode(decoder)?,
            apply_at_vehicle: Time::decode(decoder)?,
            thrust_n: f64::decode(decoder)?,
            torque_body_nm: decode_f64s(decoder)?,
        })
    }
}
bincode::impl_borrow_decode!(EarlierCommand);

/// `N` floats, as bincode writes an `[f64; N]` (inline, no length), read
/// into place rather than collected through a fallible iterator.
fn decode_f64s<const N: usize, D: bincode::de::Decoder>(
    decoder: &mut D,
) -> Result<[f64; N], bincode::error::DecodeError> {
    let mut values = [0.0; N];
    for value in &mut values {
        *value = f64::decode(decoder)?;
    }
    Ok(values)
}
