//! A sans-I/O PX4 emulator: the simulated plant (`plant::sim`, reused
//! as is) behind the MAVLink subset the backend uses. Heartbeat at 1 Hz;
//! DO_SET_MODE (offboard only with a live setpoint stream, as PX4 demands),
//! COMPONENT_ARM_DISARM and SET_MESSAGE_INTERVAL, each answered with a
//! COMMAND_ACK; TIMESYNC answered; ATTITUDE_QUATERNION, LOCAL_POSITION_NED
//! and HIGHRES_IMU at their requested (or default) rates. Setpoints:
//! actuator controls are clamped and scaled back to a wrench through the
//! same limits the backend normalised with (PX4's linear-in-thrust mixer),
//! which the plant's own actuation then mixes to motors; attitude targets go
//! through a body-rate loop `I k (Omega_sp - Omega) + Omega x I Omega`.
//! Setpoints silent for `COM_OF_LOSS_T` leave offboard for `land` (descend,
//! disarm on touchdown) or `hold` (hover in place), both flown by a small
//! onboard position/attitude loop.

use crate::actuators::{ActuatorLimits, NormalizedControls};
use crate::codec::{encode_maybe_signed, Framer, MavSigning, MavSigningKey};
use crate::frames::{flu_from_frd_vector, frd_from_flu_vector};
use crate::offboard::{
    px4_main_mode, PX4_AUTO_SUB_MODE_LAND, PX4_AUTO_SUB_MODE_LOITER, PX4_MAIN_MODE_AUTO,
    PX4_MAIN_MODE_MANUAL, PX4_MAIN_MODE_OFFBOARD,
};
use crate::state_messages::{attitude_quaternion, local_position_ned};
use mavlink::dialects::common::*;
use mavlink::{MavHeader, MessageData};
use nalgebra::{Matrix3, Vector3};
use teleop_model::error::ConfigError;
use teleop_model::frames::{e3, euler_zyx_from_world_from_body, rotation_about, vee, GRAVITY_M_S2};
use teleop_model::state::{RigidBodyState, Wrench};
use teleop_protocol::Time;
use teleop_vehicle::backend::{PlantBackend, PlantInput};
use teleop_vehicle::config::VehicleConfig;
use teleop_vehicle::pixhawk_config::{EmulatorConfig, OffboardLossAction};
use teleop_vehicle::plant::sim::SimulatedPlant;

/// The emulator's own MAVLink address (PX4's defaults).
pub const EMULATOR_SYSTEM_ID: u8 = 1;
pub const EMULATOR_COMPONENT_ID: u8 = 1;
/// A gap between setpoints longer than this breaks the offboard signal.
const SIGNAL_MAX_GAP: Time = Time(500_000_000);
/// Touchdown: at or below this height and this sink rate, `land` disarms.
const TOUCHDOWN_HEIGHT_M: f64 = 0.05;
const TOUCHDOWN_SPEED_M_S: f64 = 0.2;

/// PX4 flight mode as the emulator models it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EmulatorMode {
    Manual,
    Offboard,
    /// AUTO.LAND
    Land,
    /// AUTO.LOITER
    Hold,
}

