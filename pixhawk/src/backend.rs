//! [`PixhawkBackend`]: the motor loop's [`PlantBackend`] on a real (or
//! emulated) autopilot. Each step it reads the link (bounded: at most
//! `max_bytes_per_step` bytes and `max_messages_per_step` messages), turns
//! the motor loop's wrench into this step's setpoint, and sends what the
//! offboard core asks for. It never resends a stale command: only the
//! input of the step being taken is sent, and `PlantInput::MotorsOff`
//! (disarm, or the motor loop's failsafe touchdown) sends no setpoint at
//! all, plus one disarm request: on the ground PX4 disarms at once; in the
//! air it refuses, and its own offboard-loss failsafe (`COM_OF_LOSS_T`)
//! acts because the setpoints have stopped. While the motor loop's own
//! lost-link failsafe flies (`PlantInput::Failsafe`) nothing is streamed
//! either, and no disarm is asked: the autopilot's offboard-loss failsafe
//! (`COM_OF_LOSS_T`, then `COM_OBL_ACT`) takes over in the air.
//!
//! [`EmulatedPixhawk`] is the backend wired to a [`Px4Emulator`] through an
//! in-memory byte link, stepped together: the lockstep `px4-emu` plant.

use crate::actuators::ActuatorLimits;
use crate::codec::{encode_maybe_signed, Framer, MavSigning, MavSigningKey};
use crate::emulator::Px4Emulator;
use crate::frames::{
    enu_from_ned_vector, flu_from_frd_vector, frd_from_flu_vector, world_from_body_from_px4_wxyz,
};
use crate::offboard::{OffboardCore, Setpoint};
use crate::transport::{memory_pair, MavTransport, MemoryTransport};
use mavlink::dialects::common::MavMessage;
use nalgebra::{Matrix3, Vector3};
use teleop_model::error::ConfigError;
use teleop_model::state::{RigidBodyState, Wrench};
use teleop_protocol::{Capabilities, Time};
use teleop_vehicle::backend::{ActuationReport, BackendInfo, PlantBackend, PlantInput};
use teleop_vehicle::config::VehicleConfig;
use teleop_vehicle::pixhawk_config::{CommandPath, PixhawkConfig, PlantKind};

/// Counters of the backend's link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PixhawkStats {
    /// Messages decoded in the latest pump (at most `max_messages_per_step`).
    pub messages_last_pump: u32,
    /// Largest number decoded in one pump.
    pub max_messages_per_pump: u32,
    pub messages_total: u64,
    pub attitude_messages: u64,
    pub position_messages: u64,
    /// Transport errors (send or receive); the link is retried each step.
    pub transport_errors: u64,
    /// Steps whose request was clamped by the normalisation.
    pub saturated_steps: u64,
    /// Datagrams a listening (`udpin:`) link ignored for coming from an
    /// address other than its locked peer ([`crate::PeerLock`]).
    pub foreign_datagrams: u64,
    /// Datagrams a listening link ignored, before it locked, for holding no
    /// valid (CRC-checked and, with a key, signed) frame.
    pub unverified_datagrams: u64,
}

/// The Pixhawk plant over MAVLink.
pub struct PixhawkBackend<T: MavTransport> {
    config: PixhawkConfig,
    core: OffboardCore,
    transport: T,
    framer: Framer,
    limits: ActuatorLimits,
    inertia_kg_m2: Matrix3<f64>,
    info: BackendInfo,
    now: Time,
    latest: RigidBodyState,
    imu_gyro_frd_rad_s: Option<Vector3<f64>>,
    applied: Wrench,
    rx: Vec<u8>,
    tx: Vec<u8>,
    outgoing: Vec<MavMessage>,
    /// MAVLink 2 signing of what is sent (`pixhawk.signing_key_path`).
    signing: Option<MavSigning>,
    stats: PixhawkStats,
}

/// The signing key `config.pixhawk.signing_key_path` names, if any.
pub fn load_signing_key(config: &PixhawkConfig) -> Result<Option<MavSigningKey>, ConfigError> {
    let Some(path) = &config.signing_key_path else { return Ok(None) };
    MavSigningKey::load(path).map(Some).map_err(|e| {
        ConfigError::invalid("pixhawk.signing_key_path", format!("must be a readable key file ({e})"), path)
    })
}

