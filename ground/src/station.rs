//! The sans-I/O ground station core (SPEC sections 2, 3): one predictor and
//! one controller per vehicle, a control period per vehicle, clock sync by
//! ping/pong, and the commands to send.
//!
//! Start-up policy: the station sends **no command** to a vehicle until it
//! has both a measurement from it and (with `wait_for_clock_estimate`, the
//! default) a clock-offset estimate from at least one pong: an apply time on
//! a guessed clock could be seconds off. Pings are sent from the moment of
//! attach. Until then each control period is counted in
//! [`GroundCounters::ticks_without_command`]. Measurements that arrive
//! before the clock estimate are kept and the newest is handed to the
//! predictor when the estimate appears.
//!
//! Through a real network (SPEC section 3): commands are stamped to act a
//! playout delay after issue that adapts to the measured forward delays
//! ([`PlayoutDelay`]; apply times never go backwards); the newest state
//! packet wins and older ones arriving late are counted as reordered (their
//! delay and feedback still measured), duplicates as duplicates. With
//! `measurement_hold` ([`MeasurementHold`]) each state is instead held until
//! it is a high quantile of the backward delays old and given to the
//! predictor in sample order, reordered ones included: only those that come
//! after their hold are counted as reordered. Each state's
//! applied-command feedback tells the predictor what really acted. With the
//! chapter-5 predictor and fixed gains, the playout delay is capped at the
//! certified bound `k_max (tau_f + tau_b) < pi/2` (for the rigid-body model;
//! see `certify`), policy: cap and report, never fly uncertified;
//! `gains = "auto"` retunes instead.
//!
//! Safety (issue 13): every command carries this station's identity
//! (`identity`), by which a vehicle grants one ground control at a time.
//! The station arms a vehicle only when asked (`arm`, or a pilot's Arm
//! request), and takes control from another ground only when asked
//! (`takeover`); each request is repeated until the vehicle's state shows
//! it done. A pilot's setpoint outside the vehicle's geofence is refused.

use crate::certify::{certify, k_tau_limit, Certificate, Prop52Bounds};
use crate::clock_sync::{ClockSync, ClockSyncConfig};
use crate::controller_config::{build_controller, ControllerConfig};
use crate::controllers::backstepping::AttitudeModel;
use crate::controllers::{Controller, ModelEstimate, ReferenceSample};
use crate::error::{non_negative, positive, ConfigError};
use crate::gcs_config::GcsConfig;
use crate::measurement_hold::{MeasurementHold, MeasurementHoldConfig};
use crate::playout::{DelayHistogram, PlayoutConfig, PlayoutDelay};
use crate::predictors::{build_predictor, Acting, Ch5Model, Ch5PredictorConfig, Predictor, PredictorConfig};
use crate::reference::{HoverReference, ReferenceConfig, Waypoint, WaypointsReference};
use crate::ros2::Ros2Config;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, VecDeque};
use teleop_model::frames::GRAVITY_M_S2;
use teleop_model::{IdleHold, RigidBodyState, Wrench};
pub use teleop_protocol::GroundCounters;
use teleop_protocol::{
    Capabilities, Command, CommandMode, EarlierCommand, GroundId, NominalParams, PilotRequest, Ping, Pong,
    SeqWindow, Setpoint, State, Time, VehicleId, VehicleInfo, VehicleMode, VehicleToGround, WindowVerdict,
    EARLIER_COMMANDS,
};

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
    /// Interval between pings to each vehicle once its clock is synced [s].
    /// Default 0.2: five exchanges a second give the clock estimate's
    /// averaging (`clock_sync.low_rtt_fraction`) 12 of a 10 s window's 50
    /// to average (under 30 ms normal jitter each way: about 6 ms offset
    /// error against 21 ms from one). (At 0.1 s, ch5-regulation with 20 ms
    /// pareto-normal jitter ended 0.16 m off target, unexplained.)
    pub ping_interval_s: f64,
    /// Interval between pings while a vehicle's clock is not synced yet
    /// (fewer than `clock_sync.min_samples` pongs used) [s]. Default 0.02:
    /// with `wait_for_clock_estimate` nothing flies before the first pong,
    /// so a lost or slow first exchange (a new zenoh route) must cost 20 ms,
    /// not a whole `ping_interval_s`; the burst also gives the minimum-RTT
    /// filter several exchanges to choose from at once.
    pub sync_ping_interval_s: f64,
    /// Send no command before the first pong gives a clock estimate and,
    /// with an adaptive playout delay, before the pings' one-way delays have
    /// given it `playout.min_samples` samples (a command stamped on a delay
    /// nobody measured is late on a link slower than configured). Pings go
    /// at `sync_ping_interval_s` until both hold. Default true (set false
    /// only when both clocks are known to agree).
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
    /// Adaptive playout delay (`[ground.playout]`); it starts at
    /// `forward_delay_nominal_s`.
    pub playout: PlayoutConfig,
    /// Hold each state until it is a high quantile of the measured backward
    /// delays old before the predictor gets it, so the prediction's horizon
    /// stays constant under backward jitter (`[ground.measurement_hold]`,
    /// see `measurement_hold`). Off by default.
    pub measurement_hold: MeasurementHoldConfig,
    /// This station's identity in its commands (the vehicles' control
    /// lease). Default 0: a random one per start in the live runtime
    /// (`teleop ground`), 1 in lockstep.
    pub identity: GroundId,
    /// Arm every vehicle when it is ready to fly (clock and delays
    /// measured), once per attach. Default false: a vehicle that starts
    /// disarmed stays so until asked (`teleop ground --arm`, or the pilot).
    pub arm: bool,
    /// Take control of every vehicle from whichever ground holds it, once
    /// per attach. Default false.
    pub takeover: bool,
    /// Most vehicles attached at once. Past it an info naming a new
    /// vehicle is refused and counted ([`StationCore::attaches_refused`]),
    /// at the cost of a lookup: a flood of infos (with `--insecure`, from
    /// anyone) cannot grow the station without bound. Default 1024.
    pub max_vehicles: usize,
    /// The MAVLink GCS endpoint (QGroundControl); off by default.
    pub gcs: GcsConfig,
    /// ROS 2 topics over zenoh (odometry, reference, setpoints); off by default.
    pub ros2: Ros2Config,
}

