//! The motor-level loop (sans-I/O, SPEC sections 2-4): jitter buffer for
//! timed commands, mode logic with the lost-link failsafe, fixed-step plant
//! driving and state sampling. Time is always an argument, on the vehicle clock.

use crate::backend::{PlantBackend, PlantInput};
use crate::config::{FailsafeConfig, VehicleConfig};
use crate::error::ConfigError;
use crate::frames::{euler_zyx_from_world_from_body, rotation_about, vee, GRAVITY_M_S2};
use crate::plant::sim::SimulatedPlant;
use crate::state::{RigidBodyState, Wrench};
use nalgebra::Vector3;
use std::collections::VecDeque;
use teleop_protocol::{Command, CommandMode, Ping, Pong, State, Time, VehicleId, VehicleInfo, VehicleMode};

/// Most commands held in the jitter buffer; beyond it the oldest is dropped.
const MAX_PENDING: usize = 4096;
/// How many accepted sequence numbers are remembered to tell duplicates
/// from reordered packets.
const SEQ_MEMORY: usize = 1024;

/// Counters of the command stream, the failsafe and the actuation.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct VehicleStats {
    /// Every command handed to [`VehicleCore::on_command`].
    pub cmd_received: u64,
    /// Commands that acted on the plant (became the acting command).
    pub cmd_applied: u64,
    /// Accepted commands that arrived after their apply time (they act at once).
    pub cmd_late: u64,
    /// Dropped: same sequence as an accepted command.
    pub cmd_duplicate: u64,
    /// Dropped: sequence below the newest accepted and not seen before (reordered).
    pub cmd_out_of_order: u64,
    /// Refused: non-finite values or an apply time beyond `failsafe.max_apply_lead_s`.
    pub cmd_invalid: u64,
    /// Sequence numbers skipped between accepted commands (lost, or
    /// reordered behind a newer one and then dropped).
    pub cmd_missing: u64,
    /// Accepted but never acted: superseded by a newer command due at the same
    /// step or during failsafe, cleared by a disarm, or dropped from a full
    /// jitter buffer. Every received command ends up in exactly one of
    /// applied, superseded, duplicate, out-of-order, invalid, or is still
    /// pending (or is the one due command held during failsafe).
    pub cmd_superseded: u64,
    /// Entries into failsafe.
    pub failsafe_events: u64,
    /// Failsafe landings that disarmed the motors.
    pub touchdowns: u64,
    /// Plant time during which the actuation could not meet the request, s.
    pub saturation_time_s: f64,
    /// Largest `|requested - allocated|` collective thrust over the run, N.
    pub saturation_max_thrust_shortfall_n: f64,
    /// Largest `|requested - allocated|` body torque (Euclidean norm) over the run, N m.
    pub saturation_max_torque_shortfall_nm: f64,
    /// State samples taken.
    pub state_samples: u64,
}

