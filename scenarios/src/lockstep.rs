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
use crate::scenario::{derive_seed, FleetMember, Scenario, STREAM_BACKWARD, STREAM_FORWARD, STREAM_VEHICLE};
use crate::trace::{RunObserver, Trace, VehicleView};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, AtomicU8, Ordering as AtomicOrdering};
use std::sync::Mutex;
use teleop_ground::station::{Outgoing, StationCore, TickRecord};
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
    /// Threads a fleet may fly on: its vehicles are split into shards of at
    /// least [`MIN_VEHICLES_PER_SHARD`], one per thread, each with a ground
    /// station of its own. The outputs do not depend on it; 1 (the
    /// default) runs on the caller's thread only.
    pub threads: usize,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions { trace: false, plant: teleop_vehicle::sim_plant, threads: 1 }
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

/// What an instant told the scorer of one vehicle, kept in order and
/// applied once every shard has run the instant.
enum ScoreEvent {
    StateSent(VehicleId),
    StateReceived(VehicleId),
    CommandSent(VehicleId),
    Prediction { id: VehicleId, issued: Time, at: Time, at_vehicle: Time, position_m: nalgebra::Vector3<f64> },
}

/// A share of the world's vehicles with a ground station of their own.
/// The station's vehicles fly independently of each other (each slot has
/// its own clock estimate, predictor, controller, pings and control
/// period), so a fleet split into shards, each run on its own thread, flies
/// as it flies under one station: the same outputs, byte for byte, for
/// any number of shards.
struct Shard {
    station: StationCore,
    vehicles: Vec<SimVehicle>,
    /// Each vehicle's place in `vehicles`, for the station's outgoing
    /// packets to find theirs without a scan.
    index_of: std::collections::BTreeMap<VehicleId, usize>,
    delivered: Vec<Vec<u8>>,
    /// Packet buffers read and free again (see [`send`]).
    spare: Vec<Vec<u8>>,
    events: Vec<ScoreEvent>,
    /// What scoring reads of each vehicle (in `vehicles` order), taken by
    /// the shard's own thread at the end of an instant that scores, so the
    /// scoring thread reads one compact list instead of every vehicle's
    /// and station slot's cache lines.
    samples: Vec<Option<TruthSample>>,
    /// The ground's records beside them, only when the pass keeps rows: a
    /// record is 600 bytes, and the scoring thread reads every byte the
    /// shard's thread wrote for it.
    records: Vec<Option<TickRecord>>,
    /// The shard's own scorer, over its vehicles, when no pass keeps rows:
    /// the shard then scores on its own thread (and takes no samples), and
    /// the run's thread only reads whether a vehicle diverged.
    scorer: Option<RunScorer<'static>>,
    /// A vehicle of the shard diverged (its own scorer said so).
    diverged: bool,
    /// The next instant anything of this shard happens.
    next_event: Time,
}

/// What an instant asks of a shard besides running it.
#[derive(Debug, Clone, Copy, Default)]
struct Asked {
    /// Take the scoring samples.
    score: bool,
    /// With the ground's records (the pass keeps rows).
    rows: bool,
}

impl Shard {
    /// The shard's part of the instant `now`, on its own thread: its links,
    /// cores and station (steps 1 to 4), then what scoring reads if
    /// `asked`, and when the shard's next event is.
    fn run_instant(&mut self, now: Time, asked: Asked, laps: &mut dyn StageLaps) {
        self.run_links_and_cores(now, laps);
        if let Shard { scorer: Some(scorer), vehicles, index_of, events, diverged, .. } = self {
            // The same calls, in the same order, as the run's scorer makes
            // for these vehicles: the instant's events, then the pass.
            for event in events.drain(..) {
                apply(scorer, event);
            }
            if asked.score {
                let truth_of = |id| {
                    let v = &vehicles[*index_of.get(&id)?];
                    // No pass of a shard's own scorer keeps rows: no view.
                    v.core.truth().map(|truth| TruthSample { now, truth, view: None })
                };
                *diverged |= scorer.sample(now, truth_of, |_| None);
            }
            laps.lap(Stage::Scoring);
        } else if asked.score {
            let Shard { station, vehicles, samples, records, .. } = self;
            samples.clear();
            samples.extend(vehicles.iter().map(|v| {
                v.core.truth().map(|truth| TruthSample {
                    now,
                    truth,
                    view: asked.rows.then(|| VehicleView::of(&v.core)),
                })
            }));
            records.clear();
            if asked.rows {
                records.extend(vehicles.iter().map(|v| station.last_record(v.id).copied()));
            }
            laps.lap(Stage::Scoring);
        }
        self.next_event = self.next_event();
        laps.lap(Stage::Loop);
    }

