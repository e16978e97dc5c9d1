//! Scoring of a live run, whichever way the nodes report (shared memory in
//! one process, telemetry across processes): the lockstep runtime's
//! recorders, trace and observer, fed from truth samples and the ground's
//! records on the wall clock.

use nalgebra::Vector3;
use teleop_ground::reference::ReferenceConfig;
use teleop_ground::station::TickRecord;
use teleop_protocol::{LinkStats, Time};
use teleop_scenarios::recorder::VehicleRecorder;
use teleop_scenarios::trace::{Cadence, RunObserver, Trace, TraceRow, VehicleView, LINK_STATS_PERIOD};
use teleop_scenarios::Scenario;
use teleop_vehicle::{RigidBodyState, SimClock};

/// One vehicle's latest truth, as its node reports it.
#[derive(Debug, Clone, Copy)]
pub struct TruthSample {
    /// True time of the sample on the run's clock.
    pub now: Time,
    pub truth: RigidBodyState,
    pub view: VehicleView,
}

struct ScoredVehicle {
    reference: ReferenceConfig,
    /// The simulated vehicle clock, to score the ground's clock estimate.
    clock: SimClock,
    recorder: VehicleRecorder,
}

/// Scores every vehicle of a live run.
pub struct LiveScorer<'a> {
    vehicles: Vec<ScoredVehicle>,
    divergence_m: f64,
    trace: Option<Trace>,
    trace_cadence: Cadence,
    observer: Option<&'a mut dyn RunObserver>,
    view_cadence: Cadence,
    link_cadence: Cadence,
}

impl<'a> LiveScorer<'a> {
    /// One recorder per fleet member of `scenario`, in fleet order.
    pub fn new(
        scenario: &Scenario,
        trace: bool,
        observer: Option<&'a mut dyn RunObserver>,
    ) -> LiveScorer<'a> {
        let vehicles = scenario
            .members()
            .iter()
            .map(|m| ScoredVehicle {
                reference: scenario.reference(m),
                clock: scenario.vehicle_config(m).clock,
                recorder: VehicleRecorder::new(m.id, scenario.metrics.band_m, scenario.metrics.settle_band_m),
            })
            .collect();
        let view_cadence = Cadence::from_rate_hz(observer.as_ref().map_or(0.0, |o| o.rows_per_s()));
        LiveScorer {
            vehicles,
            divergence_m: scenario.metrics.divergence_m,
            trace: trace.then(Trace::default),
            trace_cadence: Cadence::from_rate_hz(scenario.metrics.trace_rate_hz),
            observer,
            view_cadence,
            link_cadence: Cadence::from_period(LINK_STATS_PERIOD),
        }
    }

    /// The ground, at `issued` (run clock), predicted `position_m` for `at`
    /// (run clock) for vehicle `id`, and stamped the command to act at
    /// `at_vehicle` (vehicle clock).
    pub fn on_prediction(
        &mut self,
        id: u32,
        issued: Time,
        at: Time,
        at_vehicle: Time,
        position_m: Vector3<f64>,
    ) {
        if let Some(v) = self.vehicles.iter_mut().find(|v| v.recorder.id == id) {
            v.recorder.on_command_issued(issued, at);
            v.recorder.on_prediction(at, position_m);
            v.recorder.on_apply_time(at_vehicle, v.clock.vehicle_from_true(at));
        }
    }

    /// One sampling pass at `now` (run clock): `sample(id)` gives each
    /// vehicle's latest truth (if any yet) and the ground's latest record.
    /// Returns true when a vehicle has diverged.
    pub fn sample(
        &mut self,
        now: Time,
        mut sample: impl FnMut(u32) -> (Option<TruthSample>, Option<TickRecord>),
    ) -> bool {
        let trace_due = self.trace.is_some() && self.trace_cadence.is_due(now);
        let view_due = self.observer.is_some() && self.view_cadence.is_due(now);
        let mut diverged = false;
        for v in &mut self.vehicles {
            let (truth, record) = sample(v.recorder.id);
            let Some(truth) = truth else { continue };
            let reference = v.reference.sample(truth.now.as_secs_f64());
            diverged |= v.recorder.on_truth(
                truth.now,
                truth.now.as_secs_f64(),
                &truth.truth.position_m,
                &reference.position_m,
                self.divergence_m,
            );
            if trace_due || view_due {
                let row = TraceRow::capture(
                    now.as_secs_f64(),
                    v.recorder.id,
                    &truth.truth,
                    &truth.view,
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
        diverged
    }

    /// Whether the observer wants link statistics at `now`.
    pub fn link_stats_due(&self, now: Time) -> bool {
        self.observer.is_some() && self.link_cadence.is_due(now)
    }

    /// The relay's cumulative statistics at `now` (every vehicle's traffic).
    pub fn on_link_stats(&mut self, now: Time, forward: &LinkStats, backward: &LinkStats) {
        if let Some(observer) = self.observer.as_mut() {
            observer.on_link_stats(now.as_secs_f64(), None, forward, backward);
        }
        self.link_cadence.advance(now);
    }

    /// The recorders (fleet order) and the trace.
    pub fn finish(self) -> (Vec<VehicleRecorder>, Option<Trace>) {
        (self.vehicles.into_iter().map(|v| v.recorder).collect(), self.trace)
    }
}