impl<T: MavTransport> PixhawkBackend<T> {
    /// A backend for the vehicle of `config` (its nominal parameters set the
    /// normalisation limits; `config.pixhawk` the protocol) on `transport`.
    /// Until the first state message, `sample` returns the configured initial state.
    pub fn new(config: &VehicleConfig, transport: T) -> Result<PixhawkBackend<T>, ConfigError> {
        config.validate()?;
        let p = config.nominal_params();
        let caps = Capabilities::MAVLINK;
        let i = &config.initial;
        let latest = RigidBodyState {
            position_m: Vector3::from(i.position_m),
            velocity_m_s: Vector3::from(i.velocity_m_s),
            world_from_body: teleop_model::frames::world_from_body_from_euler_zyx(&Vector3::from(
                i.euler_zyx_rad,
            )),
            omega_body_rad_s: Vector3::from(i.omega_body_rad_s),
        };
        let key = load_signing_key(&config.pixhawk)?;
        let link_id = config.pixhawk.signing_link_id;
        let mut framer = Framer::new();
        framer.set_signing(key.as_ref().map(|k| MavSigning::new(k, link_id)));
        Ok(PixhawkBackend {
            core: OffboardCore::new(&config.pixhawk),
            config: config.pixhawk.clone(),
            transport,
            framer,
            limits: ActuatorLimits::from_params(&p),
            inertia_kg_m2: p.inertia_matrix_kg_m2(),
            info: BackendInfo { nominal: config.nominal(), capabilities: Capabilities(caps) },
            now: Time::ZERO,
            latest,
            imu_gyro_frd_rad_s: None,
            applied: Wrench::default(),
            rx: Vec::new(),
            tx: Vec::new(),
            outgoing: Vec::new(),
            signing: key.as_ref().map(|k| MavSigning::new(k, link_id)),
            stats: PixhawkStats::default(),
        })
    }

    pub fn offboard(&self) -> &OffboardCore {
        &self.core
    }

    /// The backend's counters and its link's peer-lock counters.
    pub fn stats(&self) -> PixhawkStats {
        let link = self.transport.peer_lock_stats();
        PixhawkStats {
            foreign_datagrams: link.foreign_datagrams,
            unverified_datagrams: link.unverified_datagrams,
            ..self.stats
        }
    }

    /// What the link's framer refused or skipped (bad CRCs, unsigned or badly signed frames).
    pub fn framer_stats(&self) -> crate::codec::FramerStats {
        self.framer.stats()
    }

    pub fn limits(&self) -> ActuatorLimits {
        self.limits
    }

    pub fn transport(&self) -> &T {
        &self.transport
    }

    pub fn transport_mut(&mut self) -> &mut T {
        &mut self.transport
    }

    /// Backend time: the sum of the motor loop's steps (vehicle clock).
    pub fn time(&self) -> Time {
        self.now
    }

    /// The latest HIGHRES_IMU gyro reading, FLU, rad/s.
    pub fn imu_gyro_rad_s(&self) -> Option<Vector3<f64>> {
        self.imu_gyro_frd_rad_s.map(|w| flu_from_frd_vector(&w))
    }

    /// Reads the link and handles what arrived, within the per-step bounds.
    pub fn pump(&mut self) {
        let room = crate::codec::MAX_BUFFERED_BYTES.saturating_sub(self.framer.buffered());
        let max = (self.config.max_bytes_per_step as usize).min(room);
        self.rx.clear();
        if max > 0 && self.transport.recv(&mut self.rx, max).is_err() {
            self.stats.transport_errors += 1;
        }
        self.framer.push(&self.rx);
        let mut n = 0u32;
        while n < self.config.max_messages_per_step {
            let Some((header, message)) = self.framer.next_message() else { break };
            n += 1;
            self.core.on_message(self.now, &header, &message);
            if header.system_id != self.config.target_system_id as u32 {
                continue;
            }
            self.on_state_message(&message);
        }
        self.stats.messages_last_pump = n;
        self.stats.max_messages_per_pump = self.stats.max_messages_per_pump.max(n);
        self.stats.messages_total += n as u64;
    }

