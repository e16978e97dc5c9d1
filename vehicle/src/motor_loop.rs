//! The motor-level loop (sans-I/O, SPEC sections 2-4): validation of timed
//! commands and their streams around the [`JitterBuffer`], mode logic with
//! the lost-link failsafe, fixed-step plant driving and state sampling with
//! applied-command feedback. Time is always an argument, on the vehicle clock.
//!
//! Safety (issue 13): the vehicle starts [`VehicleMode::Disarmed`] (motors
//! off) unless its configuration arms it at start (a simulated vehicle
//! placed in the air), and arms only on an Arm command from the ground
//! holding the control lease. One ground holds the lease at a time: its
//! commands renew it, others' are refused (counted) until it lapses
//! (`failsafe.lease_s` after the holder's last command) or an explicit
//! Takeover. Armed with no command arriving (`failsafe.idle_timeout_s` at
//! first, `failsafe.timeout_s` once commands came) the failsafe lands the
//! vehicle, and a touchdown disarms it for good: only a new Arm flies it
//! again. Commands beyond the envelope are clamped (counted); leaving the
//! geofence or tilting past the limit starts a failsafe landing no ground
//! can cancel.

use crate::backend::{PlantBackend, PlantInput};
use crate::config::{FailsafeConfig, VehicleConfig};
use crate::error::ConfigError;
use crate::frames::{euler_zyx_from_world_from_body, rotation_about, vee, GRAVITY_M_S2};
use crate::jitter_buffer::{BufferedCommand, JitterBuffer, Pending, Verdict};
use crate::plant::sim::SimulatedPlant;
use crate::state::{RigidBodyState, Wrench};
use nalgebra::Vector3;
use teleop_model::IdleHold;
use teleop_protocol::{
    Capabilities, Command, CommandMode, Geofence, GroundId, GroundToVehicle, Ping, Pong, State, Time,
    VehicleCounters, VehicleId, VehicleInfo, VehicleMode,
};

/// Why the motors are off.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DisarmCause {
    Commanded,
    Touchdown,
}

/// One vehicle's motor loop around a [`PlantBackend`].
pub struct VehicleCore {
    id: VehicleId,
    backend: Box<dyn PlantBackend>,
    failsafe: FailsafeConfig,
    state_rate_hz: f64,
    step: Time,
    state_period: Time,
    timeout: Time,
    holdoff: Time,
    max_gap: Time,
    max_lead: Time,
    idle_timeout: Time,
    lease_time: Time,
    /// Thrust limit, N (the envelope's ratio times the nominal weight).
    max_thrust_n: f64,
    max_torque_body_nm: Option<[f64; 3]>,
    /// Cosine of the envelope's tilt limit (`None`: no limit).
    min_tilt_cos: Option<f64>,
    geofence: Geofence,
    /// Nominal mass and inertia diagonal, for the hover wrench and the failsafe.
    mass_kg: f64,
    inertia_diag_kg_m2: Vector3<f64>,
    /// Time the plant has reached (vehicle clock); `None` before the first tick.
    plant_time: Option<Time>,
    next_sample: Time,
    state_seq: u64,
    mode: VehicleMode,
    disarm_cause: Option<DisarmCause>,
    /// Idle holds the hover wrench (armed at start in the air) rather than
    /// zero thrust (armed by the ground, on the ground).
    idle_hover: bool,
    /// The wrench of an idle hover (`teleop_model::idle`).
    idle_hold: IdleHold,
    /// When the vehicle was last armed (for the idle timeout).
    armed_since: Option<Time>,
    /// The ground holding the control lease and its last command's arrival.
    lease: Option<(GroundId, Time)>,
    /// The failsafe was started by the envelope: no hand-back, it lands.
    envelope_landing: bool,
    buffer: JitterBuffer,
    /// The command the plant follows (Remote) or the disarm command (Disarmed).
    acting: Option<BufferedCommand>,
    /// Grid time from which `acting` acts (applied-command feedback).
    acting_since: Time,
    /// Sequence and arrival time of the arrival reported in state packets
    /// (feedback for the ground's forward-delay estimate).
    last_arrived: Option<(u64, Time)>,
    /// The slowest first arrival since the last sample: sequence, arrival
    /// time and arrival minus issue time (mixed clocks, for ordering only).
    slowest_since_sample: Option<(u64, Time, Time)>,
    last_valid_arrival: Option<Time>,
    streak_start: Option<Time>,
    heading_hold_rad: f64,
    last_sensed: RigidBodyState,
    input: PlantInput,
    stats: VehicleCounters,
}

