//! Per-vehicle scoring shared by both runtimes: tracking against the
//! reference, predictions against the truth at their instant, packet counts.
//! The runtimes only decide when to call it (lockstep: every plant step in
//! virtual time; live: a sampling loop on the wall clock).

use crate::metrics::{
    DelayPercentiles, DropCounts, PacketCounts, PlayoutMetrics, VehicleMetrics, VehicleScore,
};
use nalgebra::Vector3;
use std::collections::VecDeque;
use teleop_ground::station::StationCore;
use teleop_protocol::{GroundCounters, Time, VehicleCounters};

/// Scores one vehicle of a run.
#[derive(Debug, Clone)]
pub struct VehicleRecorder {
    pub id: u32,
    score: VehicleScore,
    /// Predictions waiting for the truth at their instant: (time, position).
    pending_predictions: VecDeque<(Time, Vector3<f64>)>,
    /// The previous truth sample, to interpolate predictions between samples.
    previous_truth: Option<(Time, Vector3<f64>)>,
    last_prediction_error_m: Option<f64>,
    /// Largest clock estimate error seen, see [`VehicleRecorder::on_apply_time`].
    clock_error_max: Option<Time>,
    /// Counted by the runtime as packets cross its links.
    pub packets: PacketCounts,
    /// Playout delay (apply time minus issue time) of the first, latest and
    /// largest command, from [`VehicleRecorder::on_command_issued`].
    playout: Option<PlayoutMetrics>,
}

/// What a runtime knows of one vehicle's link at the end of a run, besides
/// the vehicle's own counters.
#[derive(Debug, Clone, Copy, Default)]
pub struct LinkReport {
    /// The ground's counters for the vehicle.
    pub ground: GroundCounters,
    /// Commands still on the forward link (not lost).
    pub cmd_in_flight: u64,
    /// States still on the backward link (not lost).
    pub state_in_flight: u64,
    /// Packets the vehicle refused on receipt (authentication, decoding).
    pub cmd_rejected: u64,
    /// Packets the ground refused on receipt.
    pub state_rejected: u64,
    /// The ground's measured one-way delays, where the runtime has them.
    pub forward_delay: Option<DelayPercentiles>,
    pub backward_delay: Option<DelayPercentiles>,
}

impl LinkReport {
    /// The ground-side part, read off an in-process station.
    pub fn from_station(station: &StationCore, id: u32) -> LinkReport {
        let (forward_delay, backward_delay) = station
            .delay_histograms(id)
            .map_or((None, None), |(f, b)| (DelayPercentiles::of(f), DelayPercentiles::of(b)));
        LinkReport {
            ground: station.vehicle_stats(id).unwrap_or_default(),
            forward_delay,
            backward_delay,
            ..LinkReport::default()
        }
    }
}

impl VehicleRecorder {
    pub fn new(id: u32, band_m: f64, settle_band_m: f64) -> VehicleRecorder {
        VehicleRecorder {
            id,
            score: VehicleScore::new(band_m, settle_band_m),
            pending_predictions: VecDeque::new(),
            previous_truth: None,
            last_prediction_error_m: None,
            clock_error_max: None,
            packets: PacketCounts::default(),
            playout: None,
        }
    }

    /// The ground issued a command at `issue_time` to act at `apply_at` (both
    /// ground clock): its playout delay.
    pub fn on_command_issued(&mut self, issue_time: Time, apply_at: Time) {
        let delay_s = apply_at.saturating_sub(issue_time).as_secs_f64();
        let p = self.playout.get_or_insert(PlayoutMetrics {
            start_s: delay_s,
            final_s: delay_s,
            max_s: delay_s,
            cap_events: 0,
        });
        p.final_s = delay_s;
        p.max_s = p.max_s.max(delay_s);
    }

    /// The ground predicted `predicted_position_m` for `at` (true time).
    pub fn on_prediction(&mut self, at: Time, predicted_position_m: Vector3<f64>) {
        self.pending_predictions.push_back((at, predicted_position_m));
    }

    /// A command was stamped to act at `estimated` on the vehicle clock, for
    /// an instant at which that clock truly reads `true_reading`: the
    /// difference is the ground's clock estimate error (SPEC section 3).
    pub fn on_apply_time(&mut self, estimated: Time, true_reading: Time) {
        // Saturating: in a spawned run `estimated` comes off the network.
        let error = estimated.saturating_sub(true_reading).abs();
        self.clock_error_max = Some(self.clock_error_max.map_or(error, |e| e.max(error)));
    }

    /// One truth sample at true time `now` (`t_s` seconds into the run);
    /// scores tracking and every prediction whose instant has passed.
    /// Returns true when the run has diverged (error beyond `divergence_m`
    /// or non-finite).
    pub fn on_truth(
        &mut self,
        now: Time,
        t_s: f64,
        truth_position_m: &Vector3<f64>,
        reference_position_m: &Vector3<f64>,
        divergence_m: f64,
    ) -> bool {
        self.score.on_tracking(t_s, truth_position_m, reference_position_m);
        while let Some(&(at, predicted)) = self.pending_predictions.front() {
            if at > now {
                break;
            }
            self.pending_predictions.pop_front();
            let true_at = interpolate(self.previous_truth, (now, *truth_position_m), at);
            self.score.on_prediction(&predicted, &true_at);
            self.last_prediction_error_m = Some((predicted - true_at).norm());
        }
        self.previous_truth = Some((now, *truth_position_m));
        self.score.non_finite() || self.score.current_error_m() > divergence_m
    }