    /// Packets in, motor loops, states out and in, and the station's due
    /// control periods.
    fn run_links_and_cores(&mut self, now: Time, laps: &mut dyn StageLaps) {
        let Shard { station, vehicles, index_of, delivered, spare, events, .. } = self;
        for v in vehicles.iter_mut() {
            // 1. Commands and pings reach the vehicle.
            let now_vehicle = v.clock.vehicle_from_true(now);
            v.forward.pop_ready_into(now, delivered);
            laps.lap(Stage::DelayLine);
            for bytes in delivered.iter() {
                let Some(message) = decoded_as::<GroundToVehicle>(bytes) else { continue };
                laps.lap(Stage::Codec);
                if let Some(pong) = v.core.on_message(now_vehicle, &message) {
                    laps.lap(Stage::Vehicle);
                    send(&mut v.backward, spare, now, v.id, Message::Pong(pong), laps);
                }
                laps.lap(Stage::Vehicle);
            }
            spare.append(delivered);
            // 2. The motor loop runs up to now and samples its state.
            let states = v.core.tick(now_vehicle);
            laps.lap(Stage::Vehicle);
            for state in states {
                events.push(ScoreEvent::StateSent(v.id));
                send(&mut v.backward, spare, now, v.id, Message::State(state), laps);
            }
            // 3. States and pongs reach the ground.
            v.backward.pop_ready_into(now, delivered);
            laps.lap(Stage::DelayLine);
            for bytes in delivered.iter() {
                let Some(message) = decoded_as::<VehicleToGround>(bytes) else { continue };
                laps.lap(Stage::Codec);
                if let VehicleToGround::State(_) = &message {
                    events.push(ScoreEvent::StateReceived(v.id));
                }
                station.on_message(now, v.id, &message);
                laps.lap(Stage::Ground);
            }
            spare.append(delivered);
        }
        // 4. The ground runs the vehicles whose control period is due.
        if station.next_tick_time() > now {
            return;
        }
        let outgoing_all = station.tick(now);
        laps.lap(Stage::Ground);
        for (id, outgoing) in outgoing_all {
            let Some(v) = index_of.get(&id).map(|&i| &mut vehicles[i]) else { continue };
            match outgoing {
                Outgoing::Command(cmd) => {
                    events.push(ScoreEvent::CommandSent(id));
                    send(&mut v.forward, spare, now, id, Message::Command(cmd), laps);
                    if let Some(record) = station.last_record(id) {
                        events.push(ScoreEvent::Prediction {
                            id,
                            issued: record.now_ground,
                            at: record.apply_at_ground,
                            at_vehicle: record.apply_at_vehicle,
                            position_m: record.predicted.position_m,
                        });
                    }
                    laps.lap(Stage::Scoring);
                }
                Outgoing::Ping(ping) => send(&mut v.forward, spare, now, id, Message::Ping(ping), laps),
            }
        }
    }

    /// The next instant anything of this shard happens.
    fn next_event(&self) -> Time {
        let mut next = self.station.next_tick_time();
        for v in &self.vehicles {
            for t in [v.forward.next_ready_time(), v.backward.next_ready_time()].into_iter().flatten() {
                next = next.min(t);
            }
        }
        next
    }
}

/// Fewest vehicles a shard is given: below this the hand-over between
/// threads costs more than the shard's work.
pub const MIN_VEHICLES_PER_SHARD: usize = 8;

/// Hands each instant to the worker threads and waits for them. A worker
/// spins a little, then yields, so a hand-over costs well under a
/// microsecond on an idle core and little CPU on a busy machine.
struct Gate {
    /// Bumped once per instant; [`Gate::STOP`] ends the workers.
    epoch: AtomicU64,
    now_ns: AtomicI64,
    /// [`Asked`] as bits: 1 score, 2 rows.
    asked: AtomicU8,
    /// What each shard's thread reports of each instant it finishes.
    reports: Vec<Report>,
    /// A worker's panic, re-raised on the run's thread.
    panic: Mutex<Option<Box<dyn std::any::Any + Send>>>,
    failed: AtomicBool,
}