impl VehicleCore {
    /// A vehicle on the simulated plant of `config`, seeded for its
    /// disturbances and sensor noise.
    pub fn new_simulated(
        id: VehicleId,
        config: &VehicleConfig,
        seed: u64,
    ) -> Result<VehicleCore, ConfigError> {
        let plant = SimulatedPlant::new(config, seed)?;
        VehicleCore::new(id, config, Box::new(plant))
    }

    /// A vehicle on any backend; `config` supplies the loop settings (step,
    /// state rate, failsafe) and the nominal parameters.
    pub fn new(
        id: VehicleId,
        config: &VehicleConfig,
        backend: Box<dyn PlantBackend>,
    ) -> Result<VehicleCore, ConfigError> {
        config.validate()?;
        let nominal = backend.info().nominal;
        let f = config.failsafe.clone();
        let last_sensed = backend.truth().unwrap_or_default();
        Ok(VehicleCore {
            id,
            state_rate_hz: config.state_rate_hz,
            step: Time(config.step_ns()),
            state_period: Time(config.state_period_ns()),
            timeout: Time::from_secs_f64(f.timeout_s),
            holdoff: Time::from_secs_f64(f.handback_holdoff_s),
            max_gap: Time::from_secs_f64(f.handback_max_gap_s),
            max_lead: Time::from_secs_f64(f.max_apply_lead_s),
            idle_timeout: Time::from_secs_f64(f.idle_timeout_s),
            lease_time: Time::from_secs_f64(f.lease_s),
            max_thrust_n: config.envelope.max_thrust_to_weight * nominal.mass_kg * GRAVITY_M_S2,
            max_torque_body_nm: config.envelope.max_torque_body_nm,
            min_tilt_cos: config.envelope.max_tilt_rad.map(f64::cos),
            geofence: config.envelope.geofence,
            failsafe: f,
            mass_kg: nominal.mass_kg,
            inertia_diag_kg_m2: Vector3::from(nominal.inertia_diag_kg_m2),
            backend,
            plant_time: None,
            next_sample: Time::ZERO,
            state_seq: 0,
            mode: if config.armed_at_start { VehicleMode::Idle } else { VehicleMode::Disarmed },
            disarm_cause: None,
            idle_hover: config.armed_at_start,
            idle_hold: config.idle_hold,
            armed_since: None,
            lease: None,
            envelope_landing: false,
            buffer: JitterBuffer::new(),
            acting: None,
            acting_since: Time::ZERO,
            last_arrived: None,
            slowest_since_sample: None,
            last_valid_arrival: None,
            streak_start: None,
            heading_hold_rad: 0.0,
            last_sensed,
            input: PlantInput::MotorsOff,
            stats: VehicleCounters::default(),
        })
    }

    pub fn info(&self) -> VehicleInfo {
        let b = self.backend.info();
        VehicleInfo {
            id: self.id,
            nominal: b.nominal,
            capabilities: match self.idle_hold {
                IdleHold::HoldLevel => Capabilities(b.capabilities.0 | Capabilities::IDLE_HOLDS_LEVEL),
                IdleHold::HoverWrench => b.capabilities,
            },
            state_rate_hz: self.state_rate_hz,
            plant_step: self.step,
            geofence: self.geofence,
        }
    }

    /// Everything the ground sends, handled in one place (both runtimes call
    /// this): a command goes to [`VehicleCore::on_command`], a ping is
    /// answered with the pong to send back.
    pub fn on_message(&mut self, now_vehicle: Time, message: &GroundToVehicle) -> Option<Pong> {
        match message {
            GroundToVehicle::Command(cmd) => {
                self.on_command(now_vehicle, cmd);
                None
            }
            GroundToVehicle::Ping(ping) => Some(self.on_ping(now_vehicle, ping)),
        }
    }