impl Default for GroundConfig {
    fn default() -> Self {
        GroundConfig {
            control_rate_hz: 500.0,
            forward_delay_nominal_s: 0.1,
            backward_delay_nominal_s: 0.1,
            ping_interval_s: 0.2,
            sync_ping_interval_s: 0.02,
            wait_for_clock_estimate: true,
            require_certified_gains: true,
            prop52_rate_bound_rad_s: 2.0,
            prop52_thrust_bound_ratio: 2.0,
            predictor: PredictorConfig::default(),
            controller: ControllerConfig::default(),
            reference: ReferenceConfig::default(),
            clock_sync: ClockSyncConfig::default(),
            playout: PlayoutConfig::default(),
            measurement_hold: MeasurementHoldConfig::default(),
            identity: 0,
            arm: false,
            takeover: false,
            max_vehicles: 1024,
            gcs: GcsConfig::default(),
            ros2: Ros2Config::default(),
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
        self.clock_sync.validate().map_err(|e| e.within("clock_sync"))?;
        if self.max_vehicles == 0 {
            return Err(ConfigError::invalid("max_vehicles", "must be at least 1".to_string()));
        }
        self.gcs.validate().map_err(|e| e.within("gcs"))?;
        self.ros2.validate().map_err(|e| e.within("ros2"))?;
        self.measurement_hold.validate().map_err(|e| e.within("measurement_hold"))?;
        if self.measurement_hold.enabled && matches!(self.predictor, PredictorConfig::Ch5(_)) {
            return Err(ConfigError::invalid(
                "measurement_hold.enabled",
                "is for the replay predictor: the chapter-5 predictor and its certificate take the nominal \
                 backward delay as the measurements' age (turn the hold off, or use predictor kind = \"replay\")",
            ));
        }
        self.playout.validate().map_err(|e| e.within("playout"))
    }

    fn total_delay_s(&self) -> f64 {
        self.forward_delay_nominal_s + self.backward_delay_nominal_s
    }
}

/// What the station sends to a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
// Commands are nearly every item (one per control period, pings once a
// second): boxing them would allocate per command to save bytes on pings.
#[allow(clippy::large_enum_variant)]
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
    /// The playout delay is held at the chapter-5 certified bound (SPEC
    /// section 3): commands may arrive late.
    pub playout_capped: bool,
    /// Entries into that state so far (the vehicle's `playout_cap_events`).
    pub playout_cap_events: u64,
}

/// A command sent, kept to match the vehicle's feedback against.
#[derive(Debug, Clone, Copy)]
struct SentCommand {
    seq: u64,
    issue_time_ground: Time,
    apply_at_vehicle: Time,
    wrench: Wrench,
}

/// Most sent commands remembered per vehicle (20 s at 500 Hz): feedback
/// about older ones is not matched.
const SENT_MEMORY: usize = 10_000;
/// Playout changes smaller than this are not passed on to the predictor
/// and the certificate (they would retune every tick during a rise).
const DELAY_RETUNE_STEP: Time = Time::from_millis(2);
/// How fast a step of the clock estimate is slewed into the mapping the
/// station uses (s per s): apply times on the vehicle clock then never jump
/// back, and the predictor's time base moves by 1 ms per 100 ms at most.
const CLOCK_SLEW_RATE: f64 = 0.01;
/// Arm, takeover and disarm requests are repeated this often until the
/// vehicle's state shows them done (one may be lost).
const REQUEST_RETRY: Time = Time::from_millis(100);
/// The station's identity in lockstep when none is configured.
pub const LOCKSTEP_GROUND_ID: GroundId = 1;
/// The cap keeps `k_max tau` this far inside `pi/2`.
const CERTIFIED_CAP_FRACTION: f64 = 0.95;

/// The playout delay over a run, for metrics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlayoutSummary {
    pub start: Time,
    pub current: Time,
    pub max: Time,
    /// The chapter-5 certificate holds it below what the delays ask for.
    pub capped: bool,
}

struct VehicleSlot {
    info: VehicleInfo,
    reference: ReferenceConfig,
    predictor: Box<dyn Predictor>,
    controller: Box<dyn Controller>,
    clock: ClockSync,
    certificate: Option<Certificate>,
    states_seen: SeqWindow,
    /// Commands whose arrival was already measured.
    arrivals_measured: SeqWindow,
    sent: VecDeque<SentCommand>,
    playout: PlayoutDelay,
    /// The forward delay last passed to the predictor and the certificate.
    told_forward_delay: Time,
    last_apply_at_ground: Option<Time>,
    last_apply_at_vehicle: Option<Time>,
    forward_delays: DelayHistogram,
    backward_delays: DelayHistogram,
    last_setpoint_seq: Option<u64>,
    latest: Option<(State, Time)>,
    /// The latest measurement has not reached the predictor yet.
    latest_pending: bool,
    /// With `measurement_hold`: the states waiting to reach the predictor.
    hold: Option<MeasurementHold>,
    /// The last measurement the predictor was given, and its sample time
    /// (ground clock).
    fed: Option<(State, Time)>,
    next_tick: Time,
    next_ping: Time,
    ping_seq: u64,
    command_seq: u64,
    record: Option<TickRecord>,
    stats: GroundCounters,
    playout_was_capped: bool,
    /// Added to the clock estimate's offset; slewed to zero (see `slew_clock`).
    clock_correction: Time,
    last_slew: Option<Time>,
    /// Requests to repeat until done, and when one was last sent.
    wants: Wants,
    last_request: Option<Time>,
}

/// What the station still asks of one vehicle.
#[derive(Debug, Clone, Copy, Default)]
struct Wants {
    takeover: bool,
    arm: bool,
    disarm: bool,
    /// Descending to land: disarm once measured at touchdown.
    land: bool,
}

impl Wants {
    /// The latest of arm and disarm wins.
    fn arm(&mut self) {
        self.arm = true;
        self.disarm = false;
    }

    fn disarm(&mut self) {
        self.disarm = true;
        self.arm = false;
        self.land = false;
    }
}

/// Why a setpoint was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SetpointRefused {
    #[error("no vehicle {0} is attached")]
    UnknownVehicle(VehicleId),
    #[error("setpoint {0:?} is not finite")]
    NotFinite([f64; 3]),
    #[error("setpoint {position_m:?} m is outside vehicle {id}'s geofence")]
    OutsideGeofence { id: VehicleId, position_m: [f64; 3] },
}