/// A shard's report of the instant it finished, read by the run's thread
/// without taking the shard's lock. One cache line (two, for the adjacent
/// line prefetcher) per shard, so that no two threads write the same line.
#[repr(align(128))]
#[derive(Default)]
struct Report {
    /// The last epoch the shard finished; written last.
    done: AtomicU64,
    /// [`Shard::next_event`].
    next_event_ns: AtomicI64,
    /// [`Shard::diverged`].
    diverged: AtomicBool,
}

impl Report {
    fn publish(&self, shard: &Shard, epoch: u64) {
        self.next_event_ns.store(shard.next_event.0, AtomicOrdering::Relaxed);
        self.diverged.store(shard.diverged, AtomicOrdering::Relaxed);
        self.done.store(epoch, AtomicOrdering::Release);
    }
}

impl Gate {
    const STOP: u64 = u64::MAX;

    fn wait_until(&self, ready: impl Fn() -> bool) {
        let mut spins = 0u32;
        while !ready() {
            if spins < 4_096 {
                spins += 1;
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
    }

    fn ask(&self, asked: Asked) {
        self.asked.store(asked.score as u8 | (asked.rows as u8) << 1, AtomicOrdering::Release);
    }

    fn asked(&self) -> Asked {
        let bits = self.asked.load(AtomicOrdering::Acquire);
        Asked { score: bits & 1 != 0, rows: bits & 2 != 0 }
    }

    fn worker(&self, index: usize, shard: &Mutex<Shard>) {
        let mut seen = 0;
        loop {
            self.wait_until(|| self.epoch.load(AtomicOrdering::Acquire) != seen);
            seen = self.epoch.load(AtomicOrdering::Acquire);
            if seen == Gate::STOP {
                return;
            }
            let now = Time(self.now_ns.load(AtomicOrdering::Acquire));
            let asked = self.asked();
            let ran = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                let mut shard = lock(shard);
                shard.run_instant(now, asked, &mut NoLaps);
                self.reports[index].publish(&shard, seen);
            }));
            if let Err(payload) = ran {
                *self.panic.lock().unwrap_or_else(|e| e.into_inner()) = Some(payload);
                self.failed.store(true, AtomicOrdering::Release);
                return;
            }
        }
    }
}

/// A shard's lock: only ever contended by the hand-over, and a worker's
/// panic is re-raised on the run's thread, so a poisoned lock is not
/// looked at again.
fn lock(shard: &Mutex<Shard>) -> std::sync::MutexGuard<'_, Shard> {
    shard.lock().unwrap_or_else(|e| e.into_inner())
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
/// same run, the same outputs). The stages are timed on one thread: the
/// run ignores `options.threads`.
pub fn run_lockstep_timed(
    scenario: &Scenario,
    options: RunOptions,
    laps: &mut dyn StageLaps,
) -> Result<RunOutput, RunError> {
    run_lockstep_inner(scenario, RunOptions { threads: 1, ..options }, &mut |_| {}, None, laps)
}

