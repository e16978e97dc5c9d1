//! The lockstep runtime (SPEC section 2, rule 2): ground, netsim and vehicle
//! cores driven in virtual time, with in-memory links through the netsim
//! delay lines. Deterministic: the same scenario and seed give the same
//! outputs, byte for byte. Packets cross the links encoded, exactly as in the
//! live runtime.
//!
//! Time: the ground clock is the run's true time; each vehicle's clock maps
//! from it through its `SimClock` (offset and drift).

use crate::metrics::RunMetrics;
use crate::pipeline::{initial_state_packet, RunScorer, TruthSample, VehicleFinal};
use crate::recorder::LinkReport;
use crate::scenario::{derive_seed, Scenario, STREAM_BACKWARD, STREAM_FORWARD, STREAM_VEHICLE};
use crate::trace::{RunObserver, Trace, VehicleView};
use teleop_ground::station::{Outgoing, StationCore};
use teleop_netsim::DelayLine;
use teleop_protocol::{
    decode, Envelope, GroundToVehicle, Message, StatsSource, Time, VehicleId, VehicleToGround,
};
use teleop_vehicle::{PlantFactory, SimClock, VehicleCore};

/// What a run may be asked to produce besides its metrics, and what builds
/// its plants.
#[derive(Debug, Clone, Copy)]
pub struct RunOptions {
    /// Keep a trace (CSV time series) at the scenario's trace rate.
    pub trace: bool,
    /// Builds each vehicle's plant for `vehicle.plant`: the simulated rigid
    /// body by default ([`teleop_vehicle::sim_plant`]); the `teleop` binary
    /// passes `teleop_pixhawk::lockstep_plant`, which adds `px4-emu`, so this
    /// crate builds without MAVLink.
    pub plant: PlantFactory,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions { trace: false, plant: teleop_vehicle::sim_plant }
    }
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct RunOutput {
    pub metrics: RunMetrics,
    pub trace: Option<Trace>,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("vehicle {id}: {message}")]
    Vehicle { id: u32, message: String },
    #[error("ground: {0}")]
    Ground(String),
    #[error("netsim: {0}")]
    Netsim(String),
}

/// A stage of the lockstep loop, for timing where a run's time goes
/// (`teleop bench lockstep`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stage {
    /// Encoding and decoding packets.
    Codec,
    /// The netsim delay lines: pushing and popping packets.
    DelayLine,
    /// The vehicles' motor loops and plants (`VehicleCore`).
    Vehicle,
    /// The ground station: predictors, controllers, bookkeeping.
    Ground,
    /// Scoring and recording (metrics, trace, observer).
    Scoring,
    /// The loop itself: the next instant, progress.
    Loop,
}

impl Stage {
    pub const ALL: [Stage; 6] =
        [Stage::Codec, Stage::DelayLine, Stage::Vehicle, Stage::Ground, Stage::Scoring, Stage::Loop];

    pub fn name(self) -> &'static str {
        match self {
            Stage::Codec => "codec",
            Stage::DelayLine => "delay line",
            Stage::Vehicle => "vehicle (motor loop + plant)",
            Stage::Ground => "ground (predictor + controller + station)",
            Stage::Scoring => "scoring and recording",
            Stage::Loop => "event loop",
        }
    }
}

/// Told each time a stage of the loop ends, so a caller can time it. The
/// runtime reads no clock; the implementation does.
pub trait StageLaps {
    fn lap(&mut self, stage: Stage);
}

struct NoLaps;

impl StageLaps for NoLaps {
    #[inline]
    fn lap(&mut self, _stage: Stage) {}
}

/// One simulated vehicle and its two links.
struct SimVehicle {
    id: VehicleId,
    core: VehicleCore,
    clock: SimClock,
    forward: DelayLine<Vec<u8>>,
    backward: DelayLine<Vec<u8>>,
}

/// Runs `scenario` to its end (or to divergence). `progress` is called with
/// the fraction done, at most about a hundred times.
pub fn run_lockstep(
    scenario: &Scenario,
    options: RunOptions,
    progress: &mut dyn FnMut(f64),
) -> Result<RunOutput, RunError> {
    run_lockstep_observed(scenario, options, progress, None)
}

/// [`run_lockstep`], with an observer fed rows and link statistics as the
/// run goes (in virtual time: as fast as the run computes).
pub fn run_lockstep_observed(
    scenario: &Scenario,
    options: RunOptions,
    progress: &mut dyn FnMut(f64),
    observer: Option<&mut dyn RunObserver>,
) -> Result<RunOutput, RunError> {
    run_lockstep_inner(scenario, options, progress, observer, &mut NoLaps)
}