/// The ground station core for many vehicles. Time comes in as arguments.
pub struct StationCore {
    config: GroundConfig,
    start_ground: Time,
    period: Time,
    forward_delay: Time,
    backward_delay: Time,
    ping_interval: Time,
    sync_ping_interval: Time,
    vehicles: BTreeMap<VehicleId, VehicleSlot>,
    /// The earliest `next_tick` or `next_ping` of any slot (`Time::MAX`
    /// with none), kept by attach, detach and tick, the only places either
    /// is written: [`StationCore::next_tick_time`] is asked every instant,
    /// and a fleet's slots (kilobytes each) are not in cache.
    next_due: Time,
    /// References for vehicles an info attaches later
    /// ([`StationCore::set_reference`]); others fly `config.reference`.
    references: BTreeMap<VehicleId, ReferenceConfig>,
    rejected_infos: u64,
    /// New vehicles refused with `max_vehicles` attached.
    attaches_refused: u64,
    ground_id: GroundId,
}

/// Height at or below which a landing vehicle is disarmed [m]: touchdown on
/// the ground plane (z = 0), with room for the sensor's noise.
pub const LAND_DISARM_HEIGHT_M: f64 = 0.05;

/// Mean descent rate of a landing [m/s]: the descent is one minimum-jerk
/// segment from where the landing starts to the ground plane, so it leaves
/// at rest and touches down at rest (peak 1.875 times this). A step to the
/// ground instead tilts the vehicle through the transient and it touches
/// down moving sideways (0.3 m off its spot through a 20 ms link).
pub const LAND_MEAN_DESCENT_RATE_M_S: f64 = 0.5;

/// Shortest descent of a landing [s], for one that starts near the ground.
pub const LAND_MIN_DESCENT_S: f64 = 1.0;

/// A landing that starts at `start_s` (seconds since the scenario start)
/// from `from_m`: one minimum-jerk segment straight down to the ground plane
/// at [`LAND_MEAN_DESCENT_RATE_M_S`], heading kept.
pub fn land_descent(start_s: f64, from_m: [f64; 3], yaw_rad: f64) -> ReferenceConfig {
    let height_m = from_m[2].max(0.0);
    let duration_s = (height_m / LAND_MEAN_DESCENT_RATE_M_S).max(LAND_MIN_DESCENT_S);
    let start_s = if start_s.is_finite() { start_s.max(0.0) } else { 0.0 };
    ReferenceConfig::Waypoints(WaypointsReference {
        waypoints: vec![
            Waypoint { time_s: start_s, position_m: from_m, yaw_rad },
            Waypoint { time_s: start_s + duration_s, position_m: [from_m[0], from_m[1], 0.0], yaw_rad },
        ],
    })
}

