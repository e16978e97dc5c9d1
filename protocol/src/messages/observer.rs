//! To observers, never across the delayed link: the relay's [`LinkStats`],
//! a simulated vehicle's [`Truth`] and the ground's [`GroundRecord`] (both
//! on local keys, to score a spawned run), and the counters they carry.

use super::*;
use crate::time::Time;
use bincode::{Decode, Encode};
use serde::{Deserialize, Serialize};

/// Who measured a [`LinkStats`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Encode, Decode)]
pub enum StatsSource {
    /// netsim, ground-to-vehicle direction.
    NetsimForward,
    /// netsim, vehicle-to-ground direction.
    NetsimBackward,
    /// The vehicle's view of the command stream.
    Vehicle,
    /// The ground's view of the state stream.
    Ground,
}

/// Link statistics, cumulative since start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct LinkStats {
    pub source: StatsSource,
    pub packets_in: u64,
    pub packets_out: u64,
    pub lost: u64,
    pub duplicated: u64,
    pub reordered: u64,
    pub queue_drops: u64,
    /// Arrived after their apply time (vehicle) or out of order (ground).
    pub late: u64,
    /// Refused by authentication or decoding.
    pub rejected: u64,
    pub delay_p50: Time,
    pub delay_p90: Time,
    pub delay_p99: Time,
    pub delay_max: Time,
}

/// A vehicle's cumulative counters: of the command stream, the failsafe and
/// the actuation (`VehicleCore::stats`), plus the packets its link
/// authentication refused (`rejected`, the live node's). One type for the
/// vehicle core, the spawned runtime's `Truth` and the run's metrics.
///
/// Accounting invariant: every received command ends in exactly one of
/// `cmd_applied`, `cmd_superseded`, `cmd_late_dropped`, `cmd_duplicate`,
/// `cmd_stale`, `cmd_invalid`, `cmd_disarmed`, `cmd_not_in_control`, or is
/// still in the buffer (waiting for its
/// apply time, or the one due command held during failsafe):
/// `cmd_received == cmd_settled() + VehicleCore::commands_in_buffer()`.
/// `cmd_late` and `cmd_reordered` are informative overlays, `cmd_missing`
/// counts sequence numbers, not packets.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, Encode, Decode)]
pub struct VehicleCounters {
    /// Every command handed to `VehicleCore::on_command`.
    pub cmd_received: u64,
    /// Commands that acted on the plant (became the acting command).
    pub cmd_applied: u64,
    /// Applied commands that had arrived after their apply time (they acted
    /// from the next step): a part of `cmd_applied`.
    pub cmd_late: u64,
    /// Dropped: arrived after its apply time while a command with a later
    /// apply time was already acting or due.
    pub cmd_late_dropped: u64,
    /// Dropped: same sequence as a command already received in this stream.
    pub cmd_duplicate: u64,
    /// First arrivals below the highest sequence already received: kept
    /// (they wait for their apply time like any other), counted to show the
    /// link reorders.
    pub cmd_reordered: u64,
    /// Dropped: sequence more than the 1024-value window below the highest
    /// received, too old to tell from a duplicate.
    pub cmd_stale: u64,
    /// Refused: non-finite values, an apply time beyond `failsafe.max_apply_lead_s`,
    /// or a sequence more than `teleop_protocol::SEQ_MAX_STEP` above the highest.
    pub cmd_invalid: u64,
    /// Sequence numbers never received in the stream (gaps; a reordered
    /// arrival that fills one takes it back; stale arrivals do not).
    pub cmd_missing: u64,
    /// Passed the sequence window but never acted: another came due in the
    /// same step with a later apply time, or it came due ordered before the
    /// acting one, or it was replaced while held during failsafe, cleared by
    /// a disarm or a new stream, numbered before a disarm, or dropped from a
    /// full jitter buffer.
    pub cmd_superseded: u64,
    /// Received (and counted in `cmd_received`) from a later command's
    /// repeats of the earlier ones ([`Command::earlier`]), their own packet
    /// lost or not yet arrived.
    pub cmd_recovered: u64,
    /// Refused: a Fly command while the motors are off (no Arm yet, or
    /// after a disarm or a touchdown).
    pub cmd_disarmed: u64,
    /// Refused: from a ground that does not hold the control lease.
    pub cmd_not_in_control: u64,
    /// Fly commands clamped to the envelope's thrust or torque limit (they
    /// still act, clamped): an overlay, not a fate.
    pub cmd_clamped: u64,
    /// Arm commands that armed the motors.
    pub arms: u64,
    /// Control leases taken over by another ground's Takeover.
    pub lease_takeovers: u64,
    /// Failsafe landings started by leaving the geofence or tilting past
    /// the envelope's limit.
    pub envelope_exits: u64,
    /// Entries into failsafe.
    pub failsafe_events: u64,
    /// Failsafe landings that disarmed the motors.
    pub touchdowns: u64,
    /// State samples taken.
    pub state_samples: u64,
    /// Plant time during which the actuation could not meet the request, s.
    pub saturation_time_s: f64,
    /// Largest `|requested - allocated|` collective thrust over the run, N.
    pub saturation_max_thrust_shortfall_n: f64,
    /// Largest `|requested - allocated|` body torque (Euclidean norm) over the run, N m.
    pub saturation_max_torque_shortfall_nm: f64,
    /// Packets refused on receipt (unsigned, bad tag, replayed, malformed,
    /// wrong direction); set by the live node, 0 in the core.
    pub rejected: u64,
}

