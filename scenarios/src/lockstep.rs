//! The lockstep runtime (SPEC section 2, rule 2): ground, netsim and vehicle
//! cores driven in virtual time, with in-memory links through the netsim
//! delay lines. Deterministic: the same scenario and seed give the same
//! outputs, byte for byte. Packets cross the links encoded, exactly as in the
//! live runtime.
//!
//! Time: the ground clock is the run's true time; each vehicle's clock maps
//! from it through its `SimClock` (offset and drift).

use crate::metrics::RunMetrics;
use crate::recorder::{LinkReport, VehicleRecorder};
use crate::scenario::{derive_seed, Scenario, STREAM_BACKWARD, STREAM_FORWARD, STREAM_VEHICLE};
use crate::trace::{Cadence, RunObserver, Trace, TraceRow, VehicleView, LINK_STATS_PERIOD};
use nalgebra::Vector3;
use teleop_ground::station::{Outgoing, StationCore};
use teleop_netsim::DelayLine;
use teleop_protocol::{decode, Envelope, Message, State, StatsSource, Time, VehicleMode};
use teleop_vehicle::frames::world_from_body_from_euler_zyx;
use teleop_vehicle::{RigidBodyState, SimClock, VehicleConfig, VehicleCore};

/// What a run may be asked to produce besides its metrics.
#[derive(Debug, Clone, Copy, Default)]
pub struct RunOptions {
    /// Keep a trace (CSV time series) at the scenario's trace rate.
    pub trace: bool,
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

/// One simulated vehicle and its two links.
struct SimVehicle {
    offset_m: Vector3<f64>,
    core: VehicleCore,
    clock: SimClock,
    forward: DelayLine<Vec<u8>>,
    backward: DelayLine<Vec<u8>>,
    recorder: VehicleRecorder,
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
    mut observer: Option<&mut dyn RunObserver>,
) -> Result<RunOutput, RunError> {
    let start = Time::ZERO;
    let end = Time::from_secs_f64(scenario.duration_s);
    let mut station =
        StationCore::new(&scenario.ground, start).map_err(|e| RunError::Ground(e.to_string()))?;
    let mut vehicles = Vec::new();
    for member in scenario.members() {
        let id = member.id;
        let config = scenario.vehicle_config(&member);
        let offset_m = Vector3::from(member.offset_m);
        // `vehicle.plant` picks the simulated plant or the Pixhawk backend
        // against the PX4 emulator (in-memory MAVLink link, deterministic).
        let core =
            teleop_vehicle::pixhawk::lockstep_plant(&config, derive_seed(scenario.seed, id, STREAM_VEHICLE))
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
            offset_m,
            clock: config.clock,
            core,
            forward: line(&scenario.netsim.forward, STREAM_FORWARD)?,
            backward: line(&scenario.netsim.backward, STREAM_BACKWARD)?,
            recorder: VehicleRecorder::new(id, scenario.metrics.band_m, scenario.metrics.settle_band_m),
        });
    }

    let plant_step = Time::from_secs_f64(1.0 / scenario.vehicle.step_hz);
    let mut trace = options.trace.then(Trace::default);
    let mut trace_cadence = Cadence::from_rate_hz(scenario.metrics.trace_rate_hz);
    let mut view_cadence = Cadence::from_rate_hz(observer.as_ref().map_or(0.0, |o| o.rows_per_s()));
    let mut link_cadence = Cadence::from_period(LINK_STATS_PERIOD);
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
            for bytes in &delivered {
                // The lockstep links carry only what this runtime encoded; a
                // packet that does not decode is counted as lost, like on a
                // real link.
                let Ok(decoded) = decode(bytes, None) else { continue };
                match decoded.envelope.message {
                    Message::Command(cmd) => v.core.on_command(now_vehicle, &cmd),
                    Message::Ping(ping) => {
                        let pong = v.core.on_ping(now_vehicle, &ping);
                        send(&mut v.backward, &mut buffer, now, v.recorder.id, Message::Pong(pong));
                    }
                    _ => {}
                }
            }
            // 2. The motor loop runs up to now and samples its state.
            for state in v.core.tick(now_vehicle) {
                v.recorder.packets.state_sent += 1;
                send(&mut v.backward, &mut buffer, now, v.recorder.id, Message::State(state));
            }
            // 3. States and pongs reach the ground.
            delivered.clear();
            v.backward.pop_ready_into(now, &mut delivered);
            for bytes in &delivered {
                let Ok(decoded) = decode(bytes, None) else { continue };
                match decoded.envelope.message {
                    Message::State(state) => {
                        v.recorder.packets.state_received += 1;
                        station.on_state(now, v.recorder.id, &state);
                    }
                    Message::Pong(pong) => station.on_pong(now, v.recorder.id, &pong),
                    _ => {}
                }
            }
        }
        // 4. The ground runs the vehicles whose control period is due.
        if station.next_tick_time() <= now {
            for (id, outgoing) in station.tick(now) {
                let Some(v) = vehicles.iter_mut().find(|v| v.recorder.id == id) else { continue };
                match outgoing {
                    Outgoing::Command(cmd) => {
                        v.recorder.packets.cmd_sent += 1;
                        send(&mut v.forward, &mut buffer, now, id, Message::Command(cmd));
                        if let Some(record) = station.last_record(id) {
                            v.recorder.on_command_issued(record.now_ground, record.apply_at_ground);
                            v.recorder.on_prediction(record.apply_at_ground, record.predicted.position_m);
                            let true_reading = v.clock.vehicle_from_true(record.apply_at_ground);
                            v.recorder.on_apply_time(record.apply_at_vehicle, true_reading);
                        }
                    }
                    Outgoing::Ping(ping) => send(&mut v.forward, &mut buffer, now, id, Message::Ping(ping)),
                }
            }
        }
        // 5. Score on the plant-step grid.
        if now >= next_plant {
            let t_s = (now - start).as_secs_f64();
            let trace_due = trace.is_some() && trace_cadence.is_due(now);
            let view_due = observer.is_some() && view_cadence.is_due(now);
            for v in &mut vehicles {
                let Some(truth) = v.core.truth() else { continue };
                let id = v.recorder.id;
                let reference = station.reference(id).map(|r| r.sample(t_s));
                let reference_m = reference.map_or(v.offset_m, |r| r.position_m);
                diverged |= v.recorder.on_truth(
                    now,
                    t_s,
                    &truth.position_m,
                    &reference_m,
                    scenario.metrics.divergence_m,
                );
                if trace_due || view_due {
                    let row = TraceRow::capture(
                        t_s,
                        id,
                        &truth,
                        &VehicleView::of(&v.core),
                        station.last_record(id),
                        v.recorder.last_prediction_error_m(),
                        reference.as_ref(),
                    );
                    if let Some(observer) = observer.as_mut().filter(|_| view_due) {
                        observer.on_row(&row);
                    }
                    if let Some(trace) = trace.as_mut().filter(|_| trace_due) {
                        trace.rows.push(row);
                    }
                }
            }
            if let Some(observer) = observer.as_mut().filter(|_| link_cadence.is_due(now)) {
                for v in &vehicles {
                    let forward = v.forward.stats().to_wire(StatsSource::NetsimForward);
                    let backward = v.backward.stats().to_wire(StatsSource::NetsimBackward);
                    observer.on_link_stats(t_s, Some(v.recorder.id), &forward, &backward);
                }
            }
            trace_cadence.advance(now);
            view_cadence.advance(now);
            link_cadence.advance(now);
            next_plant += plant_step;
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
    }
    progress(1.0);

    let mut stable = !diverged;
    let mut per_vehicle = Vec::new();
    for v in &vehicles {
        let stats = v.core.stats();
        if stats.failsafe_events > 0 && !scenario.metrics.expect_failsafe {
            stable = false;
        }
        let link = LinkReport {
            cmd_in_flight: v.forward.in_flight() as u64,
            state_in_flight: v.backward.in_flight() as u64,
            ..LinkReport::from_station(&station, v.recorder.id)
        };
        per_vehicle.push(v.recorder.finish(&stats, &link));
    }
    let mut metrics = RunMetrics {
        scenario: scenario.name.clone(),
        runtime: "lockstep".into(),
        duration_s: (now.min(end) - start).as_secs_f64(),
        stable,
        settled: false,
        vehicles: per_vehicle,
    };
    metrics.conclude();
    Ok(RunOutput { metrics, trace })
}

