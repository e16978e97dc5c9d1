//! The sans-I/O ground station core (SPEC sections 2, 3): one predictor and
//! one controller per vehicle, a control period per vehicle, clock sync by
//! ping/pong, and the commands to send.
//!
//! Start-up policy: the station sends **no command** to a vehicle until it
//! has both a measurement from it and (with `wait_for_clock_estimate`, the
//! default) a clock-offset estimate from at least one pong: an apply time on
//! a guessed clock could be seconds off. Pings are sent from the moment of
//! attach. Until then each control period is counted in
//! [`GroundVehicleStats::ticks_without_command`]. Measurements that arrive
//! before the clock estimate are kept and the newest is handed to the
//! predictor when the estimate appears.

use crate::certify::{certify, Certificate, Prop52Bounds};
use crate::clock_sync::{ClockSync, ClockSyncConfig};
use crate::controller_config::{build_controller, ControllerConfig};
use crate::controllers::{Controller, ReferenceSample};
use crate::error::{non_negative, positive, ConfigError};
use crate::predictors::{build_predictor, Predictor, PredictorConfig};
use crate::reference::{HoverReference, ReferenceConfig};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::f64::consts::PI;
use teleop_protocol::{
    Command, CommandMode, NominalParams, Ping, Pong, Setpoint, State, Time, VehicleId, VehicleInfo,
};
use teleop_vehicle::frames::GRAVITY_M_S2;
use teleop_vehicle::{RigidBodyState, Wrench};

/// The `[ground]` section of a scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GroundConfig {
    /// Control rate per vehicle [Hz]. Default 500.
    pub control_rate_hz: f64,
    /// Nominal forward delay `tau_f` [s]: commands are stamped to act
    /// `tau_f` after issue (vehicle clock). Default 0.1.
    pub forward_delay_nominal_s: f64,
    /// Nominal backward delay `tau_b` [s], for the chapter-5 predictor's
    /// automatic gains and its certificate. Default 0.1.
    pub backward_delay_nominal_s: f64,
    /// Interval between pings to each vehicle once its clock is synced [s]. Default 1.
    pub ping_interval_s: f64,
    /// Interval between pings while a vehicle's clock is not synced yet
    /// (fewer than `clock_sync.min_samples` pongs used) [s]. Default 0.02:
    /// with `wait_for_clock_estimate` nothing flies before the first pong,
    /// so a lost or slow first exchange (a new zenoh route) must cost 20 ms,
    /// not a whole `ping_interval_s`; the burst also gives the minimum-RTT
    /// filter several exchanges to choose from at once.
    pub sync_ping_interval_s: f64,
    /// Send no command before the first pong gives a clock estimate.
    /// Default true (set false only when both clocks are known to agree).
    pub wait_for_clock_estimate: bool,
    /// Refuse (in [`StationCore::new`]) chapter-5 gains that break the exact
    /// delay bound `k tau < pi/2`. Default true.
    pub require_certified_gains: bool,
    /// Rate bound for the reported Proposition 5.2 terms [rad/s]. Default 2.
    pub prop52_rate_bound_rad_s: f64,
    /// Thrust bound `U_bar` for Proposition 5.2, as a multiple of `m g`. Default 2.
    pub prop52_thrust_bound_ratio: f64,
    /// Predictor (`[ground.predictor]`). Default ch5 with table 5.1 gains.
    pub predictor: PredictorConfig,
    /// Controller (`[ground.controller]`). Default backstepping, table 5.1.
    pub controller: ControllerConfig,
    /// Reference for vehicles attached without their own (`[ground.reference]`).
    /// Default hover at `[0, 0, 1]`.
    pub reference: ReferenceConfig,
    /// Clock sync (`[ground.clock_sync]`).
    pub clock_sync: ClockSyncConfig,
}