#[derive(Debug, Clone, Copy)]
struct Pending {
    cmd: Command,
    arrived: Time,
}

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
    /// Nominal mass and inertia diagonal, for the hover wrench and the failsafe.
    mass_kg: f64,
    inertia_diag_kg_m2: Vector3<f64>,
    /// Time the plant has reached (vehicle clock); `None` before the first tick.
    plant_time: Option<Time>,
    next_sample: Time,
    state_seq: u64,
    mode: VehicleMode,
    disarm_cause: Option<DisarmCause>,
    pending: Vec<Pending>,
    newest_seq: Option<u64>,
    recent_seqs: VecDeque<u64>,
    /// The newest command that has come due, and when it arrived.
    latest_due: Option<Pending>,
    /// The command the plant follows (Remote) or the disarm command (Disarmed).
    acting: Option<Command>,
    last_valid_arrival: Option<Time>,
    streak_start: Option<Time>,
    heading_hold_rad: f64,
    last_sensed: RigidBodyState,
    input: PlantInput,
    stats: VehicleStats,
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
            failsafe: f,
            mass_kg: nominal.mass_kg,
            inertia_diag_kg_m2: Vector3::from(nominal.inertia_diag_kg_m2),
            backend,
            plant_time: None,
            next_sample: Time::ZERO,
            state_seq: 0,
            mode: VehicleMode::Idle,
            disarm_cause: None,
            pending: Vec::new(),
            newest_seq: None,
            recent_seqs: VecDeque::new(),
            latest_due: None,
            acting: None,
            last_valid_arrival: None,
            streak_start: None,
            heading_hold_rad: 0.0,
            last_sensed,
            input: PlantInput::Wrench(Wrench::default()),
            stats: VehicleStats::default(),
        })
    }

    pub fn info(&self) -> VehicleInfo {
        let b = self.backend.info();
        VehicleInfo {
            id: self.id,
            nominal: b.nominal,
            capabilities: b.capabilities,
            state_rate_hz: self.state_rate_hz,
        }
    }

    /// Takes a command off the link. Non-finite or far-future commands are
    /// refused; repeated and reordered ones (sequence not above the newest
    /// accepted) are dropped; `Disarm` acts at once; others wait in the
    /// jitter buffer until their apply time (late ones act at the next step).
    pub fn on_command(&mut self, now_vehicle: Time, cmd: &Command) {
        self.stats.cmd_received += 1;
        let finite = cmd.thrust_n.is_finite() && cmd.torque_body_nm.iter().all(|v| v.is_finite());
        if !finite || cmd.apply_at_vehicle.saturating_sub(now_vehicle) > self.max_lead {
            self.stats.cmd_invalid += 1;
            return;
        }
        if self.last_valid_arrival.is_some_and(|a| now_vehicle - a > self.timeout) {
            self.start_new_stream(now_vehicle);
        }
        if let Some(newest) = self.newest_seq {
            if cmd.seq <= newest {
                if cmd.seq == newest || self.recent_seqs.contains(&cmd.seq) {
                    self.stats.cmd_duplicate += 1;
                } else {
                    self.stats.cmd_out_of_order += 1;
                }
                return;
            }
            self.stats.cmd_missing += cmd.seq - newest - 1;
        }
        self.newest_seq = Some(cmd.seq);
        self.recent_seqs.push_back(cmd.seq);
        if self.recent_seqs.len() > SEQ_MEMORY {
            self.recent_seqs.pop_front();
        }
        match self.last_valid_arrival {
            Some(prev) if now_vehicle - prev <= self.max_gap => {}
            _ => self.streak_start = Some(now_vehicle),
        }
        self.last_valid_arrival = Some(now_vehicle);
        if cmd.mode == CommandMode::Disarm {
            self.stats.cmd_superseded += self.pending.len() as u64;
            self.pending.clear();
            self.latest_due = None;
            self.acting = Some(*cmd);
            self.stats.cmd_applied += 1;
            self.mode = VehicleMode::Disarmed;
            self.disarm_cause = Some(DisarmCause::Commanded);
            self.input = PlantInput::MotorsOff;
            return;
        }
        if cmd.apply_at_vehicle < now_vehicle {
            self.stats.cmd_late += 1;
        }
        if self.pending.len() >= MAX_PENDING {
            if let Some(i) = (0..self.pending.len()).min_by_key(|&i| self.pending[i].cmd.seq) {
                self.pending.swap_remove(i);
                self.stats.cmd_superseded += 1;
            }
        }
        self.pending.push(Pending { cmd: *cmd, arrived: now_vehicle });
    }

    /// Commands resuming after a silence longer than the failsafe timeout
    /// are a new stream: a restarted ground numbers its commands from 1
    /// again, and reordering moves packets by milliseconds, not by a
    /// timeout. The old stream's numbering and leftovers are forgotten (the
    /// mode is brought up to date first, so the failsafe is already on and
    /// the hand-back hold-off applies to the new stream as to any other).
    fn start_new_stream(&mut self, now_vehicle: Time) {
        self.update_mode(now_vehicle);
        self.newest_seq = None;
        self.recent_seqs.clear();
        self.stats.cmd_superseded += self.pending.len() as u64;
        self.pending.clear();
        self.latest_due = None;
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

    pub fn stats(&self) -> VehicleStats {
        self.stats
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

    /// Commands waiting in the jitter buffer.
    pub fn pending_commands(&self) -> usize {
        self.pending.len()
    }

    fn update_commands_and_mode(&mut self, t: Time) {
        // Jitter buffer: everything due by t leaves it; the newest of those wins.
        let mut due: Option<Pending> = None;
        let mut n_due = 0u64;
        self.pending.retain(|p| {
            if p.cmd.apply_at_vehicle <= t {
                n_due += 1;
                if due.is_none_or(|d| p.cmd.seq > d.cmd.seq) {
                    due = Some(*p);
                }
                false
            } else {
                true
            }
        });
        if let Some(d) = due {
            self.stats.cmd_superseded += n_due - 1;
            if self.latest_due.is_some_and(|l| l.cmd.seq >= d.cmd.seq) {
                // Older than one already due (it had a later apply time): never acts.
                self.stats.cmd_superseded += 1;
                return self.update_mode(t);
            }
            if let Some(prev) = self.latest_due {
                if self.acting.is_none_or(|a| a.seq != prev.cmd.seq) {
                    // Came due during failsafe and was replaced before hand-back.
                    self.stats.cmd_superseded += 1;
                }
            }
            self.latest_due = Some(d);
            match (self.mode, self.disarm_cause) {
                (VehicleMode::Idle | VehicleMode::Remote, _)
                | (VehicleMode::Disarmed, Some(DisarmCause::Commanded)) => {
                    self.make_acting(d.cmd);
                }
                // Failsafe and touchdown wait for the hold-off below.
                _ => {}
            }
        }
        self.update_mode(t);
    }

    /// Failsafe entry on a silent link, hand-back after the hold-off.
    fn update_mode(&mut self, t: Time) {
        let since = |a: Option<Time>| a.map(|a| t - a);
        if self.mode == VehicleMode::Remote
            && since(self.last_valid_arrival).is_some_and(|d| d > self.timeout)
        {
            self.mode = VehicleMode::Failsafe;
            self.stats.failsafe_events += 1;
            self.heading_hold_rad = euler_zyx_from_world_from_body(&self.last_sensed.world_from_body).z;
        }
        let recovering = self.mode == VehicleMode::Failsafe
            || (self.mode == VehicleMode::Disarmed && self.disarm_cause == Some(DisarmCause::Touchdown));
        if recovering {
            let link_up = since(self.last_valid_arrival).is_some_and(|d| d <= self.max_gap)
                && since(self.streak_start).is_some_and(|d| d >= self.holdoff);
            if let (true, Some(d), Some(start)) = (link_up, self.latest_due, self.streak_start) {
                if d.arrived >= start && self.acting.is_none_or(|a| d.cmd.seq > a.seq) {
                    self.make_acting(d.cmd);
                }
            }
        }
    }

    fn make_acting(&mut self, cmd: Command) {
        if self.acting.is_some_and(|a| a.seq == cmd.seq) {
            return;
        }
        self.acting = Some(cmd);
        self.stats.cmd_applied += 1;
        self.mode = VehicleMode::Remote;
        self.disarm_cause = None;
    }

    fn take_sample(&mut self, t: Time) -> State {
        let sensed = self.backend.sample();
        self.last_sensed = sensed;
        self.state_seq += 1;
        self.stats.state_samples += 1;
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
        }
    }

    fn compute_input(&mut self) {
        self.input = match self.mode {
            VehicleMode::Idle => PlantInput::Wrench(Wrench {
                thrust_n: self.mass_kg * GRAVITY_M_S2,
                torque_body_nm: Vector3::zeros(),
            }),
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