    /// Takes a command off the link. Non-finite or far-future commands are
    /// refused; the jitter buffer drops repeats and late ones behind a later
    /// command and keeps every other one until its apply time, whatever
    /// order they arrive in; `Disarm` acts at once.
    pub fn on_command(&mut self, now_vehicle: Time, cmd: &Command) {
        let single = BufferedCommand::from(cmd);
        if !self.admit(now_vehicle, &single) {
            return;
        }
        self.take_command(now_vehicle, &single);
        // Forward error correction: the earlier commands it repeats, for
        // those lost on the way (a Fly command only; a disarm repeats none).
        if cmd.mode != CommandMode::Fly || !self.command_is_valid(now_vehicle, &single) {
            return;
        }
        for earlier in cmd.earlier.iter().filter(|e| e.seq != 0 && e.seq < cmd.seq) {
            if !self.buffer.is_new(earlier.seq) {
                continue;
            }
            let recovered = BufferedCommand {
                seq: earlier.seq,
                issue_time_ground: cmd.issue_time_ground,
                ground_id: cmd.ground_id,
                apply_at_vehicle: earlier.apply_at_vehicle,
                thrust_n: earlier.thrust_n,
                torque_body_nm: earlier.torque_body_nm,
                mode: CommandMode::Fly,
            };
            self.stats.cmd_recovered += 1;
            self.take_command(now_vehicle, &recovered);
        }
    }

    /// Finite, from a named ground, and not stamped to act too far ahead.
    fn command_is_valid(&self, now_vehicle: Time, cmd: &BufferedCommand) -> bool {
        let finite = cmd.thrust_n.is_finite() && cmd.torque_body_nm.iter().all(|v| v.is_finite());
        finite && cmd.ground_id != 0 && cmd.apply_at_vehicle.saturating_sub(now_vehicle) <= self.max_lead
    }

    /// The control lease: the holder's commands renew it; while it holds,
    /// another ground's are refused (counted, `false`) unless a Takeover.
    /// A new holder's commands are a new stream (its own numbering).
    /// Invalid commands pass through to be counted as such.
    fn admit(&mut self, now_vehicle: Time, cmd: &BufferedCommand) -> bool {
        if !self.command_is_valid(now_vehicle, cmd) {
            return true;
        }
        let changes_hands = match self.lease_holder(now_vehicle) {
            Some(ground) if ground == cmd.ground_id => false,
            Some(ground) if cmd.mode == CommandMode::Takeover => {
                self.stats.lease_takeovers += 1;
                tracing::warn!(vehicle = self.id, from = ground, to = cmd.ground_id, "control taken over");
                true
            }
            Some(_) => {
                self.stats.cmd_received += 1;
                self.stats.cmd_not_in_control += 1;
                return false;
            }
            // Free: the first ground to command takes it.
            None => self.lease.is_some_and(|(ground, _)| ground != cmd.ground_id),
        };
        if changes_hands {
            self.update_mode(now_vehicle);
            self.buffer.restart();
        }
        self.lease = Some((cmd.ground_id, now_vehicle));
        true
    }

    /// The ground holding the control lease at `now_vehicle`, if any.
    pub fn lease_holder(&self, now_vehicle: Time) -> Option<GroundId> {
        self.lease
            .filter(|(_, renewed)| now_vehicle.saturating_sub(*renewed) <= self.lease_time)
            .map(|(ground, _)| ground)
    }

    /// A Fly command clamped to the envelope's thrust and torque limits.
    fn clamped(&self, cmd: &BufferedCommand) -> BufferedCommand {
        let mut c = *cmd;
        if c.mode != CommandMode::Fly {
            return c;
        }
        c.thrust_n = c.thrust_n.min(self.max_thrust_n);
        if let Some(limit) = self.max_torque_body_nm {
            for (tau, max) in c.torque_body_nm.iter_mut().zip(limit) {
                *tau = tau.clamp(-max, max);
            }
        }
        c
    }