    /// The latest scored prediction error, metres.
    pub fn last_prediction_error_m(&self) -> Option<f64> {
        self.last_prediction_error_m
    }

    /// The vehicle's metrics, with the vehicle's own counters and what the
    /// runtime knows of the link; packets still in flight are not lost.
    pub fn finish(&self, stats: &VehicleCounters, link: &LinkReport) -> VehicleMetrics {
        let mut packets = self.packets;
        packets.cmd_applied = stats.cmd_applied;
        packets.cmd_late = stats.cmd_late;
        // Every packet that reached the receiver was counted there, refused or not.
        // Recovered commands were counted received though their packets
        // were not: a packet lost and recovered is still lost in the network.
        let cmd_arrived = stats.cmd_received.saturating_sub(stats.cmd_recovered) + link.cmd_rejected;
        packets.cmd_lost = packets.cmd_sent.saturating_sub(cmd_arrived + link.cmd_in_flight);
        let state_arrived = packets.state_received + link.state_rejected;
        let g = &link.ground;
        let drops = DropCounts {
            cmd_lost: packets.cmd_lost,
            cmd_rejected: link.cmd_rejected,
            cmd_invalid: stats.cmd_invalid,
            cmd_duplicate: stats.cmd_duplicate,
            cmd_stale: stats.cmd_stale,
            cmd_late_dropped: stats.cmd_late_dropped,
            cmd_superseded: stats.cmd_superseded,
            cmd_reordered: stats.cmd_reordered,
            cmd_late: stats.cmd_late,
            cmd_recovered: stats.cmd_recovered,
            cmd_disarmed: stats.cmd_disarmed,
            cmd_not_in_control: stats.cmd_not_in_control,
            cmd_clamped: stats.cmd_clamped,
            state_lost: packets.state_sent.saturating_sub(state_arrived + link.state_in_flight),
            state_rejected: link.state_rejected,
            state_invalid: g.states_rejected,
            state_duplicate: g.states_duplicate,
            state_reordered: g.states_reordered,
        };
        let mut metrics = self.score.finish(self.id, stats.saturation_time_s, packets, stats.failsafe_events);
        metrics.clock_error_max_s = self.clock_error_max.map(Time::as_secs_f64);
        metrics.drops = drops;
        // Of the commands that reached the vehicle valid and whose fate is
        // decided (not still waiting in its buffer at the end): acted, or
        // never acted (superseded, late and dropped).
        let decided = stats.cmd_applied + stats.cmd_superseded + stats.cmd_late_dropped;
        metrics.cmd_on_time_fraction =
            (decided > 0).then(|| stats.cmd_applied.saturating_sub(stats.cmd_late) as f64 / decided as f64);
        metrics.playout_delay =
            self.playout.map(|p| PlayoutMetrics { cap_events: link.ground.playout_cap_events, ..p });
        metrics.forward_delay = link.forward_delay;
        metrics.backward_delay = link.backward_delay;
        metrics
    }
}

/// The position at `at`, linear between two truth samples.
fn interpolate(
    previous: Option<(Time, Vector3<f64>)>,
    current: (Time, Vector3<f64>),
    at: Time,
) -> Vector3<f64> {
    match previous {
        Some((t0, p0)) if t0 < current.0 && at >= t0 => {
            let s = (at - t0).as_secs_f64() / (current.0 - t0).as_secs_f64();
            p0 + (current.1 - p0) * s
        }
        _ => current.1,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predictions_are_scored_against_the_truth_interpolated_at_their_instant() {
        let mut r = VehicleRecorder::new(1, 0.02, 0.05);
        // Truth moves at 1 m/s along x; a prediction for t = 1.5 ms of
        // x = 1.5 mm is exact, one of 2.5 mm is 1 mm off.
        r.on_prediction(Time::from_micros(1_500), Vector3::new(0.0015, 0.0, 0.0));
        r.on_prediction(Time::from_micros(1_500), Vector3::new(0.0025, 0.0, 0.0));
        let reference = Vector3::zeros();
        for ms in 0..=2 {
            let x = ms as f64 * 1e-3;
            r.on_truth(Time::from_millis(ms), x, &Vector3::new(x, 0.0, 0.0), &reference, 10.0);
        }
        assert!((r.last_prediction_error_m().unwrap() - 1e-3).abs() < 1e-12);
        let m = r.finish(&VehicleCounters::default(), &LinkReport::default());
        // RMS of (0, 1 mm) is 1/sqrt(2) mm.
        assert!((m.prediction_error_rms_m - 1e-3 / 2f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn divergence_is_reported() {
        let mut r = VehicleRecorder::new(1, 0.02, 0.05);
        let far = Vector3::new(100.0, 0.0, 0.0);
        assert!(r.on_truth(Time::ZERO, 0.0, &far, &Vector3::zeros(), 50.0));
        assert!(!VehicleRecorder::new(1, 0.02, 0.05).on_truth(Time::ZERO, 0.0, &far, &far, 50.0));
    }
}