impl EmulatorMode {
    fn custom_mode(self) -> u32 {
        match self {
            EmulatorMode::Manual => PX4_MAIN_MODE_MANUAL << 16,
            EmulatorMode::Offboard => PX4_MAIN_MODE_OFFBOARD << 16,
            EmulatorMode::Land => (PX4_MAIN_MODE_AUTO << 16) | (PX4_AUTO_SUB_MODE_LAND << 24),
            EmulatorMode::Hold => (PX4_MAIN_MODE_AUTO << 16) | (PX4_AUTO_SUB_MODE_LOITER << 24),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Received {
    Controls(NormalizedControls),
    Attitude { thrust: f64, rates_flu: Vector3<f64> },
}

/// Counters of the emulator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct EmulatorStats {
    pub messages: u64,
    pub setpoints: u64,
    pub commands: u64,
    pub refusals: u64,
    /// Offboard left because setpoints stopped (COM_OF_LOSS_T).
    pub offboard_losses: u64,
    pub touchdowns: u64,
    /// Messages addressed to another system, ignored.
    pub foreign_ignored: u64,
    /// MAV_CMD_DO_SET_MODE requests for offboard received (accepted or not).
    pub offboard_requests: u64,
    /// MAV_CMD_COMPONENT_ARM_DISARM requests to arm (param1 = 1) received (accepted or not).
    pub arm_requests: u64,
}

#[derive(Debug, Clone, Copy)]
struct Stream {
    id: u32,
    period: Option<Time>,
    next: Time,
}

/// The emulated autopilot with its plant.
pub struct Px4Emulator {
    config: EmulatorConfig,
    plant: SimulatedPlant,
    limits: ActuatorLimits,
    inertia_kg_m2: Matrix3<f64>,
    mass_kg: f64,
    time: Time,
    sequence: u8,
    armed: bool,
    mode: EmulatorMode,
    setpoint: Option<Received>,
    last_setpoint_at: Option<Time>,
    signal_since: Option<Time>,
    hold_position_m: Vector3<f64>,
    hold_heading_rad: f64,
    streams: [Stream; 3],
    next_heartbeat: Time,
    framer: Framer,
    out: Vec<u8>,
    max_messages_per_step: usize,
    /// MAVLink 2 signing of what the emulator sends (PX4 with `MAV_SIGN_CFG` set).
    signing: Option<MavSigning>,
    stats: EmulatorStats,
}

impl Px4Emulator {
    /// The emulator around the simulated plant of `config` (its
    /// `pixhawk.emulator` section sets PX4's parameters).
    pub fn new(config: &VehicleConfig, seed: u64) -> Result<Px4Emulator, ConfigError> {
        config.validate()?;
        let plant = SimulatedPlant::new(config, seed)?;
        let p = config.params();
        let e = &config.pixhawk.emulator;
        let period = |hz: f64| Some(Time::from_secs_f64(1.0 / hz));
        let initial = plant.truth().unwrap_or_default();
        Ok(Px4Emulator {
            config: e.clone(),
            limits: ActuatorLimits::from_params(&p),
            inertia_kg_m2: p.inertia_matrix_kg_m2(),
            mass_kg: p.mass_kg,
            plant,
            time: Time::ZERO,
            sequence: 0,
            armed: false,
            mode: EmulatorMode::Manual,
            setpoint: None,
            last_setpoint_at: None,
            signal_since: None,
            hold_position_m: initial.position_m,
            hold_heading_rad: euler_zyx_from_world_from_body(&initial.world_from_body).z,
            streams: [
                Stream {
                    id: ATTITUDE_QUATERNION_DATA::ID,
                    period: period(e.default_attitude_rate_hz),
                    next: Time::ZERO,
                },
                Stream {
                    id: LOCAL_POSITION_NED_DATA::ID,
                    period: period(e.default_position_rate_hz),
                    next: Time::ZERO,
                },
                Stream { id: HIGHRES_IMU_DATA::ID, period: None, next: Time::ZERO },
            ],
            next_heartbeat: Time::ZERO,
            framer: Framer::new(),
            out: Vec::new(),
            max_messages_per_step: config.pixhawk.max_messages_per_step as usize,
            signing: None,
            stats: EmulatorStats::default(),
        })
    }

    /// Requires MAVLink 2 signing with `key` (`None`: off, the default):
    /// unsigned, wrongly signed and replayed frames are refused and counted
    /// in [`Self::framer_stats`], and everything sent is signed (link id 0).
    pub fn set_signing_key(&mut self, key: Option<&MavSigningKey>) {
        self.framer.set_signing(key.map(|k| MavSigning::new(k, 0)));
        self.signing = key.map(|k| MavSigning::new(k, 0));
    }

    /// Bytes from the link (framed and handled at the next [`Self::step`]).
    pub fn receive(&mut self, bytes: &[u8]) {
        self.framer.push(bytes);
    }

    /// Moves what the emulator has sent into `out`.
    pub fn take_output(&mut self, out: &mut Vec<u8>) {
        out.append(&mut self.out);
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    pub fn mode(&self) -> EmulatorMode {
        self.mode
    }

    /// Time since the emulator booted.
    pub fn time(&self) -> Time {
        self.time
    }

    pub fn stats(&self) -> EmulatorStats {
        self.stats
    }

    /// What the emulator's MAVLink framer saw (bad CRCs, skipped bytes).
    pub fn framer_stats(&self) -> crate::codec::FramerStats {
        self.framer.stats()
    }

    pub fn truth(&self) -> RigidBodyState {
        self.plant.truth().unwrap_or_default()
    }

    pub fn plant(&self) -> &SimulatedPlant {
        &self.plant
    }

    /// One step of `dt_s` seconds: handles at most `max_messages_per_step`
    /// received messages, runs the mode logic and the controller, steps the
    /// plant, and emits the messages due at the new time.
    pub fn step(&mut self, dt_s: f64) {
        for _ in 0..self.max_messages_per_step {
            let Some((header, message)) = self.framer.next_message() else { break };
            self.handle(&header, &message);
        }
        self.check_offboard_loss();
        let input = self.plant_input();
        self.plant.step(dt_s, &input);
        self.time += Time::from_secs_f64(dt_s);
        self.check_touchdown();
        self.emit_due();
    }

    fn send(&mut self, message: &MavMessage) {
        let header = MavHeader {
            system_id: EMULATOR_SYSTEM_ID as u32,
            component_id: EMULATOR_COMPONENT_ID,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        encode_maybe_signed(&mut self.out, header, message, self.signing.as_ref());
    }

    fn for_us(&mut self, target_system: u8) -> bool {
        let ok = target_system == 0 || target_system == EMULATOR_SYSTEM_ID;
        if !ok {
            self.stats.foreign_ignored += 1;
        }
        ok
    }

    fn handle(&mut self, header: &MavHeader, message: &MavMessage) {
        self.stats.messages += 1;
        let now = self.time;
        match message {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(m)
                if m.group_mlx == 0 && self.for_us(m.target_system) =>
            {
                self.on_setpoint(Received::Controls(NormalizedControls::from_group0(&m.controls)));
            }
            MavMessage::SET_ATTITUDE_TARGET(m) => {
                if !self.for_us(m.target_system) {
                    return;
                }
                let use_body =
                    m.type_mask.contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET);
                let thrust = if use_body { -(m.thrust_body[2] as f64) } else { m.thrust as f64 };
                let rates =
                    Vector3::new(m.body_roll_rate as f64, m.body_pitch_rate as f64, m.body_yaw_rate as f64);
                if thrust.is_finite() && rates.iter().all(|v| v.is_finite()) {
                    self.on_setpoint(Received::Attitude {
                        thrust: thrust.clamp(0.0, 1.0),
                        rates_flu: flu_from_frd_vector(&rates),
                    });
                }
            }
            MavMessage::COMMAND_LONG(m) if self.for_us(m.target_system) => {
                self.stats.commands += 1;
                let result = self.on_command(m);
                if result != MavResult::MAV_RESULT_ACCEPTED {
                    self.stats.refusals += 1;
                }
                self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: m.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                }));
            }
            MavMessage::TIMESYNC(m) if m.tc1 == 0 => {
                self.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                    tc1: now.0.max(1),
                    ts1: m.ts1,
                    target_system: header.system_id as u8,
                    target_component: header.component_id,
                }));
            }
            _ => {}
        }
    }

    fn on_setpoint(&mut self, sp: Received) {
        let now = self.time;
        self.stats.setpoints += 1;
        if self.last_setpoint_at.is_none_or(|t| now - t > SIGNAL_MAX_GAP) {
            self.signal_since = Some(now);
        }
        self.last_setpoint_at = Some(now);
        self.setpoint = Some(sp);
    }

    fn signal_live(&self) -> bool {
        self.last_setpoint_at.is_some_and(|t| self.time - t <= SIGNAL_MAX_GAP)
    }

    fn on_command(&mut self, m: &COMMAND_LONG_DATA) -> MavResult {
        match m.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let arm = m.param1 >= 0.5;
                if arm {
                    self.stats.arm_requests += 1;
                }
                // PX4 refuses to disarm in the air unless forced (param2 = 21196).
                let landed = self.truth().position_m.z <= TOUCHDOWN_HEIGHT_M;
                if !arm && self.armed && !landed && m.param2.round() as i32 != 21196 {
                    return MavResult::MAV_RESULT_DENIED;
                }
                self.armed = arm;
                if arm {
                    self.hold_position_m = self.truth().position_m;
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let main = m.param2.round() as u32;
                let sub = m.param3.round() as u32;
                if main == PX4_MAIN_MODE_OFFBOARD {
                    self.stats.offboard_requests += 1;
                    let required = Time::from_secs_f64(self.config.offboard_signal_required_s);
                    let ready =
                        self.signal_live() && self.signal_since.is_some_and(|s| self.time - s >= required);
                    if !ready {
                        return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                    }
                    self.mode = EmulatorMode::Offboard;
                } else if main == PX4_MAIN_MODE_AUTO && sub == PX4_AUTO_SUB_MODE_LAND {
                    self.enter_auto(EmulatorMode::Land);
                } else if main == PX4_MAIN_MODE_AUTO && sub == PX4_AUTO_SUB_MODE_LOITER {
                    self.enter_auto(EmulatorMode::Hold);
                } else if main == PX4_MAIN_MODE_MANUAL {
                    self.mode = EmulatorMode::Manual;
                } else {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = m.param1.round() as u32;
                let interval_us = m.param2;
                let Some(s) = self.streams.iter_mut().find(|s| s.id == id) else {
                    return MavResult::MAV_RESULT_DENIED;
                };
                if interval_us < 0.0 {
                    s.period = None;
                } else if interval_us >= 1.0 && interval_us.is_finite() {
                    // PX4 caps streams at the loop rate; the emulator at 1 kHz.
                    s.period = Some(Time(((interval_us as f64).max(1000.0) * 1000.0) as i64));
                    s.next = self.time;
                } else {
                    let default_hz = match id {
                        ATTITUDE_QUATERNION_DATA::ID => Some(self.config.default_attitude_rate_hz),
                        LOCAL_POSITION_NED_DATA::ID => Some(self.config.default_position_rate_hz),
                        _ => None,
                    };
                    s.period = default_hz.map(|hz| Time::from_secs_f64(1.0 / hz));
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    fn enter_auto(&mut self, mode: EmulatorMode) {
        let s = self.truth();
        self.mode = mode;
        self.hold_position_m = s.position_m;
        self.hold_heading_rad = euler_zyx_from_world_from_body(&s.world_from_body).z;
    }

    fn check_offboard_loss(&mut self) {
        if self.mode != EmulatorMode::Offboard {
            return;
        }
        let timeout = Time::from_secs_f64(self.config.offboard_loss_timeout_s);
        if self.last_setpoint_at.is_none_or(|t| self.time - t > timeout) {
            self.stats.offboard_losses += 1;
            self.setpoint = None;
            match self.config.offboard_loss_action {
                OffboardLossAction::Land => self.enter_auto(EmulatorMode::Land),
                OffboardLossAction::Hold => self.enter_auto(EmulatorMode::Hold),
            }
        }
    }

    fn check_touchdown(&mut self) {
        if self.armed && self.mode == EmulatorMode::Land {
            let s = self.truth();
            if s.position_m.z <= TOUCHDOWN_HEIGHT_M && s.velocity_m_s.z.abs() <= TOUCHDOWN_SPEED_M_S {
                self.armed = false;
                self.stats.touchdowns += 1;
            }
        }
    }

    fn plant_input(&self) -> PlantInput {
        if !self.armed {
            return PlantInput::MotorsOff;
        }
        let s = self.truth();
        let wrench = match (self.mode, self.setpoint) {
            (EmulatorMode::Offboard, Some(Received::Controls(c))) => self.limits.wrench_from_controls(&c),
            (EmulatorMode::Offboard, Some(Received::Attitude { thrust, rates_flu })) => {
                let i = &self.inertia_kg_m2;
                let w = &s.omega_body_rad_s;
                let torque = i * (self.config.rate_gain_1_s * (rates_flu - w)) + w.cross(&(i * w));
                let (c, _) = self.limits.normalize(&Wrench {
                    thrust_n: thrust * self.limits.max_thrust_n,
                    torque_body_nm: torque,
                });
                self.limits.wrench_from_controls(&c)
            }
            (EmulatorMode::Land, _) => self.auto_wrench(&s, Some(-self.config.land_descent_rate_m_s)),
            (EmulatorMode::Hold, _) => self.auto_wrench(&s, None),
            // Manual without sticks, or offboard before any setpoint: idle thrust.
            _ => Wrench::default(),
        };
        PlantInput::Wrench(wrench)
    }

    /// PX4's auto modes, reduced: a position (or, landing, vertical-speed)
    /// PD for the thrust vector, then a level-ish attitude PD (natural
    /// frequency 6 rad/s, damping 0.9) at the held heading; clamped by the
    /// same actuator limits.
    fn auto_wrench(&self, s: &RigidBodyState, descent_m_s: Option<f64>) -> Wrench {
        let (kp, kv) = (1.5, 2.5);
        let mut accel = kp * (self.hold_position_m - s.position_m) - kv * s.velocity_m_s;
        if let Some(vz) = descent_m_s {
            accel.z = kv * (vz - s.velocity_m_s.z);
        }
        accel.x = accel.x.clamp(-3.0, 3.0);
        accel.y = accel.y.clamp(-3.0, 3.0);
        let f = self.mass_kg * (accel + GRAVITY_M_S2 * e3());
        let b3d = if f.norm() > 1e-6 { f.normalize() } else { e3() };
        let heading = rotation_about(&e3(), self.hold_heading_rad) * Vector3::x();
        let b2d = b3d.cross(&heading).normalize();
        let r_d = Matrix3::from_columns(&[b2d.cross(&b3d), b2d, b3d]);
        let r = &s.world_from_body;
        let e_r = 0.5 * vee(&(r_d.transpose() * r - r.transpose() * r_d));
        let (wn, zeta) = (6.0, 0.9);
        let torque = self.inertia_kg_m2 * (-wn * wn * e_r - 2.0 * zeta * wn * s.omega_body_rad_s);
        let thrust = f.dot(&(r * e3())).max(0.0);
        let (c, _) = self.limits.normalize(&Wrench { thrust_n: thrust, torque_body_nm: torque });
        self.limits.wrench_from_controls(&c)
    }

    fn emit_due(&mut self) {
        let now = self.time;
        if now >= self.next_heartbeat {
            self.next_heartbeat = now + Time(1_000_000_000);
            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if self.armed {
                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: self.mode.custom_mode(),
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: base,
                system_status: if self.armed {
                    MavState::MAV_STATE_ACTIVE
                } else {
                    MavState::MAV_STATE_STANDBY
                },
                mavlink_version: 3,
            });
            self.send(&hb);
        }
        let due: Vec<u32> = self
            .streams
            .iter_mut()
            .filter_map(|s| {
                let period = s.period?;
                if now < s.next {
                    return None;
                }
                while s.next <= now {
                    s.next += period;
                }
                Some(s.id)
            })
            .collect();
        if due.is_empty() {
            return;
        }
        // The emulator's estimator output: the plant's sensor model.
        let sensed = self.plant.sample();
        let time_boot_ms = (now.0 / 1_000_000) as u32;
        for id in due {
            let message = match id {
                ATTITUDE_QUATERNION_DATA::ID => attitude_quaternion(&sensed, time_boot_ms),
                LOCAL_POSITION_NED_DATA::ID => local_position_ned(&sensed, time_boot_ms),
                _ => {
                    let w = frd_from_flu_vector(&sensed.omega_body_rad_s);
                    // Specific force in FRD: thrust over mass along -z_frd (no disturbance model).
                    let a = -self.plant.applied_wrench().thrust_n / self.mass_kg;
                    MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
                        time_usec: (now.0 / 1000) as u64,
                        zacc: a as f32,
                        xgyro: w.x as f32,
                        ygyro: w.y as f32,
                        zgyro: w.z as f32,
                        fields_updated: HighresImuUpdatedFlags::from_bits_truncate(0b111_000 | 0b100),
                        ..Default::default()
                    })
                }
            };
            self.send(&message);
        }
    }
}

impl std::fmt::Debug for Px4Emulator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Px4Emulator")
            .field("time", &self.time)
            .field("armed", &self.armed)
            .field("mode", &self.mode)
            .field("main_mode", &px4_main_mode(self.mode.custom_mode()))
            .finish()
    }
}