    /// One command, off the link or recovered from a later one's repeats.
    fn take_command(&mut self, now_vehicle: Time, cmd: &BufferedCommand) {
        self.stats.cmd_received += 1;
        if !self.command_is_valid(now_vehicle, cmd) {
            self.stats.cmd_invalid += 1;
            return;
        }
        if cmd.mode == CommandMode::Fly && self.mode == VehicleMode::Disarmed {
            self.stats.cmd_disarmed += 1;
            return;
        }
        let clamped = self.clamped(cmd);
        let was_clamped = clamped.thrust_n != cmd.thrust_n || clamped.torque_body_nm != cmd.torque_body_nm;
        let cmd = &clamped;
        if self.last_valid_arrival.is_some_and(|a| now_vehicle - a > self.timeout) {
            self.start_new_stream(now_vehicle);
        }
        let verdict = self.buffer.insert(now_vehicle, cmd);
        if !verdict.first_arrival() {
            return;
        }
        // Once per command (not per duplicate copy).
        self.stats.cmd_clamped += u64::from(was_clamped);
        // Any first arrival shows the link alive, even one dropped as late.
        match self.last_valid_arrival {
            Some(prev) if now_vehicle - prev <= self.max_gap => {}
            _ => self.streak_start = Some(now_vehicle),
        }
        self.last_valid_arrival = Some(now_vehicle);
        let lateness = now_vehicle.saturating_sub(cmd.issue_time_ground);
        if self.slowest_since_sample.is_none_or(|(_, _, l)| lateness > l) {
            self.slowest_since_sample = Some((cmd.seq, now_vehicle, lateness));
        }
        if verdict == Verdict::Disarm {
            self.acting = Some(*cmd);
            // The motors stop from the step not yet taken.
            self.acting_since = self.plant_time.unwrap_or(now_vehicle);
            self.stats.cmd_applied += 1;
            self.mode = VehicleMode::Disarmed;
            self.disarm_cause = Some(DisarmCause::Commanded);
            self.input = PlantInput::MotorsOff;
            self.envelope_landing = false;
        }
        if verdict == Verdict::Immediate {
            self.stats.cmd_applied += 1;
            if cmd.mode == CommandMode::Arm && self.mode == VehicleMode::Disarmed {
                self.arm(now_vehicle);
            }
        }
    }

    /// Motors to idle (zero thrust) from disarmed, waiting for commands.
    fn arm(&mut self, now_vehicle: Time) {
        self.buffer.clear();
        self.acting = None;
        self.mode = VehicleMode::Idle;
        self.disarm_cause = None;
        self.idle_hover = false;
        self.armed_since = Some(now_vehicle);
        self.stats.arms += 1;
        tracing::info!(vehicle = self.id, "armed");
    }

    /// Commands resuming after a silence longer than the failsafe timeout
    /// are a new stream: a restarted ground numbers its commands from 1
    /// again, and reordering moves packets by milliseconds, not by a
    /// timeout. The old stream's numbering and leftovers are forgotten (the
    /// mode is brought up to date first, so the failsafe is already on and
    /// the hand-back hold-off applies to the new stream as to any other).
    fn start_new_stream(&mut self, now_vehicle: Time) {
        self.update_mode(now_vehicle);
        self.buffer.restart();
        if self.mode != VehicleMode::Remote {
            self.acting = None;
        }
    }

    /// Answers a clock probe (SPEC section 3): receive and send stamps are
    /// both `now_vehicle`, the core having no processing delay.
    pub fn on_ping(&mut self, now_vehicle: Time, ping: &Ping) -> Pong {
        Pong {
            seq: ping.seq,
            sent_ground: ping.sent_ground,
            received_vehicle: now_vehicle,
            sent_vehicle: now_vehicle,
        }
    }