    fn on_state_message(&mut self, message: &MavMessage) {
        match message {
            MavMessage::ATTITUDE_QUATERNION(m) => {
                let q = [m.q1 as f64, m.q2 as f64, m.q3 as f64, m.q4 as f64];
                let w = Vector3::new(m.rollspeed as f64, m.pitchspeed as f64, m.yawspeed as f64);
                if q.iter().all(|v| v.is_finite()) && w.iter().all(|v| v.is_finite()) {
                    self.latest.world_from_body = world_from_body_from_px4_wxyz(&q);
                    self.latest.omega_body_rad_s = flu_from_frd_vector(&w);
                    self.stats.attitude_messages += 1;
                }
            }
            MavMessage::LOCAL_POSITION_NED(m) => {
                let p = Vector3::new(m.x as f64, m.y as f64, m.z as f64);
                let v = Vector3::new(m.vx as f64, m.vy as f64, m.vz as f64);
                if p.iter().chain(v.iter()).all(|x| x.is_finite()) {
                    self.latest.position_m = enu_from_ned_vector(&p);
                    self.latest.velocity_m_s = enu_from_ned_vector(&v);
                    self.stats.position_messages += 1;
                }
            }
            MavMessage::HIGHRES_IMU(m) => {
                let w = Vector3::new(m.xgyro as f64, m.ygyro as f64, m.zgyro as f64);
                if w.iter().all(|v| v.is_finite()) {
                    self.imu_gyro_frd_rad_s = Some(w);
                }
            }
            _ => {}
        }
    }

    /// This step's setpoint for `input` and its report.
    fn setpoint_for(&mut self, input: &PlantInput) -> (Option<Setpoint>, ActuationReport) {
        let PlantInput::Wrench(w) = input else {
            // Motors off or failsafe: the autopilot flies (or idles) on its own.
            self.applied = Wrench::default();
            return (None, ActuationReport::default());
        };
        let mut report = ActuationReport::default();
        let setpoint = match self.config.command_path {
            CommandPath::ActuatorControls => {
                let (c, saturated) = self.limits.normalize(w);
                self.applied = self.limits.wrench_from_controls(&c);
                report.saturated = saturated;
                Setpoint::ActuatorControls(c)
            }
            CommandPath::AttitudeTarget => {
                // Omega_sp = Omega + h I^-1 (tau - Omega x I Omega): the rate the
                // commanded torque reaches after h; a rate loop of gain 1/h gives tau back.
                let i = &self.inertia_kg_m2;
                let omega = self.latest.omega_body_rad_s;
                let h = self.config.body_rate_horizon_s;
                let tau = if w.is_finite() { w.torque_body_nm } else { Vector3::zeros() };
                let accel =
                    i.try_inverse().unwrap_or_else(Matrix3::identity) * (tau - omega.cross(&(i * omega)));
                let rates = omega + h * accel;
                let (c, saturated) =
                    self.limits.normalize(&Wrench { thrust_n: w.thrust_n, torque_body_nm: Vector3::zeros() });
                report.saturated = saturated;
                self.applied =
                    Wrench { thrust_n: c.throttle * self.limits.max_thrust_n, torque_body_nm: tau };
                Setpoint::AttitudeTarget {
                    thrust: c.throttle,
                    body_rates_frd_rad_s: frd_from_flu_vector(&rates).into(),
                }
            }
        };
        if report.saturated {
            self.stats.saturated_steps += 1;
            if w.is_finite() {
                report.thrust_shortfall_n = (w.thrust_n - self.applied.thrust_n).abs();
                report.torque_shortfall_nm = (w.torque_body_nm - self.applied.torque_body_nm).norm();
            }
        }
        (Some(setpoint), report)
    }