/// The vehicle's idle law, as its info says.
fn idle_hold_of(info: &VehicleInfo) -> IdleHold {
    if info.capabilities.has(Capabilities::IDLE_HOLDS_LEVEL) {
        IdleHold::HoldLevel
    } else {
        IdleHold::HoverWrench
    }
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
            let limit = k_tau_limit(c.model);
            if let Some((i, k)) = gains.k.iter().enumerate().find(|(_, &k)| k * tau >= limit) {
                let bound = match c.model {
                    Ch5Model::RigidBody => "the exact delay bound k tau < pi/2".to_string(),
                    Ch5Model::Thesis => format!(
                        "k tau < {limit}, the margin certified for predictor.model = \"thesis\" (its small-angle \
                         model's error against a rigid body; \"rigid_body\" is certified to pi/2)"
                    ),
                };
                return Err(ConfigError::Uncertified(format!(
                    "predictor.gains.k[{i}] = {k} breaks {bound} at tau = {tau} s (tau_max = {:.4} s); lower \
                     the gains or use gains = \"auto\"",
                    limit / k
                )));
            }
            // (5.6) as written predicts the response of (1.3) to the
            // commanded torques; only the thesis's backstepping computes
            // its torques for (1.3). Against a controller that computes them
            // for the rigid body the prediction drifts: ch5-regulation
            // diverges at 0.1 s each way (measured).
            let thesis_controller = matches!(
                &config.controller,
                ControllerConfig::Backstepping(b) if b.model == AttitudeModel::Thesis
            );
            if c.model == Ch5Model::Thesis && !thesis_controller {
                return Err(ConfigError::Uncertified(
                    "predictor.model = \"thesis\" is certified only with controller kind = \"backstepping\" \
                     and model = \"thesis\" (its small-angle prediction drifts against torques computed for \
                     the rigid body); use predictor.model = \"rigid_body\""
                        .to_string(),
                ));
            }
        }
        Ok(StationCore {
            config: config.clone(),
            start_ground,
            period: Time::from_secs_f64(1.0 / config.control_rate_hz).max(Time::from_nanos(1)),
            forward_delay: Time::from_secs_f64(config.forward_delay_nominal_s),
            backward_delay: Time::from_secs_f64(config.backward_delay_nominal_s),
            ping_interval: Time::from_secs_f64(config.ping_interval_s).max(Time::from_nanos(1)),
            sync_ping_interval: Time::from_secs_f64(config.sync_ping_interval_s).max(Time::from_nanos(1)),
            vehicles: BTreeMap::new(),
            next_due: Time::MAX,
            references: BTreeMap::new(),
            rejected_infos: 0,
            attaches_refused: 0,
            ground_id: if config.identity == 0 { LOCKSTEP_GROUND_ID } else { config.identity },
        })
    }

    pub fn config(&self) -> &GroundConfig {
        &self.config
    }

    /// This station's identity in its commands.
    pub fn ground_id(&self) -> GroundId {
        self.ground_id
    }

    /// Asks for vehicle `id` to be armed (repeated until its state shows it
    /// armed; refused by the vehicle while another ground holds control).
    pub fn request_arm(&mut self, id: VehicleId) {
        if let Some(slot) = self.vehicles.get_mut(&id) {
            slot.wants.arm();
        }
    }

    /// Asks for vehicle `id` to be disarmed now (repeated until done).
    pub fn request_disarm(&mut self, id: VehicleId) {
        if let Some(slot) = self.vehicles.get_mut(&id) {
            slot.wants.disarm();
        }
    }

    /// Asks to take control of vehicle `id` from whichever ground holds it.
    pub fn request_takeover(&mut self, id: VehicleId) {
        if let Some(slot) = self.vehicles.get_mut(&id) {
            slot.wants.takeover = true;
        }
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
        } else if self.vehicles.len() >= self.config.max_vehicles {
            self.attaches_refused += 1;
            return;
        }
        let cfg = &self.config;
        let (tau_f, tau_b) = (cfg.forward_delay_nominal_s, cfg.backward_delay_nominal_s);
        let certificate = match &cfg.predictor {
            PredictorConfig::Ch5(c) => Some(ch5_certificate(cfg, c, tau_f, tau_b, &info.nominal)),
            _ => None,
        };
        let mut playout =
            PlayoutDelay::new(&cfg.playout, self.forward_delay).with_control_period(self.period);
        playout.set_cap(certified_forward_cap(cfg, tau_b));
        let slot = VehicleSlot {
            info: *info,
            reference,
            predictor: build_predictor(&cfg.predictor, &info.nominal, idle_hold_of(info), tau_f, tau_b),
            controller: build_controller(&cfg.controller, &info.nominal),
            clock: ClockSync::new(&cfg.clock_sync),
            certificate,
            states_seen: SeqWindow::new(),
            arrivals_measured: SeqWindow::new(),
            sent: VecDeque::new(),
            playout,
            told_forward_delay: self.forward_delay,
            last_apply_at_ground: None,
            last_apply_at_vehicle: None,
            forward_delays: DelayHistogram::default(),
            backward_delays: DelayHistogram::default(),
            last_setpoint_seq: None,
            latest: None,
            latest_pending: false,
            hold: cfg
                .measurement_hold
                .enabled
                .then(|| MeasurementHold::new(&cfg.measurement_hold, self.backward_delay)),
            fed: None,
            next_tick: now_ground,
            next_ping: now_ground,
            ping_seq: 0,
            command_seq: 0,
            record: None,
            stats: GroundCounters::default(),
            playout_was_capped: false,
            clock_correction: Time::ZERO,
            last_slew: None,
            wants: Wants { takeover: cfg.takeover, arm: cfg.arm, disarm: false, land: false },
            last_request: None,
        };
        self.vehicles.insert(info.id, slot);
        self.next_due = self.earliest_due();
    }

    pub fn detach(&mut self, id: VehicleId) {
        self.vehicles.remove(&id);
        self.next_due = self.earliest_due();
    }

    fn earliest_due(&self) -> Time {
        self.vehicles.values().map(|s| s.next_tick.min(s.next_ping)).min().unwrap_or(Time::MAX)
    }

    /// Attached vehicles, in id order.
    pub fn vehicle_ids(&self) -> Vec<VehicleId> {
        self.vehicles.keys().copied().collect()
    }

    /// Infos refused by `attach` since start.
    pub fn rejected_infos(&self) -> u64 {
        self.rejected_infos
    }

    /// Infos naming a new vehicle refused since start because
    /// `max_vehicles` were attached.
    pub fn attaches_refused(&self) -> u64 {
        self.attaches_refused
    }

    /// The reference vehicle `id` flies when an info attaches it
    /// ([`StationCore::on_message`]); without one it flies `config.reference`.
    pub fn set_reference(&mut self, id: VehicleId, reference: ReferenceConfig) {
        self.references.insert(id, reference);
    }

    /// Everything a vehicle sends, handled in one place (every runtime calls
    /// this; `id` is the envelope's vehicle id). A state or a pong goes to
    /// [`StationCore::on_state`] or [`StationCore::on_pong`]. An info
    /// attaches a vehicle not attached yet, with the reference set for it
    /// ([`StationCore::set_reference`]) or `config.reference`; it is refused
    /// and counted ([`StationCore::rejected_infos`]) when it names another
    /// vehicle than its envelope, and ignored when the vehicle is attached
    /// (vehicles repeat their info every second). True when the message
    /// attached a vehicle (a live node then declares its publishers).
    pub fn on_message(&mut self, now_ground: Time, id: VehicleId, message: &VehicleToGround) -> bool {
        match message {
            VehicleToGround::State(state) => {
                self.on_state(now_ground, id, state);
                false
            }
            VehicleToGround::Pong(pong) => {
                self.on_pong(now_ground, id, pong);
                false
            }
            VehicleToGround::Info(info) => {
                if info.id != id {
                    self.rejected_infos += 1;
                    return false;
                }
                if self.vehicles.contains_key(&id) {
                    return false;
                }
                let reference =
                    self.references.get(&id).cloned().unwrap_or_else(|| self.config.reference.clone());
                self.attach_with_reference(now_ground, info, reference);
                self.vehicles.contains_key(&id)
            }
        }
    }

    /// A state packet from vehicle `id`, received at `now_ground`. The
    /// newest sequence wins; older ones (reordered) and repeats are counted,
    /// and every non-duplicate one is measured (its backward delay, and the
    /// forward delay of the command it reports as last arrived).
    pub fn on_state(&mut self, now_ground: Time, id: VehicleId, state: &State) {
        let wait = self.config.wait_for_clock_estimate;
        let lead_max = sample_lead_max(&self.config);
        let Some(slot) = self.vehicles.get_mut(&id) else { return };
        slot.stats.states_received += 1;
        let body = RigidBodyState::from_wire(state);
        // The mapping to the ground clock is trusted once estimated (or when
        // the clocks are said to agree); until then the check waits for the pong.
        let mapped = slot.clock.has_estimate() || !wait;
        let sampled_after_receipt = mapped
            && slot.ground_from_vehicle(state.sample_time_vehicle) > now_ground.saturating_add(lead_max);
        if !body.is_finite() || sampled_after_receipt {
            slot.stats.states_rejected += 1;
            return;
        }
        let newest = match slot.states_seen.check(state.seq) {
            WindowVerdict::Newest { .. } => true,
            WindowVerdict::TooFarAhead => {
                slot.stats.states_rejected += 1;
                return;
            }
            WindowVerdict::Reordered | WindowVerdict::TooOld => false,
            WindowVerdict::Duplicate => {
                slot.stats.states_duplicate += 1;
                return;
            }
        };
        slot.measure_delays(now_ground, state);
        // Held, a reordered state is used unless one sampled after it has
        // already reached the predictor; otherwise only the newest is.
        let used = match slot.hold.as_mut() {
            Some(hold) => hold.push(*state),
            None => newest,
        };
        if !used {
            slot.stats.states_reordered += 1;
        }
        if !newest {
            return;
        }
        let sample_ground = slot.ground_from_vehicle(state.sample_time_vehicle);
        slot.latest = Some((*state, sample_ground));
        slot.latest_pending = slot.hold.is_none();
        let ground_id = self.ground_id;
        if state.lease_ground_id != 0 && state.lease_ground_id != ground_id {
            if slot.stats.states_not_in_control == 0 {
                tracing::warn!(
                    vehicle = id,
                    holder = state.lease_ground_id,
                    this_ground = ground_id,
                    "another ground controls this vehicle: its commands are refused (takeover to take control)"
                );
            }
            slot.stats.states_not_in_control += 1;
        }
        // Requests are done when the vehicle's state shows them.
        let w = &mut slot.wants;
        w.takeover &= state.lease_ground_id != ground_id;
        w.arm &= state.mode == VehicleMode::Disarmed;
        w.disarm &= state.mode != VehicleMode::Disarmed;
        if w.land && state.mode != VehicleMode::Disarmed && state.position_m[2] <= LAND_DISARM_HEIGHT_M {
            w.disarm();
        }
        if slot.latest_pending && (!wait || slot.clock.has_estimate()) {
            slot.feed_latest(now_ground);
        }
    }

    /// A pong from vehicle `id`, received at `now_ground`.
    pub fn on_pong(&mut self, now_ground: Time, id: VehicleId, pong: &Pong) {
        let lead_max = sample_lead_max(&self.config);
        let Some(slot) = self.vehicles.get_mut(&id) else { return };
        slot.stats.pongs_received += 1;
        let first = !slot.clock.has_estimate();
        let before = slot.clock.offset_at(now_ground);
        // A pong answers a ping of ours: none was numbered above the last.
        if pong.seq > slot.ping_seq || !slot.clock.on_pong(now_ground, pong) {
            slot.stats.pongs_rejected += 1;
            return;
        }
        let after = slot.clock.offset_at(now_ground);
        // A ping crossed the forward link like a command: its one-way delay
        // is a forward-delay sample, available before any command flies.
        let ping_forward = slot.ground_from_vehicle(pong.received_vehicle).saturating_sub(pong.sent_ground);
        slot.playout.on_forward_delay(ping_forward);
        if first {
            // The first estimate steps the mapping: what was mapped with
            // the zero guess moves with it.
            slot.shift_vehicle_instants(before - after);
        } else {
            // Later ones are slewed in (see `slew_clock`): the mapping stays
            // continuous, so apply times on the vehicle clock never jump back.
            slot.clock_correction += before - after;
        }
        if first {
            // States held before the mapping was known: refuse those now
            // known to be sampled after their receipt.
            let limit_vehicle = slot.vehicle_from_ground(now_ground.saturating_add(lead_max));
            if let Some(hold) = slot.hold.as_mut() {
                slot.stats.states_rejected += hold.drop_sampled_after(limit_vehicle) as u64;
            }
        }
        if slot.latest_pending {
            if let Some((state, _)) = slot.latest {
                let sample_ground = slot.ground_from_vehicle(state.sample_time_vehicle);
                if sample_ground > now_ground.saturating_add(lead_max) {
                    // Sampled after its receipt on the clock now known: refused.
                    slot.latest = None;
                    slot.latest_pending = false;
                    slot.stats.states_rejected += 1;
                    return;
                }
                slot.latest = Some((state, sample_ground));
                slot.feed_latest(now_ground);
            }
        }
    }

    /// Pilot override: vehicle `id` switches to hover at the setpoint (a
    /// land request: to a descent from it, [`land_descent`]), and the
    /// pilot's request (arm, disarm) is passed on. Older setpoints are
    /// ignored; non-finite ones and those outside the vehicle's geofence are
    /// refused (counted, and the error says why).
    pub fn set_setpoint(
        &mut self,
        now_ground: Time,
        id: VehicleId,
        setpoint: &Setpoint,
    ) -> Result<(), SetpointRefused> {
        let Some(slot) = self.vehicles.get_mut(&id) else { return Err(SetpointRefused::UnknownVehicle(id)) };
        if slot.last_setpoint_seq.is_some_and(|s| setpoint.seq <= s) {
            return Ok(());
        }
        self.apply_setpoint(now_ground, id, setpoint)?;
        if let Some(slot) = self.vehicles.get_mut(&id) {
            slot.last_setpoint_seq = Some(setpoint.seq);
        }
        Ok(())
    }

    /// [`StationCore::set_setpoint`] without its ordering by `seq`, for a
    /// source whose requests arrive in order (the MAVLink GCS link).
    /// `now_ground` is when it arrived: a landing's descent starts then.
    pub fn apply_setpoint(
        &mut self,
        now_ground: Time,
        id: VehicleId,
        setpoint: &Setpoint,
    ) -> Result<(), SetpointRefused> {
        let now_s = (now_ground - self.start_ground).as_secs_f64();
        let Some(slot) = self.vehicles.get_mut(&id) else { return Err(SetpointRefused::UnknownVehicle(id)) };
        if !setpoint.position_m.iter().all(|v| v.is_finite()) || !setpoint.yaw_rad.is_finite() {
            slot.stats.setpoints_refused += 1;
            return Err(SetpointRefused::NotFinite(setpoint.position_m));
        }
        if !slot.info.geofence.contains(setpoint.position_m) {
            slot.stats.setpoints_refused += 1;
            return Err(SetpointRefused::OutsideGeofence { id, position_m: setpoint.position_m });
        }
        let hover = ReferenceConfig::Hover(HoverReference {
            position_m: setpoint.position_m,
            yaw_rad: setpoint.yaw_rad,
        });
        slot.reference = match setpoint.request {
            PilotRequest::None => {
                slot.wants.land = false;
                hover
            }
            PilotRequest::Arm => {
                slot.wants.arm();
                hover
            }
            PilotRequest::Disarm => {
                slot.wants.disarm();
                hover
            }
            PilotRequest::Land => {
                // Straight down from the setpoint to the ground plane
                // (z = 0), then disarmed at touchdown.
                slot.wants.land = true;
                land_descent(now_s, setpoint.position_m, setpoint.yaw_rad)
            }
        };
        slot.stats.setpoints_applied += 1;
        Ok(())
    }

    /// Run every vehicle whose control period (or ping) is due; returns what
    /// to send, in vehicle-id order.
    pub fn tick(&mut self, now_ground: Time) -> Vec<(VehicleId, Outgoing)> {
        let mut out = Vec::new();
        let wait = self.config.wait_for_clock_estimate;
        let mut next_due = Time::MAX;
        for (&id, slot) in self.vehicles.iter_mut() {
            if now_ground >= slot.next_ping {
                slot.ping_seq += 1;
                out.push((id, Outgoing::Ping(Ping { seq: slot.ping_seq, sent_ground: now_ground })));
                slot.stats.pings_sent += 1;
                let interval = if slot.clock.is_synced() && slot.playout.has_estimate() {
                    self.ping_interval
                } else {
                    self.sync_ping_interval
                };
                slot.next_ping += interval;
                if slot.next_ping <= now_ground {
                    slot.next_ping = now_ground + interval;
                }
            }
            if now_ground < slot.next_tick {
                next_due = next_due.min(slot.next_tick.min(slot.next_ping));
                continue;
            }
            slot.next_tick += self.period;
            if slot.next_tick <= now_ground {
                slot.next_tick = now_ground + self.period;
            }
            next_due = next_due.min(slot.next_tick.min(slot.next_ping));
            if !wait || slot.clock.has_estimate() {
                slot.release_held(now_ground);
            }
            let ready = slot.fed.is_some()
                && !slot.latest_pending
                && (!wait || (slot.clock.has_estimate() && slot.playout.has_estimate()));
            let Some((measurement, sample_ground)) = slot.fed.filter(|_| ready) else {
                slot.stats.ticks_without_command += 1;
                continue;
            };
            if let Some(request) = slot.due_request(now_ground) {
                slot.command_seq += 1;
                slot.stats.requests_sent += 1;
                out.push((
                    id,
                    Outgoing::Command(Command {
                        seq: slot.command_seq,
                        issue_time_ground: now_ground,
                        ground_id: self.ground_id,
                        apply_at_vehicle: slot.last_apply_at_vehicle.unwrap_or_default(),
                        thrust_n: 0.0,
                        torque_body_nm: [0.0; 3],
                        mode: request,
                        earlier: Default::default(),
                    }),
                ));
                if request == CommandMode::Disarm {
                    continue;
                }
            }
            slot.slew_clock(now_ground);
            let forward_delay = slot.playout.advance(now_ground);
            slot.follow_playout(&self.config, forward_delay, self.backward_delay);
            // Apply times never go backwards, on either clock (a clock
            // estimate that moves must not reorder the vehicle's buffer).
            // On the vehicle's step grid (commands act from the first step
            // at or after their apply time): the plan is then what acts.
            let grid = slot.grid();
            let mut apply_at_vehicle = slot.vehicle_from_ground(now_ground + forward_delay);
            if let Some((step, phase)) = grid {
                apply_at_vehicle = align_up(apply_at_vehicle, step, phase);
            }
            if let Some(last) = slot.last_apply_at_vehicle.filter(|l| apply_at_vehicle <= *l) {
                apply_at_vehicle = last + grid.map_or(Time(1), |(step, _)| step);
            }
            let mut apply_at_ground = slot.ground_from_vehicle(apply_at_vehicle);
            if let Some(last) = slot.last_apply_at_ground.filter(|l| apply_at_ground <= *l) {
                apply_at_ground = last + Time(1);
            }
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
            if let Some(estimate) = slot.controller.model_estimate().filter(ModelEstimate::is_usable) {
                slot.predictor.on_model_estimate(now_ground, &estimate);
            }
            slot.last_apply_at_ground = Some(apply_at_ground);
            slot.last_apply_at_vehicle = Some(apply_at_vehicle);
            slot.command_seq += 1;
            if slot.sent.len() == SENT_MEMORY {
                slot.sent.pop_front();
            }
            slot.sent.push_back(SentCommand {
                seq: slot.command_seq,
                issue_time_ground: now_ground,
                apply_at_vehicle,
                wrench,
            });
            let mut earlier = [EarlierCommand::default(); EARLIER_COMMANDS];
            for (slot_earlier, sent) in earlier.iter_mut().zip(slot.sent.iter().rev().skip(1)) {
                *slot_earlier = EarlierCommand {
                    seq: sent.seq,
                    apply_at_vehicle: sent.apply_at_vehicle,
                    thrust_n: sent.wrench.thrust_n,
                    torque_body_nm: sent.wrench.torque_body_nm.into(),
                };
            }
            let command = Command {
                earlier,
                seq: slot.command_seq,
                issue_time_ground: now_ground,
                apply_at_vehicle,
                thrust_n: wrench.thrust_n,
                torque_body_nm: wrench.torque_body_nm.into(),
                mode: CommandMode::Fly,
                ground_id: self.ground_id,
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
                playout_capped: slot.playout.capped(),
                playout_cap_events: slot.stats.playout_cap_events,
            });
            out.push((id, Outgoing::Command(command)));
        }
        self.next_due = next_due;
        out
    }

    /// The earliest time a `tick` has something to do (`Time::MAX` with no
    /// vehicle attached).
    pub fn next_tick_time(&self) -> Time {
        debug_assert_eq!(self.next_due, self.earliest_due());
        self.next_due
    }

    /// The newest state measured from vehicle `id` and its sample time
    /// on the ground clock (what a GCS is shown).
    pub fn latest_state(&self, id: VehicleId) -> Option<(&State, Time)> {
        self.vehicles.get(&id)?.latest.as_ref().map(|(s, t)| (s, *t))
    }

    /// Whether vehicle `id` is landing on a pilot's request (it disarms at touchdown).
    pub fn landing(&self, id: VehicleId) -> bool {
        self.vehicles.get(&id).is_some_and(|s| s.wants.land)
    }

    pub fn last_record(&self, id: VehicleId) -> Option<&TickRecord> {
        self.vehicles.get(&id).and_then(|s| s.record.as_ref())
    }

    pub fn vehicle_stats(&self, id: VehicleId) -> Option<GroundCounters> {
        self.vehicles.get(&id).map(|s| s.stats)
    }

    /// The chapter-5 certificate computed at attach (ch5 predictor only).
    pub fn certificate(&self, id: VehicleId) -> Option<&Certificate> {
        self.vehicles.get(&id).and_then(|s| s.certificate.as_ref())
    }

    pub fn clock(&self, id: VehicleId) -> Option<&ClockSync> {
        self.vehicles.get(&id).map(|s| &s.clock)
    }

    /// The playout delay of vehicle `id`: where it started, is and peaked.
    pub fn playout(&self, id: VehicleId) -> Option<PlayoutSummary> {
        self.vehicles.get(&id).map(|s| PlayoutSummary {
            start: s.playout.start(),
            current: s.playout.current(),
            max: s.playout.max(),
            capped: s.playout.capped(),
        })
    }

    /// Measured one-way delays of vehicle `id`: forward (command issue to
    /// arrival) and backward (state sample to receipt), ground clock.
    pub fn delay_histograms(&self, id: VehicleId) -> Option<(&DelayHistogram, &DelayHistogram)> {
        self.vehicles.get(&id).map(|s| (&s.forward_delays, &s.backward_delays))
    }

    /// The reference vehicle `id` currently follows.
    pub fn reference(&self, id: VehicleId) -> Option<&ReferenceConfig> {
        self.vehicles.get(&id).map(|s| &s.reference)
    }
}