    /// Advances the motor loop and plant in fixed steps up to `now_vehicle`
    /// and returns the state samples taken (usually 0 or 1). The first call
    /// fixes the step grid and takes the initial sample. At each grid time
    /// the due commands and the mode are updated, a sample is taken if due,
    /// and, once `now_vehicle` covers the whole step, the plant steps with the
    /// resulting input held over it. A command handed in at `now` therefore
    /// acts from the step that starts at the latest grid time `<= now`.
    pub fn tick(&mut self, now_vehicle: Time) -> Vec<State> {
        let mut samples = Vec::new();
        let mut t = match self.plant_time {
            // Time never runs backwards for the plant: an early tick is a no-op.
            Some(t) if now_vehicle < t => return samples,
            Some(t) => t,
            None => {
                self.plant_time = Some(now_vehicle);
                self.next_sample = now_vehicle;
                if self.mode == VehicleMode::Idle {
                    self.armed_since = Some(now_vehicle);
                }
                now_vehicle
            }
        };
        loop {
            // At every grid time reached, and again at the start of each tick
            // (commands may have arrived since), so the mode at `now` is current.
            self.update_commands_and_mode(t);
            if t >= self.next_sample {
                samples.push(self.take_sample(t));
                while self.next_sample <= t {
                    self.next_sample += self.state_period;
                }
            }
            if t + self.step > now_vehicle {
                break;
            }
            self.compute_input();
            let dt_s = self.step.as_secs_f64();
            let report = self.backend.step(dt_s, &self.input);
            if report.saturated {
                let s = &mut self.stats;
                s.saturation_time_s += dt_s;
                s.saturation_max_thrust_shortfall_n =
                    s.saturation_max_thrust_shortfall_n.max(report.thrust_shortfall_n);
                s.saturation_max_torque_shortfall_nm =
                    s.saturation_max_torque_shortfall_nm.max(report.torque_shortfall_nm);
            }
            t += self.step;
            self.plant_time = Some(t);
        }
        samples
    }

    pub fn mode(&self) -> VehicleMode {
        self.mode
    }

    pub fn stats(&self) -> VehicleCounters {
        let b = self.buffer.counters();
        VehicleCounters {
            cmd_late_dropped: b.late_dropped,
            cmd_duplicate: b.duplicate,
            cmd_reordered: b.reordered,
            cmd_stale: b.stale,
            cmd_missing: b.missing,
            cmd_superseded: b.superseded,
            // Sequences too far ahead are refused as invalid, like bad values.
            cmd_invalid: self.stats.cmd_invalid + b.too_far_ahead,
            ..self.stats
        }
    }

    /// The true plant state (simulated backends only).
    pub fn truth(&self) -> Option<RigidBodyState> {
        self.backend.truth()
    }

    pub fn motor_speeds_rad_s(&self) -> [f64; 4] {
        self.backend.motor_speeds_rad_s()
    }

    /// What acts on the plant now (after mixing, saturation and motor lag).
    pub fn applied_wrench(&self) -> Wrench {
        self.backend.applied_wrench()
    }

    /// The time the plant has reached, vehicle clock (`None` before the first tick).
    pub fn plant_time(&self) -> Option<Time> {
        self.plant_time
    }

    /// Sequence of the command the plant follows (0: none).
    pub fn acting_cmd_seq(&self) -> u64 {
        match self.mode {
            VehicleMode::Remote => self.acting.map_or(0, |c| c.seq),
            // The disarm command itself acts; after a failsafe touchdown nothing does.
            VehicleMode::Disarmed if self.disarm_cause == Some(DisarmCause::Commanded) => {
                self.acting.map_or(0, |c| c.seq)
            }
            VehicleMode::Idle | VehicleMode::Failsafe | VehicleMode::Disarmed => 0,
        }
    }

    /// Since when the acting command acts, vehicle clock: the grid time of
    /// the first step it drove (zero when none acts).
    pub fn acting_since_vehicle(&self) -> Time {
        if self.acting_cmd_seq() == 0 {
            Time::ZERO
        } else {
            self.acting_since
        }
    }

    /// Sequence and arrival time (vehicle clock) of the arrival the next
    /// state packet reports: the slowest command to arrive since the last
    /// sample (not a duplicate, stale or invalid), else the one reported last.
    pub fn last_arrived_cmd(&self) -> Option<(u64, Time)> {
        self.slowest_since_sample.map(|(seq, at, _)| (seq, at)).or(self.last_arrived)
    }