impl Default for GroundConfig {
    fn default() -> Self {
        GroundConfig {
            control_rate_hz: 500.0,
            forward_delay_nominal_s: 0.1,
            backward_delay_nominal_s: 0.1,
            ping_interval_s: 1.0,
            sync_ping_interval_s: 0.02,
            wait_for_clock_estimate: true,
            require_certified_gains: true,
            prop52_rate_bound_rad_s: 2.0,
            prop52_thrust_bound_ratio: 2.0,
            predictor: PredictorConfig::default(),
            controller: ControllerConfig::default(),
            reference: ReferenceConfig::default(),
            clock_sync: ClockSyncConfig::default(),
        }
    }
}

impl GroundConfig {
    /// Field paths are relative to `[ground]` (wrap with
    /// `ConfigError::within("ground")` for the full path).
    pub fn validate(&self) -> Result<(), ConfigError> {
        positive("control_rate_hz", self.control_rate_hz)?;
        non_negative("forward_delay_nominal_s", self.forward_delay_nominal_s)?;
        non_negative("backward_delay_nominal_s", self.backward_delay_nominal_s)?;
        positive("ping_interval_s", self.ping_interval_s)?;
        positive("sync_ping_interval_s", self.sync_ping_interval_s)?;
        positive("prop52_rate_bound_rad_s", self.prop52_rate_bound_rad_s)?;
        positive("prop52_thrust_bound_ratio", self.prop52_thrust_bound_ratio)?;
        self.predictor.validate().map_err(|e| e.within("predictor"))?;
        self.controller.validate().map_err(|e| e.within("controller"))?;
        self.reference.validate().map_err(|e| e.within("reference"))?;
        self.clock_sync.validate().map_err(|e| e.within("clock_sync"))
    }

    fn total_delay_s(&self) -> f64 {
        self.forward_delay_nominal_s + self.backward_delay_nominal_s
    }
}

/// What the station sends to a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Outgoing {
    Command(Command),
    Ping(Ping),
}

/// One control step of one vehicle, for logs and metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickRecord {
    pub now_ground: Time,
    pub apply_at_ground: Time,
    pub apply_at_vehicle: Time,
    /// The predictor's estimate of the state at the apply time.
    pub predicted: RigidBodyState,
    /// The reference at the apply time.
    pub reference: ReferenceSample,
    pub wrench: Wrench,
    /// The newest measurement, as received.
    pub measurement: State,
    /// Its sample time converted to the ground clock.
    pub measurement_sample_time_ground: Time,
    pub command_seq: u64,
}

/// Per-vehicle counters, cumulative since attach.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct GroundVehicleStats {
    pub states_received: u64,
    /// Sequence not newer than the last one used.
    pub states_out_of_order_dropped: u64,
    /// Non-finite contents.
    pub states_rejected: u64,
    pub commands_sent: u64,
    pub pings_sent: u64,
    pub pongs_received: u64,
    pub pongs_rejected: u64,
    /// Control periods with nothing sent (no measurement or clock estimate yet).
    pub ticks_without_command: u64,
    /// Controller outputs replaced by the hover wrench (non-finite).
    pub controller_fallbacks: u64,
    pub setpoints_applied: u64,
}

struct VehicleSlot {
    info: VehicleInfo,
    reference: ReferenceConfig,
    predictor: Box<dyn Predictor>,
    controller: Box<dyn Controller>,
    clock: ClockSync,
    certificate: Option<Certificate>,
    last_state_seq: Option<u64>,
    last_setpoint_seq: Option<u64>,
    latest: Option<(State, Time)>,
    /// The latest measurement has not reached the predictor yet.
    latest_pending: bool,
    next_tick: Time,
    next_ping: Time,
    ping_seq: u64,
    command_seq: u64,
    record: Option<TickRecord>,
    stats: GroundVehicleStats,
}