/// How long after its receipt (ground clock) a state's sample time may be
/// before it is refused: one minute, or the longest round trip the clock
/// sync accepts if longer, far beyond the mapping's error (at most half a
/// round trip). A sample time from the future is absurd (`i64::MAX`, say),
/// and the predictors only take samples newer than their latest: as the
/// newest it would freeze the measurement stream for good.
fn sample_lead_max(config: &GroundConfig) -> Time {
    Time::from_secs_f64(config.clock_sync.max_rtt_s).max(Time::from_millis(60_000))
}

/// The largest forward delay the chapter-5 predictor's fixed gains are
/// certified for with the nominal backward delay (`None`: no such bound,
/// because another predictor runs, gains are automatic or certification is
/// off).
fn certified_forward_cap(config: &GroundConfig, backward_delay_s: f64) -> Option<Time> {
    let PredictorConfig::Ch5(c) = &config.predictor else { return None };
    if !config.require_certified_gains
        || matches!(
            c.gains,
            crate::predictors::Ch5GainsSetting::Keyword(crate::predictors::Ch5GainsKeyword::Auto)
        )
    {
        return None;
    }
    let gains = c.gains.resolve(config.total_delay_s());
    let k_max = gains.k.iter().copied().fold(0.0, f64::max);
    (k_max > 0.0).then(|| {
        Time::from_secs_f64(
            (CERTIFIED_CAP_FRACTION * k_tau_limit(c.model) / k_max - backward_delay_s).max(0.0),
        )
    })
}