/// [`run_lockstep`], telling `laps` as each stage of the loop ends (the
/// same run, the same outputs).
pub fn run_lockstep_timed(
    scenario: &Scenario,
    options: RunOptions,
    laps: &mut dyn StageLaps,
) -> Result<RunOutput, RunError> {
    run_lockstep_inner(scenario, options, &mut |_| {}, None, laps)
}

fn run_lockstep_inner(
    scenario: &Scenario,
    options: RunOptions,
    progress: &mut dyn FnMut(f64),
    observer: Option<&mut dyn RunObserver>,
    laps: &mut dyn StageLaps,
) -> Result<RunOutput, RunError> {
    let start = Time::ZERO;
    let end = Time::from_secs_f64(scenario.duration_s);
    let mut station =
        StationCore::new(&scenario.ground, start).map_err(|e| RunError::Ground(e.to_string()))?;
    let mut vehicles = Vec::new();
    for member in scenario.members() {
        let id = member.id;
        let config = scenario.vehicle_config(&member);
        // `vehicle.plant` picks the simulated plant or (through the factory)
        // the Pixhawk backend against the PX4 emulator (in-memory MAVLink
        // link, deterministic).
        let core = (options.plant)(&config, derive_seed(scenario.seed, id, STREAM_VEHICLE))
            .and_then(|plant| VehicleCore::new(id, &config, plant))
            .map_err(|e| RunError::Vehicle { id, message: e.to_string() })?;
        let line = |cfg, stream| {
            DelayLine::new(cfg, derive_seed(scenario.seed, id, stream))
                .map_err(|e| RunError::Netsim(e.to_string()))
        };
        station.attach_with_reference(start, &core.info(), scenario.reference(&member));
        if scenario.ground_knows_initial_state {
            station.on_state(
                start,
                id,
                &initial_state_packet(&config, config.clock.vehicle_from_true(start)),
            );
        }
        vehicles.push(SimVehicle {
            id,
            clock: config.clock,
            core,
            forward: line(&scenario.netsim.forward, STREAM_FORWARD)?,
            backward: line(&scenario.netsim.backward, STREAM_BACKWARD)?,
        });
    }

    // Each vehicle's place in `vehicles`, so a fleet's outgoing packets and
    // scores find theirs without a scan.
    let index_of: std::collections::BTreeMap<VehicleId, usize> =
        vehicles.iter().enumerate().map(|(i, v)| (v.id, i)).collect();
    let plant_step = Time::from_secs_f64(1.0 / scenario.vehicle.step_hz);
    let mut scorer = RunScorer::new(scenario, options.trace, observer);
    let mut next_plant = start;
    let mut next_progress = 0.0;
    let mut diverged = false;
    let mut now = start;
    let mut delivered: Vec<Vec<u8>> = Vec::new();
    let mut buffer = Vec::with_capacity(256);

    while now <= end && !diverged {
        // 1. Commands and pings reach the vehicles.
        for v in &mut vehicles {
            let now_vehicle = v.clock.vehicle_from_true(now);
            delivered.clear();
            v.forward.pop_ready_into(now, &mut delivered);
            laps.lap(Stage::DelayLine);
            for bytes in &delivered {
                let Some(message) = decoded_as::<GroundToVehicle>(bytes) else { continue };
                laps.lap(Stage::Codec);
                if let Some(pong) = v.core.on_message(now_vehicle, &message) {
                    laps.lap(Stage::Vehicle);
                    send(&mut v.backward, &mut buffer, now, v.id, Message::Pong(pong), laps);
                }
                laps.lap(Stage::Vehicle);
            }
            // 2. The motor loop runs up to now and samples its state.
            let states = v.core.tick(now_vehicle);
            laps.lap(Stage::Vehicle);
            for state in states {
                if let Some(recorder) = scorer.recorder_mut(v.id) {
                    recorder.packets.state_sent += 1;
                }
                send(&mut v.backward, &mut buffer, now, v.id, Message::State(state), laps);
            }
            // 3. States and pongs reach the ground.
            delivered.clear();
            v.backward.pop_ready_into(now, &mut delivered);
            laps.lap(Stage::DelayLine);
            for bytes in &delivered {
                let Some(message) = decoded_as::<VehicleToGround>(bytes) else { continue };
                laps.lap(Stage::Codec);
                if let (VehicleToGround::State(_), Some(recorder)) = (&message, scorer.recorder_mut(v.id)) {
                    recorder.packets.state_received += 1;
                }
                station.on_message(now, v.id, &message);
                laps.lap(Stage::Ground);
            }
        }
        // 4. The ground runs the vehicles whose control period is due.
        if station.next_tick_time() <= now {
            let outgoing_all = station.tick(now);
            laps.lap(Stage::Ground);
            for (id, outgoing) in outgoing_all {
                let Some(v) = index_of.get(&id).map(|&i| &mut vehicles[i]) else { continue };
                match outgoing {
                    Outgoing::Command(cmd) => {
                        if let Some(recorder) = scorer.recorder_mut(id) {
                            recorder.packets.cmd_sent += 1;
                        }
                        send(&mut v.forward, &mut buffer, now, id, Message::Command(cmd), laps);
                        if let Some(record) = station.last_record(id) {
                            scorer.on_prediction(
                                id,
                                record.now_ground,
                                record.apply_at_ground,
                                record.apply_at_vehicle,
                                record.predicted.position_m,
                            );
                        }
                        laps.lap(Stage::Scoring);
                    }
                    Outgoing::Ping(ping) => {
                        send(&mut v.forward, &mut buffer, now, id, Message::Ping(ping), laps)
                    }
                }
            }
        }
        // 5. Score on the plant-step grid.
        if now >= next_plant {
            diverged = scorer.sample(now, |id| {
                let Some(v) = index_of.get(&id).map(|&i| &vehicles[i]) else { return (None, None) };
                let truth =
                    v.core.truth().map(|truth| TruthSample { now, truth, view: VehicleView::of(&v.core) });
                (truth, station.last_record(id).copied())
            });
            if scorer.link_stats_due(now) {
                let links: Vec<_> = vehicles
                    .iter()
                    .map(|v| {
                        let forward = v.forward.stats().to_wire(StatsSource::NetsimForward);
                        let backward = v.backward.stats().to_wire(StatsSource::NetsimBackward);
                        (Some(v.id), forward, backward)
                    })
                    .collect();
                scorer.on_link_stats(now, &links);
            }
            next_plant += plant_step;
            laps.lap(Stage::Scoring);
        }
        let fraction = (now - start).as_secs_f64() / scenario.duration_s;
        if fraction >= next_progress {
            progress(fraction.min(1.0));
            next_progress += 0.01;
        }
        // The next instant anything happens.
        let mut next = next_plant.min(station.next_tick_time());
        for v in &vehicles {
            for t in [v.forward.next_ready_time(), v.backward.next_ready_time()].into_iter().flatten() {
                next = next.min(t);
            }
        }
        now = next.max(now + Time(1));
        laps.lap(Stage::Loop);
    }
    progress(1.0);

    Ok(scorer.finish("lockstep", scenario, (now.min(end) - start).as_secs_f64(), |id| {
        let Some(v) = vehicles.iter().find(|v| v.id == id) else {
            return VehicleFinal { counters: Default::default(), link: LinkReport::default(), packets: None };
        };
        let link = LinkReport {
            cmd_in_flight: v.forward.stats().in_flight(),
            state_in_flight: v.backward.stats().in_flight(),
            ..LinkReport::from_station(&station, id)
        };
        VehicleFinal { counters: v.core.stats(), link, packets: None }
    }))
}

/// Encodes and pushes one message into a delay line. The runtime only
/// encodes finite messages from its own cores; one that fails to encode is
/// dropped, as a real link would drop a packet it cannot send.
fn send(
    line: &mut DelayLine<Vec<u8>>,
    buffer: &mut Vec<u8>,
    now: Time,
    id: u32,
    message: Message,
    laps: &mut dyn StageLaps,
) {
    let envelope = Envelope { vehicle_id: id, message };
    let encoded = teleop_protocol::encode_into(buffer, &envelope, None, now).is_ok();
    laps.lap(Stage::Codec);
    if encoded {
        line.push(now, buffer.len(), buffer.clone());
    }
    laps.lap(Stage::DelayLine);
}

/// Decodes a packet off a lockstep link as its direction's message. The
/// links carry only what this runtime encoded, so a packet that does not
/// decode, or of another direction, cannot occur; it would be dropped as a
/// real link drops a corrupt packet, and the receiver's counters (the
/// packets received against those sent) show it.
fn decoded_as<T: TryFrom<Message>>(bytes: &[u8]) -> Option<T> {
    T::try_from(decode(bytes, None).ok()?.envelope.message).ok()
}