/// How many shards a run of `vehicles` vehicles uses with `threads` threads.
pub fn shard_count(vehicles: usize, threads: usize) -> usize {
    threads.min(vehicles / MIN_VEHICLES_PER_SHARD).max(1)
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
    let members = scenario.members();
    // A station over its limit refuses vehicles: one station then, to
    // refuse the same ones.
    let shards_wanted = if members.len() > scenario.ground.max_vehicles {
        1
    } else {
        shard_count(members.len(), options.threads)
    };
    let per_shard = members.len().div_ceil(shards_wanted).max(1);
    // Without rows to keep (no trace, no observer) each shard scores its
    // own vehicles on its own thread, and the shares are joined at the end.
    let scores_itself = !options.trace && observer.is_none();
    // Each shard is built on a thread of its own (the first on this one),
    // so its memory comes from that thread's allocator arena, away from
    // the cache lines the other threads write.
    let chunks: Vec<&[FleetMember]> = members.chunks(per_shard).collect();
    let built: Vec<Result<Shard, RunError>> = std::thread::scope(|scope| {
        let others: Vec<_> = chunks
            .iter()
            .skip(1)
            .map(|chunk| {
                scope.spawn(move || build_shard(scenario, options.plant, chunk, start, scores_itself))
            })
            .collect();
        let first =
            chunks.first().map(|chunk| build_shard(scenario, options.plant, chunk, start, scores_itself));
        first
            .into_iter()
            .chain(
                others
                    .into_iter()
                    .map(|h| h.join().unwrap_or_else(|payload| std::panic::resume_unwind(payload))),
            )
            .collect()
    });
    let mut shards = Vec::new();
    for shard in built {
        shards.push(Mutex::new(shard?));
    }

    // Each vehicle's shard and place in it, so scores find theirs without a scan.
    let mut index_of: std::collections::BTreeMap<VehicleId, (usize, usize)> = Default::default();
    for (s, shard) in shards.iter_mut().enumerate() {
        let shard = shard.get_mut().unwrap_or_else(|e| e.into_inner());
        for (i, v) in shard.vehicles.iter().enumerate() {
            index_of.insert(v.id, (s, i));
        }
    }
    let plant_step = Time::from_secs_f64(1.0 / scenario.vehicle.step_hz);
    // The run's scorer: every vehicle, or none while the shards score.
    let mut scorer = if scores_itself {
        RunScorer::of_members(scenario, &[], false, None)
    } else {
        RunScorer::new(scenario, options.trace, observer)
    };
    let gate = Gate {
        epoch: AtomicU64::new(0),
        now_ns: AtomicI64::new(0),
        asked: AtomicU8::new(0),
        reports: (0..shards.len()).map(|_| Report::default()).collect(),
        panic: Mutex::new(None),
        failed: AtomicBool::new(false),
    };

    let now = std::thread::scope(|scope| {
        for (index, shard) in shards.iter().enumerate().skip(1) {
            let gate = &gate;
            scope.spawn(move || gate.worker(index, shard));
        }
        let mut next_plant = start;
        let mut next_progress = 0.0;
        let mut diverged = false;
        let mut now = start;
        let mut epoch = 0;
        while now <= end && !diverged {
            // 1 to 4: every shard runs the instant, the others on their threads.
            epoch += 1;
            let score = now >= next_plant;
            let asked = Asked { score, rows: score && scorer.wants_rows(now) };
            gate.now_ns.store(now.0, AtomicOrdering::Release);
            gate.ask(asked);
            gate.epoch.store(epoch, AtomicOrdering::Release);
            {
                let mut first = lock(&shards[0]);
                first.run_instant(now, asked, laps);
                gate.reports[0].publish(&first, epoch);
            }
            for report in &gate.reports[1..] {
                gate.wait_until(|| {
                    report.done.load(AtomicOrdering::Acquire) == epoch
                        || gate.failed.load(AtomicOrdering::Acquire)
                });
            }
            if gate.failed.load(AtomicOrdering::Acquire) {
                break;
            }
            // 5. Score on the plant-step grid. Shards that score themselves
            // have; the run's thread reads their reports, and no shard's
            // memory.
            if scores_itself {
                if score {
                    diverged = gate.reports.iter().any(|r| r.diverged.load(AtomicOrdering::Relaxed));
                    next_plant += plant_step;
                }
            } else {
                let mut guards: Vec<_> = shards.iter().map(lock).collect();
                for shard in guards.iter_mut() {
                    for event in shard.events.drain(..) {
                        apply(&mut scorer, event);
                    }
                }
                laps.lap(Stage::Scoring);
                if score {
                    // Copied, not taken: the scoring thread writes nothing the
                    // shard's thread writes next.
                    let guards = &guards;
                    let place = |id| index_of.get(&id).map(|&(s, i)| (&*guards[s], i));
                    diverged = scorer.sample(
                        now,
                        |id| place(id).and_then(|(shard, i)| shard.samples.get(i).copied().flatten()),
                        |id| place(id).and_then(|(shard, i)| shard.records.get(i).copied().flatten()),
                    );
                    if scorer.link_stats_due(now) {
                        let links: Vec<_> = guards
                            .iter()
                            .flat_map(|shard| shard.vehicles.iter())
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
            }
            let fraction = (now - start).as_secs_f64() / scenario.duration_s;
            if fraction >= next_progress {
                progress(fraction.min(1.0));
                next_progress += 0.01;
            }
            // The next instant anything happens.
            let next = gate
                .reports
                .iter()
                .map(|r| Time(r.next_event_ns.load(AtomicOrdering::Relaxed)))
                .fold(next_plant, Time::min);
            now = next.max(now + Time(1));
            laps.lap(Stage::Loop);
        }
        gate.epoch.store(Gate::STOP, AtomicOrdering::Release);
        now
    });
    if let Some(payload) = gate.panic.into_inner().unwrap_or_else(|e| e.into_inner()) {
        std::panic::resume_unwind(payload);
    }
    progress(1.0);

    let mut shards: Vec<Shard> =
        shards.into_iter().map(|s| s.into_inner().unwrap_or_else(|e| e.into_inner())).collect();
    for share in shards.iter_mut().filter_map(|shard| shard.scorer.take()) {
        scorer.absorb(share);
    }
    Ok(scorer.finish("lockstep", scenario, (now.min(end) - start).as_secs_f64(), |id| {
        let Some(&(s, i)) = index_of.get(&id) else {
            return VehicleFinal { counters: Default::default(), link: LinkReport::default(), packets: None };
        };
        let (station, v) = (&shards[s].station, &shards[s].vehicles[i]);
        let link = LinkReport {
            cmd_in_flight: v.forward.stats().in_flight(),
            state_in_flight: v.backward.stats().in_flight(),
            ..LinkReport::from_station(station, id)
        };
        VehicleFinal { counters: v.core.stats(), link, packets: None }
    }))
}

/// One shard: a station and its vehicles with their links, attached and
/// (if the scenario says the ground knows it) told each initial state.
fn build_shard(
    scenario: &Scenario,
    plant: PlantFactory,
    chunk: &[FleetMember],
    start: Time,
    scores_itself: bool,
) -> Result<Shard, RunError> {
    let mut station =
        StationCore::new(&scenario.ground, start).map_err(|e| RunError::Ground(e.to_string()))?;
    let mut vehicles = Vec::new();
    for member in chunk {
        let id = member.id;
        let config = scenario.vehicle_config(member);
        // `vehicle.plant` picks the simulated plant or (through the
        // factory) the Pixhawk backend against the PX4 emulator
        // (in-memory MAVLink link, deterministic).
        let core = plant(&config, derive_seed(scenario.seed, id, STREAM_VEHICLE))
            .and_then(|plant| VehicleCore::new(id, &config, plant))
            .map_err(|e| RunError::Vehicle { id, message: e.to_string() })?;
        let line = |cfg, stream| {
            DelayLine::new(cfg, derive_seed(scenario.seed, id, stream))
                .map_err(|e| RunError::Netsim(e.to_string()))
        };
        station.attach_with_reference(start, &core.info(), scenario.reference(member));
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
    Ok(Shard {
        station,
        index_of: vehicles.iter().enumerate().map(|(i, v)| (v.id, i)).collect(),
        vehicles,
        delivered: Vec::new(),
        spare: Vec::new(),
        events: Vec::new(),
        samples: Vec::new(),
        records: Vec::new(),
        scorer: scores_itself.then(|| RunScorer::of_members(scenario, chunk, false, None)),
        diverged: false,
        next_event: start,
    })
}

fn apply(scorer: &mut RunScorer<'_>, event: ScoreEvent) {
    match event {
        ScoreEvent::StateSent(id) => {
            if let Some(recorder) = scorer.recorder_mut(id) {
                recorder.packets.state_sent += 1;
            }
        }
        ScoreEvent::StateReceived(id) => {
            if let Some(recorder) = scorer.recorder_mut(id) {
                recorder.packets.state_received += 1;
            }
        }
        ScoreEvent::CommandSent(id) => {
            if let Some(recorder) = scorer.recorder_mut(id) {
                recorder.packets.cmd_sent += 1;
            }
        }
        ScoreEvent::Prediction { id, issued, at, at_vehicle, position_m } => {
            scorer.on_prediction(id, issued, at, at_vehicle, position_m)
        }
    }
}

/// Encodes and pushes one message into a delay line. The runtime only
/// encodes finite messages from its own cores; one that fails to encode is
/// dropped, as a real link would drop a packet it cannot send.
///
/// Packet buffers come from `spare`, where delivered packets go back once
/// read, so a run allocates only while the packets in flight grow.
fn send(
    line: &mut DelayLine<Vec<u8>>,
    spare: &mut Vec<Vec<u8>>,
    now: Time,
    id: u32,
    message: Message,
    laps: &mut dyn StageLaps,
) {
    let envelope = Envelope { vehicle_id: id, message };
    let mut buffer = spare.pop().unwrap_or_default();
    let encoded = teleop_protocol::encode_into(&mut buffer, &envelope, None, now).is_ok();
    laps.lap(Stage::Codec);
    if encoded {
        line.push(now, buffer.len(), buffer);
    } else {
        spare.push(buffer);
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