impl VehicleCounters {
    /// Received commands whose fate is settled (all but those still in the
    /// jitter buffer): see the accounting invariant above.
    pub fn cmd_settled(&self) -> u64 {
        self.cmd_applied
            + self.cmd_superseded
            + self.cmd_late_dropped
            + self.cmd_duplicate
            + self.cmd_stale
            + self.cmd_invalid
            + self.cmd_disarmed
            + self.cmd_not_in_control
    }
}

/// A simulated vehicle's ground truth, vehicle to an observer scoring the
/// run from another process (`teleop run --spawn`). Simulation only, and
/// never crosses the link (its key is [`crate::keys::Topic::Truth`], local).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct Truth {
    /// True time of the sample as UNIX wall-clock time: nanoseconds since
    /// 1970-01-01 00:00 UTC (processes share no other clock).
    pub sample_time_unix: Time,
    /// True position of the geometric centre, world frame.
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    /// True `world_from_body` as a unit quaternion `[w, x, y, z]`.
    pub world_from_body_wxyz: [f64; 4],
    pub omega_body_rad_s: [f64; 3],
    /// The wrench acting on the plant (after mixing and saturation).
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: VehicleMode,
    pub counters: VehicleCounters,
}

/// The ground station's per-vehicle counters, cumulative since attach: the
/// station core's own (`StationCore::vehicle_stats`) and, in a ground
/// record, the packets its link authentication refused. One type for the
/// core, the wire and the run's metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, Encode, Decode)]
pub struct GroundCounters {
    pub states_received: u64,
    /// Arrived reordered and not used: its delays are measured, but the
    /// predictor already had a state sampled after it. Without the ground's
    /// measurement hold that is every state older than the newest received;
    /// with it, only those that came after their hold.
    pub states_reordered: u64,
    /// A sequence already received.
    pub states_duplicate: u64,
    /// Non-finite contents, a sequence more than
    /// [`crate::SEQ_MAX_STEP`] above the newest, or a sample time
    /// over a minute after its receipt (`sample_lead_max`).
    pub states_rejected: u64,
    pub commands_sent: u64,
    pub pings_sent: u64,
    pub pongs_received: u64,
    /// Impossible stamps, a round trip too long, not newer than the last
    /// used, or answering a ping never sent (a sequence above the last ping's).
    pub pongs_rejected: u64,
    /// Control periods with nothing sent (no measurement or clock estimate yet).
    pub ticks_without_command: u64,
    /// Controller outputs replaced by the hover wrench (non-finite).
    pub controller_fallbacks: u64,
    pub setpoints_applied: u64,
    /// Packets the ground's link authentication refused (all vehicles
    /// together; the live node's, 0 in the core).
    pub rejected: u64,
    /// Times the chapter-5 certificate capped the playout delay below what
    /// the measured delays ask for (entries into the capped state).
    pub playout_cap_events: u64,
    /// Setpoints refused: outside the vehicle's geofence, or not finite.
    pub setpoints_refused: u64,
    /// Arm, takeover and disarm requests sent (each repeated until done).
    pub requests_sent: u64,
    /// State packets naming another ground as holding the control lease.
    pub states_not_in_control: u64,
    /// Forward delays measured (commands whose arrival a state reported).
    pub forward_delay_samples: u64,
}

/// Percentiles of one direction's one-way delays as a ground measured them
/// (its histogram: values within 1 %); `samples` 0: none measured.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, Encode, Decode)]
pub struct DelaySummary {
    pub samples: u64,
    pub p50: Time,
    pub p90: Time,
    pub p99: Time,
    pub p99_5: Time,
    pub max: Time,
}

/// One control tick of the ground station for one vehicle (its `TickRecord`),
/// ground to an observer: sent with every command, so every prediction can be
/// scored. Never crosses the link ([`crate::keys::Topic::Record`], local).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Encode, Decode)]
pub struct GroundRecord {
    /// When the ground clock read zero, as UNIX wall-clock time
    /// (nanoseconds since 1970-01-01 00:00 UTC): the observer maps the
    /// ground-clock times below to wall-clock time with it.
    pub ground_start_unix: Time,
    /// When the tick ran, ground clock.
    pub now_ground: Time,
    /// When the command acts, ground clock (the instant of the prediction).
    pub apply_at_ground: Time,
    pub apply_at_vehicle: Time,
    /// The predicted state at the apply time, world frame.
    pub predicted_position_m: [f64; 3],
    pub predicted_velocity_m_s: [f64; 3],
    pub predicted_world_from_body_wxyz: [f64; 4],
    pub predicted_omega_body_rad_s: [f64; 3],
    /// The reference at the apply time.
    pub reference_position_m: [f64; 3],
    pub reference_yaw_rad: f64,
    /// The commanded wrench.
    pub thrust_n: f64,
    pub torque_body_nm: [f64; 3],
    /// The newest measurement, as received.
    pub measurement: State,
    /// Its sample time converted to the ground clock.
    pub measurement_sample_time_ground: Time,
    pub command_seq: u64,
    /// The playout delay is held at the chapter-5 certified bound.
    pub playout_capped: bool,
    pub counters: GroundCounters,
    /// Measured one-way delays so far (refreshed at most every 100 ms).
    pub forward_delay: DelaySummary,
    pub backward_delay: DelaySummary,
}

/// Everything published for observers only (statistics, truth, records).
// Plain data like `Message`, moved once per packet: boxing the large
// variant would allocate for every command.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ToObserver {
    LinkStats(LinkStats),
    Truth(Truth),
    GroundRecord(GroundRecord),
}
