//! The one run pipeline (issue 16): every runtime (lockstep, live in one
//! process, live spawned) feeds the same [`RunScorer`] the events it sees,
//! and finishes through [`RunScorer::finish`], which applies the one
//! stability rule and makes the metrics. The runtimes only decide when to
//! call it: lockstep on every plant step in virtual time, the live ones from
//! a sampling loop on the wall clock. The initial-state packet a ground is
//! given when the scenario says it knows the start is made here too.

use crate::lockstep::RunOutput;
use crate::metrics::{PacketCounts, RunMetrics};
use crate::recorder::{LinkReport, VehicleRecorder};
use crate::scenario::{FleetMember, Scenario};
use crate::trace::{Cadence, RunObserver, Trace, TraceRow, VehicleView, LINK_STATS_PERIOD};
use nalgebra::Vector3;
use teleop_ground::reference::ReferenceConfig;
use teleop_ground::station::TickRecord;
use teleop_protocol::{LinkStats, State, Time, VehicleCounters, VehicleId, VehicleMode};
use teleop_vehicle::frames::world_from_body_from_euler_zyx;
use teleop_vehicle::{RigidBodyState, SimClock, VehicleConfig};

/// One vehicle's latest truth, as its runtime sees it.
#[derive(Debug, Clone, Copy)]
pub struct TruthSample {
    /// True time of the sample on the run's clock.
    pub now: Time,
    pub truth: RigidBodyState,
    /// What the trace reads of the vehicle: needed only by a pass that keeps
    /// rows ([`RunScorer::wants_rows`]), so a runtime may leave it out of
    /// the others.
    pub view: Option<VehicleView>,
}

/// What a runtime knows of one vehicle when the run ends.
#[derive(Debug, Clone, Copy)]
pub struct VehicleFinal {
    /// The vehicle's own counters.
    pub counters: VehicleCounters,
    /// The link and the ground's side.
    pub link: LinkReport,
    /// Packet counts, where the runtime did not count them as they crossed
    /// its links (lockstep counts them; the live runtimes take them from
    /// the nodes' counters here).
    pub packets: Option<PacketCounts>,
}

impl VehicleFinal {
    /// For a runtime that did not see the packets cross: the commands the
    /// ground sent and the states it received, the states the vehicle sampled.
    pub fn counted_by_the_nodes(counters: VehicleCounters, link: LinkReport) -> VehicleFinal {
        let packets = PacketCounts {
            cmd_sent: link.ground.commands_sent,
            state_received: link.ground.states_received,
            state_sent: counters.state_samples,
            ..PacketCounts::default()
        };
        VehicleFinal { counters, link, packets: Some(packets) }
    }
}

struct ScoredVehicle {
    reference: ReferenceConfig,
    /// The simulated vehicle clock, to score the ground's clock estimate.
    clock: SimClock,
    recorder: VehicleRecorder,
}

/// Scores every vehicle of a run, keeps its trace and feeds its observer.
pub struct RunScorer<'a> {
    vehicles: Vec<ScoredVehicle>,
    /// Each vehicle's place in `vehicles` (a fleet's packets are counted
    /// as they cross: no scan per packet).
    index_of: std::collections::BTreeMap<VehicleId, usize>,
    divergence_m: f64,
    expect_failsafe: bool,
    diverged: bool,
    trace: Option<Trace>,
    trace_cadence: Cadence,
    observer: Option<&'a mut dyn RunObserver>,
    view_cadence: Cadence,
    link_cadence: Cadence,
}

impl<'a> RunScorer<'a> {
    /// One recorder per fleet member of `scenario`, in fleet order; a trace
    /// at the scenario's trace rate when `trace`.
    pub fn new(scenario: &Scenario, trace: bool, observer: Option<&'a mut dyn RunObserver>) -> RunScorer<'a> {
        RunScorer::of_members(scenario, &scenario.members(), trace, observer)
    }

    /// One recorder per member of `members` (a share of the fleet, in
    /// fleet order). A runtime may score each share on its own thread when
    /// no pass keeps rows, then [`absorb`](RunScorer::absorb) the shares
    /// in fleet order: each vehicle's recorder sees the same calls in the
    /// same order, so the metrics are the same as one scorer's.
    pub fn of_members(
        scenario: &Scenario,
        members: &[FleetMember],
        trace: bool,
        observer: Option<&'a mut dyn RunObserver>,
    ) -> RunScorer<'a> {
        let vehicles = members
            .iter()
            .map(|m| ScoredVehicle {
                reference: scenario.reference(m),
                clock: scenario.vehicle_config(m).clock,
                recorder: VehicleRecorder::new(m.id, scenario.metrics.band_m, scenario.metrics.settle_band_m),
            })
            .collect::<Vec<_>>();
        let index_of = vehicles.iter().enumerate().map(|(i, v)| (v.recorder.id, i)).collect();
        let view_cadence = Cadence::from_rate_hz(observer.as_ref().map_or(0.0, |o| o.rows_per_s()));
        RunScorer {
            vehicles,
            index_of,
            divergence_m: scenario.metrics.divergence_m,
            expect_failsafe: scenario.metrics.expect_failsafe,
            diverged: false,
            trace: trace.then(Trace::default),
            trace_cadence: Cadence::from_rate_hz(scenario.metrics.trace_rate_hz),
            observer,
            view_cadence,
            link_cadence: Cadence::from_period(LINK_STATS_PERIOD),
        }
    }