    /// Sends what is due at the current time with `setpoint` (none: stop
    /// streaming; `failsafe`: and ask no disarm).
    fn transmit(&mut self, setpoint: Option<Setpoint>, failsafe: bool) {
        self.outgoing.clear();
        if failsafe {
            self.core.poll_failsafe(self.now, &mut self.outgoing);
        } else {
            self.core.poll(self.now, setpoint, &mut self.outgoing);
        }
        self.tx.clear();
        for i in 0..self.outgoing.len() {
            let header = self.core.next_header();
            encode_maybe_signed(&mut self.tx, header, &self.outgoing[i], self.signing.as_ref());
        }
        if !self.tx.is_empty() && self.transport.send(&self.tx).is_err() {
            self.stats.transport_errors += 1;
        }
    }
}

impl<T: MavTransport> PlantBackend for PixhawkBackend<T> {
    /// Reads the link, sends this step's setpoint (stamped at the step's
    /// start), then advances the backend clock by `dt_s`. The autopilot
    /// integrates itself.
    fn step(&mut self, dt_s: f64, input: &PlantInput) -> ActuationReport {
        self.pump();
        let (setpoint, report) = self.setpoint_for(input);
        self.transmit(setpoint, matches!(input, PlantInput::Failsafe(_)));
        self.now += Time::from_secs_f64(dt_s);
        report
    }

    fn sample(&mut self) -> RigidBodyState {
        self.pump();
        self.latest
    }

    fn truth(&self) -> Option<RigidBodyState> {
        None
    }

    fn info(&self) -> BackendInfo {
        self.info
    }

    fn motor_speeds_rad_s(&self) -> [f64; 4] {
        [0.0; 4]
    }

    fn applied_wrench(&self) -> Wrench {
        self.applied
    }
}

/// The backend and the emulator on an in-memory link, stepped together:
/// each step the backend reads the emulator's latest messages and sends its
/// setpoint, then the emulator handles it and advances the plant by the
/// same `dt_s`. Deterministic; truth comes from the emulator's plant.
pub struct EmulatedPixhawk {
    backend: PixhawkBackend<MemoryTransport>,
    emulator: Px4Emulator,
    link: MemoryTransport,
    bytes: Vec<u8>,
}

impl EmulatedPixhawk {
    pub fn new(config: &VehicleConfig, seed: u64) -> Result<EmulatedPixhawk, ConfigError> {
        let (backend_end, emulator_end) = memory_pair();
        let mut emulator = Px4Emulator::new(config, seed)?;
        // With a signing key, the emulator holds the same key (as PX4 would).
        emulator.set_signing_key(load_signing_key(&config.pixhawk)?.as_ref());
        Ok(EmulatedPixhawk {
            backend: PixhawkBackend::new(config, backend_end)?,
            emulator,
            link: emulator_end,
            bytes: Vec::new(),
        })
    }

    pub fn backend(&self) -> &PixhawkBackend<MemoryTransport> {
        &self.backend
    }

    pub fn emulator(&self) -> &Px4Emulator {
        &self.emulator
    }

    /// The emulator's end of the link (to inject traffic in tests).
    pub fn emulator_link(&mut self) -> &mut MemoryTransport {
        &mut self.link
    }
}

impl PlantBackend for EmulatedPixhawk {
    fn step(&mut self, dt_s: f64, input: &PlantInput) -> ActuationReport {
        let report = self.backend.step(dt_s, input);
        self.bytes.clear();
        let _ = self.link.recv(&mut self.bytes, usize::MAX);
        self.emulator.receive(&self.bytes);
        self.emulator.step(dt_s);
        self.bytes.clear();
        self.emulator.take_output(&mut self.bytes);
        let _ = self.link.send(&self.bytes);
        report
    }

    fn sample(&mut self) -> RigidBodyState {
        self.backend.sample()
    }

    fn truth(&self) -> Option<RigidBodyState> {
        Some(self.emulator.truth())
    }

    /// The backend's, plus `SIMULATED`: truth is known here.
    fn info(&self) -> BackendInfo {
        let mut info = self.backend.info();
        info.capabilities = Capabilities(info.capabilities.0 | Capabilities::SIMULATED);
        info
    }

    fn motor_speeds_rad_s(&self) -> [f64; 4] {
        self.emulator.plant().motor_speeds_rad_s()
    }