/// The chapter-5 certificate for `predictor` at these delays.
fn ch5_certificate(
    config: &GroundConfig,
    predictor: &Ch5PredictorConfig,
    forward_delay_s: f64,
    backward_delay_s: f64,
    nominal: &NominalParams,
) -> Certificate {
    certify(
        &predictor.gains.resolve(forward_delay_s + backward_delay_s),
        predictor.model,
        forward_delay_s,
        backward_delay_s,
        nominal,
        &Prop52Bounds {
            rate_bound_rad_s: config.prop52_rate_bound_rad_s,
            thrust_bound_n: config.prop52_thrust_bound_ratio * nominal.mass_kg * GRAVITY_M_S2,
            q: 1.0,
        },
    )
}

/// The first instant at or after `t` on the grid `phase + k step`.
fn align_up(t: Time, step: Time, phase: Time) -> Time {
    let step_ns = step.as_nanos().max(1);
    let since = t.saturating_sub(phase).as_nanos();
    let k = since.div_euclid(step_ns) + i64::from(since.rem_euclid(step_ns) != 0);
    phase.saturating_add(Time::from_nanos(k.saturating_mul(step_ns)))
}

impl VehicleSlot {
    /// The vehicle's step grid `(step, phase)`: its step from its info, its
    /// phase from any state sample time (samples are taken on the grid).
    fn grid(&self) -> Option<(Time, Time)> {
        let step = self.info.plant_step;
        let (state, _) = self.latest?;
        (step > Time::ZERO).then(|| {
            (step, Time::from_nanos(state.sample_time_vehicle.as_nanos().rem_euclid(step.as_nanos())))
        })
    }

