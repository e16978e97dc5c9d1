//! The offboard protocol as a sans-I/O state machine: fed decoded MAVLink
//! messages and the time, it says what to send. Sequence (PX4 offboard
//! guide): heartbeat at 1 Hz from the start; on the autopilot's first
//! heartbeat, MAV_CMD_SET_MESSAGE_INTERVAL for the state messages; stream
//! setpoints (above 2 Hz) for `setpoint_warmup_s`; MAV_CMD_DO_SET_MODE to
//! offboard; MAV_CMD_COMPONENT_ARM_DISARM to arm. One COMMAND_LONG is in
//! flight at a time (acks name only the command id), each checked against
//! its COMMAND_ACK: a refusal waits `refusal_retry_delay_s` and asks again,
//! a timeout resends at once, and after `command_attempts` transmissions the
//! core gives up and reports why. TIMESYNC probes estimate the autopilot's
//! clock offset. Traffic from other systems is ignored.

use crate::actuators::NormalizedControls;
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MessageData};
use teleop_protocol::Time;
use teleop_vehicle::pixhawk_config::PixhawkConfig;

/// PX4 main mode OFFBOARD (`PX4_CUSTOM_MAIN_MODE_OFFBOARD`), in bits 16-23 of `custom_mode`.
pub const PX4_MAIN_MODE_OFFBOARD: u32 = 6;
/// PX4 main mode AUTO (sub modes LOITER 3, LAND 6 in bits 24-31).
pub const PX4_MAIN_MODE_AUTO: u32 = 4;
pub const PX4_AUTO_SUB_MODE_LOITER: u32 = 3;
pub const PX4_AUTO_SUB_MODE_LAND: u32 = 6;
/// PX4 main mode MANUAL.
pub const PX4_MAIN_MODE_MANUAL: u32 = 1;
/// No autopilot heartbeat for this long: the autopilot is reported lost.
const AUTOPILOT_TIMEOUT: Time = Time(3_000_000_000);
/// A gap between setpoints longer than this breaks the "above 2 Hz" stream.
const STREAM_MAX_GAP: Time = Time(500_000_000);

/// The main mode of a PX4 `custom_mode`.
pub fn px4_main_mode(custom_mode: u32) -> u32 {
    (custom_mode >> 16) & 0xFF
}

/// One setpoint for the autopilot, already in PX4's units and frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// SET_ACTUATOR_CONTROL_TARGET group 0.
    ActuatorControls(NormalizedControls),
    /// SET_ATTITUDE_TARGET: normalised thrust in [0, 1] and FRD body rates, rad/s.
    AttitudeTarget { thrust: f64, body_rates_frd_rad_s: [f64; 3] },
}

/// Where the entry sequence is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OffboardPhase {
    /// No heartbeat from the autopilot yet (or lost).
    WaitingForAutopilot,
    /// Streaming setpoints before asking for offboard mode.
    Warmup,
    /// DO_SET_MODE offboard sent (or waiting to resend).
    RequestingOffboard,
    /// COMPONENT_ARM_DISARM sent.
    Arming,
    /// Offboard and armed: setpoints act.
    Active,
    /// Gave up; see [`OffboardCore::last_error`].
    Failed,
}