    /// Commands waiting in the jitter buffer for their apply time.
    pub fn pending_commands(&self) -> usize {
        self.buffer.pending_len()
    }

    /// Sequence of the due command held for the hand-back (failsafe, or
    /// disarmed after a touchdown).
    pub fn held_command_seq(&self) -> Option<u64> {
        self.buffer.held().map(|p| p.cmd.seq)
    }

    /// Received commands not settled yet: waiting plus the held one.
    pub fn commands_in_buffer(&self) -> u64 {
        self.buffer.pending_len() as u64 + u64::from(self.buffer.held().is_some())
    }

    /// The jitter buffer itself (read only).
    pub fn jitter_buffer(&self) -> &JitterBuffer {
        &self.buffer
    }

    fn update_commands_and_mode(&mut self, t: Time) {
        // Everything due by t leaves the buffer; the latest is held and
        // acts at once unless the failsafe (or a touchdown) waits for the
        // hand-back in `update_mode`.
        self.buffer.pop_due(t);
        if matches!(self.mode, VehicleMode::Idle | VehicleMode::Remote) {
            if let Some(p) = self.buffer.take_held() {
                self.make_acting(p, t);
            }
        }
        self.update_mode(t);
    }

    /// Failsafe entry on a silent link (armed and waiting too long, or
    /// flying without commands) or on leaving the envelope; hand-back after
    /// the hold-off, except from an envelope landing.
    fn update_mode(&mut self, t: Time) {
        let since = |a: Option<Time>| a.map(|a| t.saturating_sub(a));
        let armed = matches!(self.mode, VehicleMode::Idle | VehicleMode::Remote | VehicleMode::Failsafe);
        if armed && !self.envelope_landing && self.outside_envelope() {
            self.envelope_landing = true;
            self.stats.envelope_exits += 1;
            tracing::warn!(vehicle = self.id, "left the envelope (geofence or tilt): failsafe landing");
            if self.mode != VehicleMode::Failsafe {
                self.enter_failsafe();
            }
        }
        let silent = match self.mode {
            VehicleMode::Remote => since(self.last_valid_arrival).is_some_and(|d| d > self.timeout),
            // Armed and waiting: the normal timeout once commands came since
            // arming, the longer idle timeout before.
            VehicleMode::Idle => match (self.last_valid_arrival, self.armed_since) {
                (Some(a), Some(armed)) if a >= armed => t.saturating_sub(a) > self.timeout,
                (_, armed) => since(armed).is_some_and(|d| d > self.idle_timeout),
            },
            VehicleMode::Failsafe | VehicleMode::Disarmed => false,
        };
        if silent {
            self.enter_failsafe();
        }
        if self.mode == VehicleMode::Failsafe && !self.envelope_landing {
            let link_up = since(self.last_valid_arrival).is_some_and(|d| d <= self.max_gap)
                && since(self.streak_start).is_some_and(|d| d >= self.holdoff);
            if let (true, Some(start)) = (link_up, self.streak_start) {
                // Only a command of the new streak: older ones may predate the outage.
                if self.buffer.held().is_some_and(|d| d.arrived_vehicle >= start) {
                    if let Some(p) = self.buffer.take_held() {
                        self.make_acting(p, t);
                    }
                }
            }
        }
    }

    fn enter_failsafe(&mut self) {
        self.mode = VehicleMode::Failsafe;
        self.stats.failsafe_events += 1;
        self.heading_hold_rad = euler_zyx_from_world_from_body(&self.last_sensed.world_from_body).z;
    }

    /// Outside the geofence, or tilted past the envelope's limit (sensed).
    fn outside_envelope(&self) -> bool {
        let s = &self.last_sensed;
        let p = s.position_m;
        let tilted = self.min_tilt_cos.is_some_and(|c| s.world_from_body[(2, 2)] < c);
        tilted || !self.geofence.contains([p.x, p.y, p.z])
    }