/// The ground station core for many vehicles. Time comes in as arguments.
pub struct StationCore {
    config: GroundConfig,
    start_ground: Time,
    period: Time,
    forward_delay: Time,
    ping_interval: Time,
    sync_ping_interval: Time,
    vehicles: BTreeMap<VehicleId, VehicleSlot>,
    rejected_infos: u64,
}

fn nominal_is_usable(n: &NominalParams) -> bool {
    let pos = |v: f64| v.is_finite() && v > 0.0;
    pos(n.mass_kg) && n.inertia_diag_kg_m2.iter().all(|&i| pos(i)) && pos(n.arm_m)
}

impl StationCore {
    /// Validates `config` and, for the chapter-5 predictor with
    /// `require_certified_gains`, refuses gains that break the exact bound.
    /// `start_ground` is the scenario start: references run from it.
    pub fn new(config: &GroundConfig, start_ground: Time) -> Result<StationCore, ConfigError> {
        config.validate()?;
        if let (PredictorConfig::Ch5(c), true) = (&config.predictor, config.require_certified_gains) {
            let gains = c.gains.resolve(config.total_delay_s());
            let tau = config.total_delay_s();
            if let Some((i, k)) = gains.k.iter().enumerate().find(|(_, &k)| k * tau >= PI / 2.0) {
                return Err(ConfigError::Uncertified(format!(
                    "predictor.gains.k[{i}] = {k} breaks the exact delay bound k tau < pi/2 at tau = {tau} s \
                     (tau_max = {:.4} s); lower the gains or use gains = \"auto\"",
                    PI / (2.0 * k)
                )));
            }
        }
        Ok(StationCore {
            config: config.clone(),
            start_ground,
            period: Time::from_secs_f64(1.0 / config.control_rate_hz).max(Time::from_nanos(1)),
            forward_delay: Time::from_secs_f64(config.forward_delay_nominal_s),
            ping_interval: Time::from_secs_f64(config.ping_interval_s).max(Time::from_nanos(1)),
            sync_ping_interval: Time::from_secs_f64(config.sync_ping_interval_s).max(Time::from_nanos(1)),
            vehicles: BTreeMap::new(),
            rejected_infos: 0,
        })
    }

    pub fn config(&self) -> &GroundConfig {
        &self.config
    }

    /// Attach a vehicle following `config.reference`.
    pub fn attach(&mut self, now_ground: Time, info: &VehicleInfo) {
        let reference = self.config.reference.clone();
        self.attach_with_reference(now_ground, info, reference);
    }

    /// Attach a vehicle with its own reference. Re-sending the same info for
    /// an attached vehicle changes nothing (only its reference is replaced);
    /// different nominal parameters restart it. Infos with a non-positive or
    /// non-finite mass, inertia or arm, and invalid references, are refused
    /// and counted ([`StationCore::rejected_infos`]).
    pub fn attach_with_reference(
        &mut self,
        now_ground: Time,
        info: &VehicleInfo,
        reference: ReferenceConfig,
    ) {
        if !nominal_is_usable(&info.nominal) || reference.validate().is_err() {
            self.rejected_infos += 1;
            return;
        }
        if let Some(slot) = self.vehicles.get_mut(&info.id) {
            if slot.info.nominal == info.nominal {
                slot.info = *info;
                slot.reference = reference;
                return;
            }
        }
        let cfg = &self.config;
        let (tau_f, tau_b) = (cfg.forward_delay_nominal_s, cfg.backward_delay_nominal_s);
        let certificate = match &cfg.predictor {
            PredictorConfig::Ch5(c) => Some(certify(
                &c.gains.resolve(tau_f + tau_b),
                tau_f,
                tau_b,
                &info.nominal,
                &Prop52Bounds {
                    rate_bound_rad_s: cfg.prop52_rate_bound_rad_s,
                    thrust_bound_n: cfg.prop52_thrust_bound_ratio * info.nominal.mass_kg * GRAVITY_M_S2,
                    q: 1.0,
                },
            )),
            _ => None,
        };
        let slot = VehicleSlot {
            info: *info,
            reference,
            predictor: build_predictor(&cfg.predictor, &info.nominal, tau_f, tau_b),
            controller: build_controller(&cfg.controller, &info.nominal),
            clock: ClockSync::new(&cfg.clock_sync),
            certificate,
            last_state_seq: None,
            last_setpoint_seq: None,
            latest: None,
            latest_pending: false,
            next_tick: now_ground,
            next_ping: now_ground,
            ping_seq: 0,
            command_seq: 0,
            record: None,
            stats: GroundVehicleStats::default(),
        };
        self.vehicles.insert(info.id, slot);
    }