/// Why a step of the sequence went wrong.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum OffboardError {
    #[error("{command} refused by the autopilot: {result}")]
    Refused { command: &'static str, result: String },
    #[error("{command} not acknowledged after {attempts} attempts")]
    Timeout { command: &'static str, attempts: u32 },
    #[error("no heartbeat from the autopilot for 3 s")]
    AutopilotLost,
}

/// Counters of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct OffboardStats {
    pub heartbeats_sent: u64,
    pub setpoints_sent: u64,
    pub commands_sent: u64,
    pub acks_received: u64,
    pub refusals: u64,
    pub timeouts: u64,
    /// Messages from a system other than the target, ignored.
    pub foreign_ignored: u64,
    /// Messages of types the core does not use, ignored.
    pub unhandled: u64,
    pub autopilot_heartbeats: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct PendingCommand {
    command: MavCmd,
    name: &'static str,
    params: [f32; 7],
    /// Whether giving up on it fails the whole sequence (mode, arm) or just skips it (intervals).
    essential: bool,
    attempts: u32,
    /// When the last transmission left (`None`: not yet sent).
    sent_at: Option<Time>,
    /// Do not (re)send before this.
    not_before: Time,
}

/// The offboard state machine of one autopilot link.
#[derive(Debug, Clone)]
pub struct OffboardCore {
    config: PixhawkConfig,
    phase: OffboardPhase,
    sequence: u8,
    heartbeat_period: Time,
    setpoint_period: Time,
    timesync_period: Option<Time>,
    command_timeout: Time,
    refusal_delay: Time,
    warmup: Time,
    next_heartbeat: Time,
    next_timesync: Time,
    autopilot_seen_at: Option<Time>,
    autopilot_armed: bool,
    autopilot_custom_mode: u32,
    streaming_since: Option<Time>,
    last_setpoint_at: Option<Time>,
    queue: Vec<PendingCommand>,
    current: Option<PendingCommand>,
    last_error: Option<OffboardError>,
    clock_offset: Option<(Time, Time)>,
    /// A disarm was asked for during the current motors-off spell.
    disarm_requested: bool,
    stats: OffboardStats,
}

impl OffboardCore {
    /// `config` is assumed validated (see [`PixhawkConfig::validate`]).
    pub fn new(config: &PixhawkConfig) -> OffboardCore {
        let period = |hz: f64| Time::from_secs_f64(1.0 / hz);
        OffboardCore {
            config: config.clone(),
            phase: OffboardPhase::WaitingForAutopilot,
            sequence: 0,
            heartbeat_period: period(config.heartbeat_rate_hz),
            setpoint_period: period(config.setpoint_rate_hz),
            timesync_period: (config.timesync_rate_hz > 0.0).then(|| period(config.timesync_rate_hz)),
            command_timeout: Time::from_secs_f64(config.command_timeout_s),
            refusal_delay: Time::from_secs_f64(config.refusal_retry_delay_s),
            warmup: Time::from_secs_f64(config.setpoint_warmup_s),
            next_heartbeat: Time(i64::MIN),
            next_timesync: Time(i64::MIN),
            autopilot_seen_at: None,
            autopilot_armed: false,
            autopilot_custom_mode: 0,
            streaming_since: None,
            last_setpoint_at: None,
            queue: Vec::new(),
            current: None,
            last_error: None,
            clock_offset: None,
            disarm_requested: false,
            stats: OffboardStats::default(),
        }
    }

    pub fn phase(&self) -> OffboardPhase {
        self.phase
    }

    pub fn last_error(&self) -> Option<&OffboardError> {
        self.last_error.as_ref()
    }

    pub fn stats(&self) -> OffboardStats {
        self.stats
    }

    /// The autopilot's heartbeat says armed.
    pub fn autopilot_armed(&self) -> bool {
        self.autopilot_armed
    }

    /// The autopilot's heartbeat says offboard.
    pub fn autopilot_offboard(&self) -> bool {
        px4_main_mode(self.autopilot_custom_mode) == PX4_MAIN_MODE_OFFBOARD
    }

    /// Autopilot clock minus ours (TIMESYNC, minimum-RTT sample), with that RTT.
    pub fn clock_offset(&self) -> Option<(Time, Time)> {
        self.clock_offset
    }

    /// The header of our next frame (advances the sequence number).
    pub fn next_header(&mut self) -> MavHeader {
        let h = MavHeader {
            system_id: self.config.system_id as u32,
            component_id: self.config.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        h
    }

    /// Takes one decoded message from the link.
    pub fn on_message(&mut self, now: Time, header: &MavHeader, message: &MavMessage) {
        if header.system_id != self.config.target_system_id as u32 {
            self.stats.foreign_ignored += 1;
            return;
        }
        match message {
            MavMessage::HEARTBEAT(hb) => {
                // Other components of the autopilot system (camera, gimbal) also beat.
                if header.component_id != self.config.target_component_id {
                    return;
                }
                self.stats.autopilot_heartbeats += 1;
                self.autopilot_armed = hb.base_mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                self.autopilot_custom_mode = hb.custom_mode;
                if self.autopilot_seen_at.is_none() {
                    self.queue_interval_requests();
                }
                self.autopilot_seen_at = Some(now);
                match self.phase {
                    OffboardPhase::WaitingForAutopilot => self.phase = OffboardPhase::Warmup,
                    // The autopilot left offboard or disarmed on its own (its
                    // failsafe, an RC switch): start the entry sequence again.
                    OffboardPhase::Active if !(self.autopilot_armed && self.autopilot_offboard()) => {
                        self.phase = OffboardPhase::Warmup;
                    }
                    _ => {}
                }
            }
            MavMessage::COMMAND_ACK(ack) => self.on_ack(now, ack),
            MavMessage::TIMESYNC(ts) => {
                // Our probe coming back: tc1 is the autopilot's clock, ts1 our send time.
                if ts.tc1 != 0 && ts.ts1 > 0 && ts.ts1 <= now.0 {
                    // tc1 is the autopilot's, any i64: Time's arithmetic saturates.
                    let rtt = now - Time(ts.ts1);
                    let offset = Time(ts.tc1) - (Time(ts.ts1) + Time(rtt.0 / 2));
                    if self.clock_offset.is_none_or(|(_, best)| rtt <= best) {
                        self.clock_offset = Some((offset, rtt));
                    }
                }
            }
            _ => self.stats.unhandled += 1,
        }
    }

    fn queue_interval_requests(&mut self) {
        let c = &self.config;
        let requests = [
            (ATTITUDE_QUATERNION_DATA::ID, c.attitude_rate_hz),
            (LOCAL_POSITION_NED_DATA::ID, c.position_rate_hz),
            (HIGHRES_IMU_DATA::ID, c.imu_rate_hz),
        ];
        for (id, rate_hz) in requests {
            if rate_hz <= 0.0 {
                continue;
            }
            let interval_us = (1e6 / rate_hz).round() as f32;
            self.queue.push(PendingCommand {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                name: "SET_MESSAGE_INTERVAL",
                params: [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
                essential: false,
                attempts: 0,
                sent_at: None,
                not_before: Time(i64::MIN),
            });
        }
    }

    fn on_ack(&mut self, now: Time, ack: &COMMAND_ACK_DATA) {
        self.stats.acks_received += 1;
        let Some(cur) = self.current.as_mut() else { return };
        if cur.command != ack.command || cur.sent_at.is_none() {
            return;
        }
        match ack.result {
            MavResult::MAV_RESULT_ACCEPTED => {
                let done = self.current.take();
                self.last_error = None;
                if let Some(done) = done {
                    self.advance_after(&done);
                }
            }
            MavResult::MAV_RESULT_IN_PROGRESS => cur.sent_at = Some(now),
            result => {
                self.stats.refusals += 1;
                let name = cur.name;
                self.last_error =
                    Some(OffboardError::Refused { command: name, result: format!("{result:?}") });
                cur.sent_at = None;
                cur.not_before = now + self.refusal_delay;
                if cur.attempts >= self.config.command_attempts {
                    let essential = cur.essential;
                    self.current = None;
                    if essential {
                        self.phase = OffboardPhase::Failed;
                    }
                }
            }
        }
    }

    fn advance_after(&mut self, done: &PendingCommand) {
        if done.name == "DISARM" {
            // Our disarm (motors off) went through; the entry sequence starts
            // over once setpoints resume.
            self.autopilot_armed = false;
            return;
        }
        match (done.command, self.phase) {
            (MavCmd::MAV_CMD_DO_SET_MODE, OffboardPhase::RequestingOffboard) => {
                self.phase = OffboardPhase::Arming;
                self.current = Some(self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, "ARM", [1.0, 0.0]));
            }
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, OffboardPhase::Arming) => {
                self.phase = OffboardPhase::Active
            }
            _ => {}
        }
    }

    fn command(&self, command: MavCmd, name: &'static str, p: [f32; 2]) -> PendingCommand {
        PendingCommand {
            command,
            name,
            params: [p[0], p[1], 0.0, 0.0, 0.0, 0.0, 0.0],
            essential: true,
            attempts: 0,
            sent_at: None,
            not_before: Time(i64::MIN),
        }
    }

    /// Everything due at `now`, appended to `out`: heartbeat, timesync,
    /// the setpoint (`None`: nothing is streamed, e.g. motors off, so the
    /// autopilot's own offboard-loss failsafe acts), and the next command
    /// of the sequence. Bounded: at most four messages per call.
    pub fn poll(&mut self, now: Time, setpoint: Option<Setpoint>, out: &mut Vec<MavMessage>) {
        self.poll_with(now, setpoint, true, out);
    }

    /// As [`Self::poll`] with no setpoint while the vehicle's own failsafe
    /// flies (SPEC: on link loss offboard streaming stops, so the
    /// autopilot's offboard-loss failsafe also acts), but without the
    /// disarm request of motors off: the vehicle is in the air.
    pub fn poll_failsafe(&mut self, now: Time, out: &mut Vec<MavMessage>) {
        self.poll_with(now, None, false, out);
    }

    fn poll_with(
        &mut self,
        now: Time,
        setpoint: Option<Setpoint>,
        disarm_on_stop: bool,
        out: &mut Vec<MavMessage>,
    ) {
        let c = self.config.clone();
        if now >= self.next_heartbeat {
            self.next_heartbeat = now + self.heartbeat_period;
            self.stats.heartbeats_sent += 1;
            out.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }
        if let Some(seen) = self.autopilot_seen_at {
            if now - seen > AUTOPILOT_TIMEOUT && self.phase != OffboardPhase::Failed {
                self.last_error = Some(OffboardError::AutopilotLost);
                self.phase = OffboardPhase::WaitingForAutopilot;
                self.autopilot_seen_at = None;
                self.current = None;
                self.queue.clear();
            }
        }
        if let (Some(period), Some(_)) = (self.timesync_period, self.autopilot_seen_at) {
            if now >= self.next_timesync && now.0 > 0 {
                self.next_timesync = now + period;
                out.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: 0,
                    ts1: now.0,
                    target_system: c.target_system_id,
                    target_component: c.target_component_id,
                }));
            }
        }
        match setpoint {
            Some(sp) if self.last_setpoint_at.is_none_or(|t| now - t >= self.setpoint_period) => {
                let continuing = self.last_setpoint_at.is_some_and(|t| now - t <= STREAM_MAX_GAP);
                if !continuing {
                    self.streaming_since = Some(now);
                }
                self.last_setpoint_at = Some(now);
                self.stats.setpoints_sent += 1;
                out.push(setpoint_message(&c, now, &sp));
            }
            Some(_) => {}
            None => {
                if self.last_setpoint_at.is_some_and(|t| now - t > STREAM_MAX_GAP) {
                    self.streaming_since = None;
                }
                // Motors off: ask the autopilot to disarm, once per motors-off
                // spell. PX4 refuses in the air; then its offboard-loss
                // failsafe takes over, as the setpoints have stopped.
                let engaged = self.autopilot_armed
                    || matches!(self.phase, OffboardPhase::Active | OffboardPhase::Arming);
                if disarm_on_stop && !self.disarm_requested && engaged {
                    self.disarm_requested = true;
                    let mut disarm = self.command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, "DISARM", [0.0, 0.0]);
                    disarm.essential = false;
                    if self.phase != OffboardPhase::Failed {
                        self.phase = OffboardPhase::Warmup;
                    }
                    self.current = Some(disarm);
                }
            }
        }
        if setpoint.is_some() {
            self.disarm_requested = false;
        }
        if self.phase == OffboardPhase::Warmup && self.current.is_none() && self.queue.is_empty() {
            let warm = self.streaming_since.is_some_and(|s| now - s >= self.warmup)
                && self.last_setpoint_at.is_some_and(|t| now - t <= STREAM_MAX_GAP);
            if warm {
                self.phase = OffboardPhase::RequestingOffboard;
                let main = PX4_MAIN_MODE_OFFBOARD as f32;
                let custom = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32;
                self.current =
                    Some(self.command(MavCmd::MAV_CMD_DO_SET_MODE, "DO_SET_MODE offboard", [custom, main]));
            }
        }
        if self.current.is_none() && !self.queue.is_empty() {
            self.current = Some(self.queue.remove(0));
        }
        self.send_command_if_due(now, out);
    }

    fn send_command_if_due(&mut self, now: Time, out: &mut Vec<MavMessage>) {
        let c = &self.config;
        let Some(cur) = self.current.as_mut() else { return };
        if now < cur.not_before {
            return;
        }
        if let Some(sent) = cur.sent_at {
            if now - sent < self.command_timeout {
                return;
            }
            self.stats.timeouts += 1;
            if cur.attempts >= c.command_attempts {
                self.last_error = Some(OffboardError::Timeout { command: cur.name, attempts: cur.attempts });
                let essential = cur.essential;
                self.current = None;
                if essential {
                    self.phase = OffboardPhase::Failed;
                }
                return;
            }
        }
        cur.attempts += 1;
        cur.sent_at = Some(now);
        let [p1, p2, p3, p4, p5, p6, p7] = cur.params;
        out.push(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: p1,
            param2: p2,
            param3: p3,
            param4: p4,
            param5: p5,
            param6: p6,
            param7: p7,
            command: cur.command,
            target_system: c.target_system_id,
            target_component: c.target_component_id,
            // MAVLink: 0 on the first transmission, incremented on each resend.
            confirmation: (cur.attempts - 1).min(255) as u8,
        }));
        self.stats.commands_sent += 1;
    }
}

/// The MAVLink message carrying one setpoint.
pub fn setpoint_message(c: &PixhawkConfig, now: Time, sp: &Setpoint) -> MavMessage {
    match sp {
        Setpoint::ActuatorControls(controls) => {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
                time_usec: (now.0.max(0) / 1000) as u64,
                controls: controls.to_group0(),
                group_mlx: 0,
                target_system: c.target_system_id,
                target_component: c.target_component_id,
            })
        }
        Setpoint::AttitudeTarget { thrust, body_rates_frd_rad_s: [p, q, r] } => {
            MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: (now.0.max(0) / 1_000_000) as u32,
                q: [1.0, 0.0, 0.0, 0.0],
                body_roll_rate: *p as f32,
                body_pitch_rate: *q as f32,
                body_yaw_rate: *r as f32,
                thrust: *thrust as f32,
                target_system: c.target_system_id,
                target_component: c.target_component_id,
                // Rates and thrust only; thrust_body (FRD, up is -z) is the one PX4 v1.14 reads.
                type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                    | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
                thrust_body: [0.0, 0.0, -(*thrust as f32)],
            })
        }
    }
}