    fn applied_wrench(&self) -> Wrench {
        self.emulator.plant().applied_wrench()
    }
}

/// The plant a lockstep run drives for `config.plant`: the simulated plant,
/// or the Pixhawk backend against the PX4 emulator on an in-memory link.
/// A [`teleop_vehicle::PlantFactory`].
pub fn lockstep_plant(config: &VehicleConfig, seed: u64) -> Result<Box<dyn PlantBackend>, ConfigError> {
    Ok(match config.plant {
        PlantKind::Sim => return teleop_vehicle::sim_plant(config, seed),
        PlantKind::Px4Emu => Box::new(EmulatedPixhawk::new(config, seed)?),
        PlantKind::Pixhawk => {
            return Err(ConfigError::invalid(
                "plant",
                "`pixhawk` (a real autopilot link) needs the live runtime; use `px4-emu` in lockstep",
                "pixhawk",
            ))
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emulator::EmulatorMode;
    use crate::offboard::OffboardPhase;
    use teleop_model::frames::GRAVITY_M_S2;
    use teleop_model::params::Preset;

    /// The backend half of "a disarmed vehicle never arms the autopilot":
    /// a minute of `MotorsOff` (all a disarmed motor loop gives its backend)
    /// never asks the emulated PX4 for offboard or to arm, and it never
    /// reports armed; a hover wrench then runs offboard, then arm.
    #[test]
    fn motors_off_never_asks_for_offboard_or_arming_and_a_hover_wrench_then_does() {
        let config = VehicleConfig { preset: Preset::F4501kg, ground_plane: true, ..Default::default() };
        let mut plant = EmulatedPixhawk::new(&config, 1).unwrap();
        let dt_s = 0.001;
        for step in 0..60_000 {
            plant.step(dt_s, &PlantInput::MotorsOff);
            let (emulator, backend) = (plant.emulator(), plant.backend());
            let s = emulator.stats();
            assert_eq!((s.offboard_requests, s.arm_requests), (0, 0), "step {step}: {s:?}");
            assert!(!emulator.armed(), "step {step}: the emulator armed");
            assert!(!backend.offboard().autopilot_armed(), "step {step}: a heartbeat said armed");
        }
        // The link was alive all along (the silence above is not a dead link):
        // heartbeats came back and the backend's other commands got through.
        let backend = plant.backend();
        assert!(backend.offboard().stats().autopilot_heartbeats >= 59, "{:?}", backend.offboard().stats());
        assert!(plant.emulator().stats().commands > 0, "{:?}", plant.emulator().stats());
        assert_eq!(plant.emulator().mode(), EmulatorMode::Manual);
        assert_ne!(backend.offboard().phase(), OffboardPhase::Active);

        let hover = Wrench {
            thrust_n: config.nominal_params().mass_kg * GRAVITY_M_S2,
            torque_body_nm: Vector3::zeros(),
        };
        let (mut offboard_asked_at, mut arm_asked_at) = (None, None);
        for step in 0..10_000 {
            plant.step(dt_s, &PlantInput::Wrench(hover));
            let s = plant.emulator().stats();
            if offboard_asked_at.is_none() && s.offboard_requests > 0 {
                offboard_asked_at = Some(step);
            }
            if arm_asked_at.is_none() && s.arm_requests > 0 {
                arm_asked_at = Some(step);
            }
            if plant.backend().offboard().phase() == OffboardPhase::Active {
                break;
            }
        }
        let (Some(offboard_at), Some(arm_at)) = (offboard_asked_at, arm_asked_at) else {
            panic!("no offboard ({offboard_asked_at:?}) or arm ({arm_asked_at:?}) request in 10 s of hover");
        };
        // Offboard only after the setpoint warm-up (1.2 s of 1 ms steps), arming after offboard.
        assert!(offboard_at >= 1200, "offboard asked after {offboard_at} steps");
        assert!(offboard_at < arm_at, "offboard at step {offboard_at}, arm at step {arm_at}");
        assert_eq!(plant.backend().offboard().phase(), OffboardPhase::Active);
        assert!(plant.emulator().armed());
        assert_eq!(plant.emulator().mode(), EmulatorMode::Offboard);
    }
}