    pub fn detach(&mut self, id: VehicleId) {
        self.vehicles.remove(&id);
    }

    /// Attached vehicles, in id order.
    pub fn vehicle_ids(&self) -> Vec<VehicleId> {
        self.vehicles.keys().copied().collect()
    }

    /// Infos refused by `attach` since start.
    pub fn rejected_infos(&self) -> u64 {
        self.rejected_infos
    }

    /// A state packet from vehicle `id`, received at `now_ground`.
    pub fn on_state(&mut self, now_ground: Time, id: VehicleId, state: &State) {
        let wait = self.config.wait_for_clock_estimate;
        let Some(slot) = self.vehicles.get_mut(&id) else { return };
        slot.stats.states_received += 1;
        if slot.last_state_seq.is_some_and(|s| state.seq <= s) {
            slot.stats.states_out_of_order_dropped += 1;
            return;
        }
        let body = RigidBodyState::from_wire(state);
        if !body.is_finite() {
            slot.stats.states_rejected += 1;
            return;
        }
        slot.last_state_seq = Some(state.seq);
        let sample_ground = slot.clock.ground_from_vehicle(state.sample_time_vehicle);
        slot.latest = Some((*state, sample_ground));
        slot.latest_pending = true;
        if !wait || slot.clock.has_estimate() {
            slot.predictor.on_measurement(now_ground, sample_ground, &body);
            slot.latest_pending = false;
        }
    }

    /// A pong from vehicle `id`, received at `now_ground`.
    pub fn on_pong(&mut self, now_ground: Time, id: VehicleId, pong: &Pong) {
        let Some(slot) = self.vehicles.get_mut(&id) else { return };
        slot.stats.pongs_received += 1;
        if !slot.clock.on_pong(now_ground, pong) {
            slot.stats.pongs_rejected += 1;
            return;
        }
        if slot.latest_pending {
            if let Some((state, _)) = slot.latest {
                let sample_ground = slot.clock.ground_from_vehicle(state.sample_time_vehicle);
                slot.latest = Some((state, sample_ground));
                slot.predictor.on_measurement(now_ground, sample_ground, &RigidBodyState::from_wire(&state));
                slot.latest_pending = false;
            }
        }
    }

    /// Pilot override: vehicle `id` switches to hover at the setpoint (older
    /// or non-finite setpoints are ignored).
    pub fn set_setpoint(&mut self, id: VehicleId, setpoint: &Setpoint) {
        let Some(slot) = self.vehicles.get_mut(&id) else { return };
        if slot.last_setpoint_seq.is_some_and(|s| setpoint.seq <= s)
            || !setpoint.position_m.iter().all(|v| v.is_finite())
            || !setpoint.yaw_rad.is_finite()
        {
            return;
        }
        slot.last_setpoint_seq = Some(setpoint.seq);
        slot.reference = ReferenceConfig::Hover(HoverReference {
            position_m: setpoint.position_m,
            yaw_rad: setpoint.yaw_rad,
        });
        slot.stats.setpoints_applied += 1;
    }