/// Encodes and pushes one message into a delay line. The runtime only
/// encodes finite messages from its own cores; one that fails to encode is
/// dropped, as a real link would drop a packet it cannot send.
fn send(line: &mut DelayLine<Vec<u8>>, buffer: &mut Vec<u8>, now: Time, id: u32, message: Message) {
    let envelope = Envelope { vehicle_id: id, message };
    if teleop_protocol::encode_into(buffer, &envelope, None, now).is_ok() {
        line.push(now, buffer.len(), buffer.clone());
    }
}

/// The vehicle's configured initial state as a state packet sampled at
/// `sample_time_vehicle`, with sequence 0 (the vehicle's own start at 1).
pub fn initial_state_packet(config: &VehicleConfig, sample_time_vehicle: Time) -> State {
    let initial = &config.initial;
    let body = RigidBodyState {
        position_m: Vector3::from(initial.position_m),
        velocity_m_s: Vector3::from(initial.velocity_m_s),
        world_from_body: world_from_body_from_euler_zyx(&Vector3::from(initial.euler_zyx_rad)),
        omega_body_rad_s: Vector3::from(initial.omega_body_rad_s),
    };
    let (position_m, velocity_m_s, world_from_body_wxyz, omega_body_rad_s) = body.to_wire_arrays();
    State {
        seq: 0,
        sample_time_vehicle,
        position_m,
        velocity_m_s,
        world_from_body_wxyz,
        omega_body_rad_s,
        motor_speeds_rad_s: [0.0; 4],
        mode: if config.armed_at_start { VehicleMode::Idle } else { VehicleMode::Disarmed },
        acting_cmd_seq: 0,
        acting_since_vehicle: Time::ZERO,
        arrival_cmd_seq: 0,
        arrival_vehicle: Time::ZERO,
        lease_ground_id: 0,
    }
}