    fn make_acting(&mut self, p: Pending, t: Time) {
        self.acting = Some(p.cmd);
        self.acting_since = t;
        self.stats.cmd_applied += 1;
        if p.arrived_late() {
            self.stats.cmd_late += 1;
        }
        self.mode = VehicleMode::Remote;
        self.disarm_cause = None;
    }

    fn take_sample(&mut self, t: Time) -> State {
        let sensed = self.backend.sample();
        self.last_sensed = sensed;
        self.state_seq += 1;
        self.stats.state_samples += 1;
        if let Some((seq, at, _)) = self.slowest_since_sample.take() {
            self.last_arrived = Some((seq, at));
        }
        let (position_m, velocity_m_s, world_from_body_wxyz, omega_body_rad_s) = sensed.to_wire_arrays();
        State {
            seq: self.state_seq,
            sample_time_vehicle: t,
            position_m,
            velocity_m_s,
            world_from_body_wxyz,
            omega_body_rad_s,
            motor_speeds_rad_s: self.backend.motor_speeds_rad_s(),
            mode: self.mode,
            acting_cmd_seq: self.acting_cmd_seq(),
            acting_since_vehicle: self.acting_since_vehicle(),
            arrival_cmd_seq: self.last_arrived.map_or(0, |(seq, _)| seq),
            arrival_vehicle: self.last_arrived.map_or(Time::ZERO, |(_, at)| at),
            lease_ground_id: self.lease_holder(t).unwrap_or(0),
        }
    }

    fn compute_input(&mut self) {
        self.input = match self.mode {
            VehicleMode::Idle if self.idle_hover => PlantInput::Wrench(self.idle_hold.wrench(
                self.mass_kg,
                &self.inertia_diag_kg_m2,
                &self.last_sensed,
            )),
            VehicleMode::Idle => PlantInput::Wrench(Wrench::default()),
            VehicleMode::Remote => match self.acting {
                Some(c) => PlantInput::Wrench(Wrench {
                    thrust_n: c.thrust_n,
                    torque_body_nm: Vector3::from(c.torque_body_nm),
                }),
                None => PlantInput::MotorsOff,
            },
            VehicleMode::Failsafe => {
                if self.last_sensed.position_m.z <= self.failsafe.touchdown_height_m {
                    self.mode = VehicleMode::Disarmed;
                    self.disarm_cause = Some(DisarmCause::Touchdown);
                    self.stats.touchdowns += 1;
                    self.envelope_landing = false;
                    self.acting = None;
                    self.buffer.clear();
                    tracing::warn!(
                        vehicle = self.id,
                        "failsafe touchdown: disarmed until the ground arms again"
                    );
                    PlantInput::MotorsOff
                } else {
                    PlantInput::Failsafe(self.failsafe_wrench())
                }
            }
            VehicleMode::Disarmed => PlantInput::MotorsOff,
        };
    }

    /// Onboard PD on the sensed state: level attitude at the held heading
    /// (`e_R = vee(R_d^T R - R^T R_d) / 2`, torque `I (-w^2 e_R - 2 zeta w Omega)`)
    /// and a vertical-speed loop descending at `descent_rate_m_s`.
    fn failsafe_wrench(&self) -> Wrench {
        let f = &self.failsafe;
        let s = &self.last_sensed;
        let r = &s.world_from_body;
        let r_d = rotation_about(&Vector3::z(), self.heading_hold_rad);
        let e_r = 0.5 * vee(&(r_d.transpose() * r - r.transpose() * r_d));
        let w = f.attitude_natural_freq_rad_s;
        let torque = self
            .inertia_diag_kg_m2
            .component_mul(&(-w * w * e_r - 2.0 * f.attitude_damping * w * s.omega_body_rad_s));
        let tilt_cos = r[(2, 2)].max(0.5);
        let accel = GRAVITY_M_S2 + f.vertical_speed_gain_1_s * (-f.descent_rate_m_s - s.velocity_m_s.z);
        let thrust = (self.mass_kg * accel / tilt_cos).clamp(0.0, 2.0 * self.mass_kg * GRAVITY_M_S2);
        Wrench { thrust_n: thrust, torque_body_nm: torque }
    }
}