    /// Run every vehicle whose control period (or ping) is due; returns what
    /// to send, in vehicle-id order.
    pub fn tick(&mut self, now_ground: Time) -> Vec<(VehicleId, Outgoing)> {
        let mut out = Vec::new();
        let wait = self.config.wait_for_clock_estimate;
        for (&id, slot) in self.vehicles.iter_mut() {
            if now_ground >= slot.next_ping {
                slot.ping_seq += 1;
                out.push((id, Outgoing::Ping(Ping { seq: slot.ping_seq, sent_ground: now_ground })));
                slot.stats.pings_sent += 1;
                let interval =
                    if slot.clock.is_synced() { self.ping_interval } else { self.sync_ping_interval };
                slot.next_ping += interval;
                if slot.next_ping <= now_ground {
                    slot.next_ping = now_ground + interval;
                }
            }
            if now_ground < slot.next_tick {
                continue;
            }
            slot.next_tick += self.period;
            if slot.next_tick <= now_ground {
                slot.next_tick = now_ground + self.period;
            }
            let ready = slot.latest.is_some() && !slot.latest_pending && (!wait || slot.clock.has_estimate());
            let Some((measurement, sample_ground)) = slot.latest.filter(|_| ready) else {
                slot.stats.ticks_without_command += 1;
                continue;
            };
            let apply_at_ground = now_ground + self.forward_delay;
            let apply_at_vehicle = slot.clock.vehicle_from_ground(now_ground) + self.forward_delay;
            let Some(predicted) = slot.predictor.predict(now_ground, apply_at_ground) else {
                slot.stats.ticks_without_command += 1;
                continue;
            };
            let reference = slot.reference.sample((apply_at_ground - self.start_ground).as_secs_f64());
            let mut wrench = slot.controller.command(apply_at_ground, &predicted, &reference);
            if !wrench.is_finite() {
                slot.stats.controller_fallbacks += 1;
                wrench = Wrench {
                    thrust_n: slot.info.nominal.mass_kg * GRAVITY_M_S2,
                    torque_body_nm: Default::default(),
                };
            }
            slot.predictor.on_command(now_ground, apply_at_ground, &wrench);
            slot.command_seq += 1;
            let command = Command {
                seq: slot.command_seq,
                issue_time_ground: now_ground,
                apply_at_vehicle,
                thrust_n: wrench.thrust_n,
                torque_body_nm: wrench.torque_body_nm.into(),
                mode: CommandMode::Fly,
            };
            slot.stats.commands_sent += 1;
            slot.record = Some(TickRecord {
                now_ground,
                apply_at_ground,
                apply_at_vehicle,
                predicted,
                reference,
                wrench,
                measurement,
                measurement_sample_time_ground: sample_ground,
                command_seq: slot.command_seq,
            });
            out.push((id, Outgoing::Command(command)));
        }
        out
    }

    /// The earliest time a `tick` has something to do (`Time::MAX` with no
    /// vehicle attached).
    pub fn next_tick_time(&self) -> Time {
        self.vehicles.values().map(|s| s.next_tick.min(s.next_ping)).min().unwrap_or(Time::MAX)
    }

    pub fn last_record(&self, id: VehicleId) -> Option<&TickRecord> {
        self.vehicles.get(&id).and_then(|s| s.record.as_ref())
    }

    pub fn vehicle_stats(&self, id: VehicleId) -> Option<GroundVehicleStats> {
        self.vehicles.get(&id).map(|s| s.stats)
    }

    /// The chapter-5 certificate computed at attach (ch5 predictor only).
    pub fn certificate(&self, id: VehicleId) -> Option<&Certificate> {
        self.vehicles.get(&id).and_then(|s| s.certificate.as_ref())
    }

    pub fn clock(&self, id: VehicleId) -> Option<&ClockSync> {
        self.vehicles.get(&id).map(|s| &s.clock)
    }

    /// The reference vehicle `id` currently follows.
    pub fn reference(&self, id: VehicleId) -> Option<&ReferenceConfig> {
        self.vehicles.get(&id).map(|s| &s.reference)
    }
}