    /// The offset the station maps with: the clock estimate plus a
    /// correction that slews out the estimate's steps.
    fn offset_at(&self, t_ground: Time) -> Time {
        self.clock.offset_at(t_ground).saturating_add(self.clock_correction)
    }

    fn vehicle_from_ground(&self, t_ground: Time) -> Time {
        t_ground.saturating_add(self.offset_at(t_ground))
    }

    fn ground_from_vehicle(&self, t_vehicle: Time) -> Time {
        // One fixed-point pass: exact to drift^2.
        let guess = t_vehicle.saturating_sub(self.offset_at(t_vehicle));
        t_vehicle.saturating_sub(self.offset_at(guess))
    }

    /// Moves the mapping's correction toward zero at `CLOCK_SLEW_RATE`,
    /// shifting the predictor's vehicle-derived instants with it, so that
    /// measurements and the commands' apply times stay on one time base.
    fn slew_clock(&mut self, now_ground: Time) {
        let dt = self.last_slew.map_or(Time::ZERO, |t| now_ground.saturating_sub(t).max(Time::ZERO));
        self.last_slew = Some(now_ground);
        if self.clock_correction == Time::ZERO {
            return;
        }
        let step = Time::from_secs_f64(dt.as_secs_f64() * CLOCK_SLEW_RATE);
        let c = self.clock_correction;
        let next = if c > Time::ZERO { (c - step).max(Time::ZERO) } else { (c + step).min(Time::ZERO) };
        self.clock_correction = next;
        // A larger offset maps vehicle instants to earlier ground times.
        self.shift_vehicle_instants(c - next);
    }