    /// Takes over the vehicles of `share`, a scorer of the members that
    /// follow this one's in fleet order (see [`RunScorer::of_members`]),
    /// and whether any of them diverged.
    pub fn absorb(&mut self, share: RunScorer<'_>) {
        for v in share.vehicles {
            self.index_of.insert(v.recorder.id, self.vehicles.len());
            self.vehicles.push(v);
        }
        self.diverged |= share.diverged;
    }

    /// Vehicle `id`'s recorder (a runtime that counts packets as they cross).
    pub fn recorder_mut(&mut self, id: VehicleId) -> Option<&mut VehicleRecorder> {
        self.vehicle_mut(id).map(|v| &mut v.recorder)
    }

    fn vehicle_mut(&mut self, id: VehicleId) -> Option<&mut ScoredVehicle> {
        let &i = self.index_of.get(&id)?;
        self.vehicles.get_mut(i)
    }

    /// The ground, at `issued` (run clock), predicted `position_m` for `at`
    /// (run clock) for vehicle `id`, and stamped the command to act at
    /// `at_vehicle` (vehicle clock).
    pub fn on_prediction(
        &mut self,
        id: VehicleId,
        issued: Time,
        at: Time,
        at_vehicle: Time,
        position_m: Vector3<f64>,
    ) {
        if let Some(v) = self.vehicle_mut(id) {
            v.recorder.on_command_issued(issued, at);
            v.recorder.on_prediction(at, position_m);
            v.recorder.on_apply_time(at_vehicle, v.clock.vehicle_from_true(at));
        }
    }

    /// Whether the scoring pass at `now` keeps rows (a trace row or an
    /// observer's): only then does it read the ground's records and the
    /// vehicles' views, so a runtime may leave them out otherwise.
    pub fn wants_rows(&self, now: Time) -> bool {
        (self.trace.is_some() && self.trace_cadence.is_due(now))
            || (self.observer.is_some() && self.view_cadence.is_due(now))
    }

    /// One scoring pass at `now` (run clock): `truth_of(id)` gives each
    /// vehicle's latest truth (if any yet), and `record_of(id)` the ground's
    /// latest record, asked only for a pass that keeps rows
    /// ([`RunScorer::wants_rows`]): a record is 600 bytes, and most passes
    /// only score.
    /// Returns true once a vehicle has diverged (the run then ends).
    pub fn sample(
        &mut self,
        now: Time,
        mut truth_of: impl FnMut(VehicleId) -> Option<TruthSample>,
        mut record_of: impl FnMut(VehicleId) -> Option<TickRecord>,
    ) -> bool {
        let trace_due = self.trace.is_some() && self.trace_cadence.is_due(now);
        let view_due = self.observer.is_some() && self.view_cadence.is_due(now);
        for v in &mut self.vehicles {
            let Some(truth) = truth_of(v.recorder.id) else { continue };
            let reference = v.reference.sample(truth.now.as_secs_f64());
            self.diverged |= v.recorder.on_truth(
                truth.now,
                truth.now.as_secs_f64(),
                &truth.truth.position_m,
                &reference.position_m,
                self.divergence_m,
            );
            if let (true, Some(view)) = (trace_due || view_due, truth.view.as_ref()) {
                let record = record_of(v.recorder.id);
                let row = TraceRow::capture(
                    now.as_secs_f64(),
                    v.recorder.id,
                    &truth.truth,
                    view,
                    record.as_ref(),
                    v.recorder.last_prediction_error_m(),
                    Some(&reference),
                );
                if let Some(observer) = self.observer.as_mut().filter(|_| view_due) {
                    observer.on_row(&row);
                }
                if let Some(trace) = self.trace.as_mut().filter(|_| trace_due) {
                    trace.rows.push(row);
                }
            }
        }
        self.trace_cadence.advance(now);
        self.view_cadence.advance(now);
        self.diverged
    }

    /// Whether the observer wants link statistics at `now`.
    pub fn link_stats_due(&self, now: Time) -> bool {
        self.observer.is_some() && self.link_cadence.is_due(now)
    }

    /// The links' cumulative statistics at `now`, one entry per link pair:
    /// `Some(id)` for a vehicle's own lines (lockstep), `None` for a relay
    /// that carries every vehicle (live).
    pub fn on_link_stats(&mut self, now: Time, links: &[(Option<VehicleId>, LinkStats, LinkStats)]) {
        if let Some(observer) = self.observer.as_mut() {
            for (vehicle, forward, backward) in links {
                observer.on_link_stats(now.as_secs_f64(), *vehicle, forward, backward);
            }
        }
        self.link_cadence.advance(now);
    }

    /// The metrics and the trace. `finals(id)`: what the runtime knows of
    /// each vehicle at the end. The one stability rule: no vehicle diverged
    /// and none entered its failsafe unless the scenario expects it.
    pub fn finish(
        self,
        runtime: &str,
        scenario: &Scenario,
        duration_s: f64,
        mut finals: impl FnMut(VehicleId) -> VehicleFinal,
    ) -> RunOutput {
        let mut stable = !self.diverged;
        let mut vehicles = Vec::new();
        for v in self.vehicles {
            let mut recorder = v.recorder;
            let last = finals(recorder.id);
            if let Some(packets) = last.packets {
                recorder.packets = packets;
            }
            if last.counters.failsafe_events > 0 && !self.expect_failsafe {
                stable = false;
            }
            vehicles.push(recorder.finish(&last.counters, &last.link));
        }
        let mut metrics = RunMetrics {
            scenario: scenario.name.clone(),
            runtime: runtime.into(),
            duration_s,
            stable,
            settled: false,
            vehicles,
        };
        metrics.conclude();
        RunOutput { metrics, trace: self.trace }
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