    /// Vehicle-clock instants the predictor and the apply-time clamp hold
    /// (in ground time) move by `delta` because the mapping moved.
    fn shift_vehicle_instants(&mut self, delta: Time) {
        if delta == Time::ZERO {
            return;
        }
        self.predictor.on_clock_shift(delta);
        if let Some(t) = self.last_apply_at_ground.as_mut() {
            *t = t.saturating_add(delta);
        }
        if let Some((_, t)) = self.latest.as_mut() {
            *t = t.saturating_add(delta);
        }
        if let Some((_, t)) = self.fed.as_mut() {
            *t = t.saturating_add(delta);
        }
    }

    /// The request to send now, if one is wanted and its retry is due:
    /// takeover before arm (a vehicle refuses another ground's Arm).
    fn due_request(&mut self, now_ground: Time) -> Option<CommandMode> {
        let w = self.wants;
        let request = if w.disarm {
            CommandMode::Disarm
        } else if w.takeover {
            CommandMode::Takeover
        } else if w.arm {
            CommandMode::Arm
        } else {
            return None;
        };
        if self.last_request.is_some_and(|t| now_ground.saturating_sub(t) < REQUEST_RETRY) {
            return None;
        }
        self.last_request = Some(now_ground);
        Some(request)
    }

    /// Hands the latest measurement and its applied-command feedback to the predictor.
    fn feed_latest(&mut self, now_ground: Time) {
        let Some((state, sample_ground)) = self.latest else { return };
        self.latest_pending = false;
        self.feed(now_ground, state, sample_ground);
    }

    /// With `measurement_hold`: gives the predictor every held state now as
    /// old as the hold, oldest first.
    fn release_held(&mut self, now_ground: Time) {
        let Some(mut hold) = self.hold.take() else { return };
        let h = hold.advance(now_ground);
        while let Some(state) = hold.pop_due(now_ground, h, |t| self.ground_from_vehicle(t)) {
            let sample_ground = self.ground_from_vehicle(state.sample_time_vehicle);
            self.feed(now_ground, state, sample_ground);
        }
        self.hold = Some(hold);
    }

    /// Hands one measurement and its applied-command feedback to the predictor.
    fn feed(&mut self, now_ground: Time, state: State, sample_ground: Time) {
        self.predictor.on_measurement(now_ground, sample_ground, &RigidBodyState::from_wire(&state));
        self.fed = Some((state, sample_ground));
        let acting = match state.mode {
            // A command of ours acts; one too old to remember (or a sender
            // that does not say, seq 0) leaves the plan as it is.
            VehicleMode::Remote => match self.sent_command(state.acting_cmd_seq) {
                Some(sent) => Acting::Wrench(sent.wrench),
                None => return,
            },
            // Motors off.
            VehicleMode::Disarmed => Acting::Wrench(Wrench::default()),
            // The vehicle's own wrench: its idle law, its failsafe descent.
            VehicleMode::Idle => Acting::Idle,
            VehicleMode::Failsafe => Acting::Failsafe,
        };
        self.predictor.on_acting(sample_ground, &acting);
    }

    fn sent_command(&self, seq: u64) -> Option<&SentCommand> {
        // Commands are numbered one apart unless a request took a number in
        // between, and the feedback names recent ones: first the slot `seq`
        // has counted from the newest (no search over 10,000 cold entries).
        let newest = self.sent.back()?.seq;
        let guess = newest
            .checked_sub(seq)
            .and_then(|back| usize::try_from(back).ok())
            .and_then(|back| self.sent.len().checked_sub(1 + back));
        if let Some(c) = guess.and_then(|i| self.sent.get(i)).filter(|c| c.seq == seq) {
            return Some(c);
        }
        let i = self.sent.partition_point(|c| c.seq < seq);
        self.sent.get(i).filter(|c| c.seq == seq)
    }

    /// The state's backward delay, and the forward delay of the command it
    /// reports as last arrived (once per command), both on the ground clock.
    fn measure_delays(&mut self, now_ground: Time, state: &State) {
        if !self.clock.has_estimate() {
            return;
        }
        let sample_ground = self.ground_from_vehicle(state.sample_time_vehicle);
        let backward = now_ground.saturating_sub(sample_ground);
        self.backward_delays.record(backward);
        if let Some(hold) = self.hold.as_mut() {
            hold.on_backward_delay(backward);
        }
        let seq = state.arrival_cmd_seq;
        // Only a command we remember sending may move the window (an absurd
        // sequence would leave the real ones below it).
        let Some(issued) = self.sent_command(seq).map(|c| c.issue_time_ground) else { return };
        if seq == 0 || !self.arrivals_measured.check(seq).accepted() {
            return;
        }
        let arrival_ground = self.ground_from_vehicle(state.arrival_vehicle);
        let delay = arrival_ground.saturating_sub(issued);
        self.forward_delays.record(delay);
        self.playout.on_forward_delay(delay);
        self.stats.forward_delay_samples += 1;
    }

    /// Passes a moved playout delay on to the predictor and the certificate;
    /// counts the entries into the capped state.
    fn follow_playout(&mut self, config: &GroundConfig, forward_delay: Time, backward_delay: Time) {
        let capped = self.playout.capped();
        if capped && !self.playout_was_capped {
            self.stats.playout_cap_events += 1;
            tracing::warn!(
                vehicle = self.info.id,
                wanted_s = self.playout.uncapped_target().as_secs_f64(),
                cap_s = forward_delay.as_secs_f64(),
                "the measured forward delays ask for a playout delay the chapter-5 gains are not certified \
                 for: capped at the certified bound (commands may arrive late); use gains = \"auto\""
            );
        }
        self.playout_was_capped = capped;
        if (forward_delay - self.told_forward_delay).abs() < DELAY_RETUNE_STEP {
            return;
        }
        self.told_forward_delay = forward_delay;
        tracing::debug!(
            vehicle = self.info.id,
            playout_ms = forward_delay.as_secs_f64() * 1e3,
            backward_ms = backward_delay.as_secs_f64() * 1e3,
            "playout delay moved"
        );
        self.predictor.on_delays(forward_delay, backward_delay);
        if let (PredictorConfig::Ch5(c), Some(_)) = (&config.predictor, &self.certificate) {
            let (tau_f, tau_b) = (forward_delay.as_secs_f64(), backward_delay.as_secs_f64());
            self.certificate = Some(ch5_certificate(config, c, tau_f, tau_b, &self.info.nominal));
        }
    }
}
