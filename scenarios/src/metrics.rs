//! Run metrics (SPEC section 7; issue 5 fixes the JSON names, which scripts
//! depend on): fed sample by sample by either runtime, so lockstep and live
//! runs are scored by the same code.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// The metrics JSON document.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunMetrics {
    pub scenario: String,
    /// `lockstep` or `live`.
    pub runtime: String,
    /// Simulated (lockstep) or wall-clock (live) seconds actually run.
    pub duration_s: f64,
    /// False on divergence, non-finite values or an unplanned failsafe.
    pub stable: bool,
    /// Stable, and every vehicle ended within the settle band
    /// (`metrics.settle_band_m`) of its reference.
    #[serde(default)]
    pub settled: bool,
    pub vehicles: Vec<VehicleMetrics>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct VehicleMetrics {
    pub id: u32,
    pub rms_position_m: [f64; 3],
    pub max_position_error_m: f64,
    pub final_position_error_m: f64,
    /// Time to enter and stay within the band, per axis; `None` if never.
    pub settling_time_s: [Option<f64>; 3],
    /// Peak excursion past the target, as a fraction of the initial error
    /// per axis (0 when the initial error is inside the band).
    pub overshoot: [f64; 3],
    pub prediction_error_rms_m: f64,
    pub saturation_time_s: f64,
    pub packets: PacketCounts,
    pub failsafe_events: u64,
    /// Largest error of the ground's clock estimate over the commands sent:
    /// the vehicle-clock apply time it stamped against the vehicle clock's
    /// true reading at that instant (SPEC section 3). Simulated vehicles
    /// only (`None` when the true clock is unknown, or before any command);
    /// in a spawned run it also holds the processes' start skew.
    #[serde(default)]
    pub clock_error_max_s: Option<f64>,
    /// The final position error (norm) is within the settle band.
    #[serde(default)]
    pub settled: bool,
    /// Time to enter and stay within the settle band (norm); `None` if never.
    #[serde(default)]
    pub settle_time_s: Option<f64>,
    /// Every packet that did not do its job, by reason, in both directions.
    #[serde(default)]
    pub drops: DropCounts,
    /// Commands that acted at their apply time, over those that reached the
    /// vehicle valid (`None` before any arrived).
    #[serde(default)]
    pub cmd_on_time_fraction: Option<f64>,
    /// The playout delay (apply time minus issue time) over the run.
    #[serde(default)]
    pub playout_delay: Option<PlayoutMetrics>,
    /// One-way delays the ground measured: command issue to arrival.
    #[serde(default)]
    pub forward_delay: Option<DelayPercentiles>,
    /// State sample to receipt.
    #[serde(default)]
    pub backward_delay: Option<DelayPercentiles>,
}

/// Why packets did not do their job, per direction (SPEC section 3: every
/// drop has a named counter). `*_reordered` and `cmd_late` are not drops:
/// reordered packets are used, late commands acted (late).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default)]
pub struct DropCounts {
    /// Forward: sent but never received (lost in the network).
    pub cmd_lost: u64,
    /// Refused on receipt: bad signature, replayed, malformed (live only).
    pub cmd_rejected: u64,
    /// Refused: non-finite or apply time too far ahead.
    pub cmd_invalid: u64,
    /// Same sequence as one already received.
    pub cmd_duplicate: u64,
    /// Sequence below the duplicate window: too old to tell.
    pub cmd_stale: u64,
    /// Arrived after its apply time with a later command already acting.
    pub cmd_late_dropped: u64,
    /// Came due in the same step as a later one, or during a failsafe.
    pub cmd_superseded: u64,
    /// Arrived behind a higher sequence and still acted in order (not a drop).
    pub cmd_reordered: u64,
    /// Arrived after its apply time and acted at once (late, not dropped).
    pub cmd_late: u64,
    /// Recovered from a later command's repeats (its own packet lost or
    /// slower): part of the received commands, not a drop.
    pub cmd_recovered: u64,
    /// Refused: a Fly command while the vehicle was disarmed (before its
    /// Arm, after a disarm or a touchdown).
    pub cmd_disarmed: u64,
    /// Refused: from a ground not holding the vehicle's control lease.
    pub cmd_not_in_control: u64,
    /// Clamped to the vehicle's envelope and acted so (not a drop).
    pub cmd_clamped: u64,
    /// Backward: sampled but never received (lost in the network).
    pub state_lost: u64,
    /// Refused on receipt: bad signature, replayed, malformed (live only).
    pub state_rejected: u64,
    /// Non-finite contents.
    pub state_invalid: u64,
    /// A sequence already received.
    pub state_duplicate: u64,
    /// Arrived reordered and not used by the predictor, which already had a
    /// state sampled after it (measured): every state older than the newest
    /// received, or with `ground.measurement_hold` only those that came
    /// after their hold.
    pub state_reordered: u64,
}

/// The playout delay over a run [s].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlayoutMetrics {
    pub start_s: f64,
    pub final_s: f64,
    pub max_s: f64,
    /// Times the chapter-5 certificate capped the playout delay below what
    /// the measured delays asked for (entries into the capped state).
    #[serde(default)]
    pub cap_events: u64,
}

/// Percentiles of measured one-way delays [s].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DelayPercentiles {
    pub samples: u64,
    pub p50_s: f64,
    pub p90_s: f64,
    pub p99_s: f64,
    pub p99_5_s: f64,
    pub max_s: f64,
}

impl DelayPercentiles {
    pub fn of(histogram: &teleop_ground::DelayHistogram) -> Option<DelayPercentiles> {
        DelayPercentiles::from_summary(&histogram.summary())
    }

    /// From the wire's summary (a ground node's record); `None` without samples.
    pub fn from_summary(d: &teleop_protocol::DelaySummary) -> Option<DelayPercentiles> {
        (d.samples > 0).then(|| DelayPercentiles {
            samples: d.samples,
            p50_s: d.p50.as_secs_f64(),
            p90_s: d.p90.as_secs_f64(),
            p99_s: d.p99.as_secs_f64(),
            p99_5_s: d.p99_5.as_secs_f64(),
            max_s: d.max.as_secs_f64(),
        })
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PacketCounts {
    pub cmd_sent: u64,
    pub cmd_applied: u64,
    pub cmd_late: u64,
    pub cmd_lost: u64,
    pub state_sent: u64,
    pub state_received: u64,
}

/// Accumulates one vehicle's tracking and prediction errors.
#[derive(Debug, Clone)]
pub struct VehicleScore {
    band_m: f64,
    settle_band_m: f64,
    /// Last time the error norm was outside the settle band.
    last_outside_settle_s: Option<f64>,
    samples: u64,
    sum_sq: Vector3<f64>,
    max_error_m: f64,
    last_error_m: Vector3<f64>,
    initial_error_m: Option<Vector3<f64>>,
    /// Most positive excursion past the target along the initial error's
    /// direction, per axis.
    overshoot_m: Vector3<f64>,
    /// Last time each axis was outside the band (`None`: never).
    last_outside_s: [Option<f64>; 3],
    first_time_s: Option<f64>,
    pred_sum_sq: f64,
    pred_samples: u64,
    non_finite: bool,
}

impl VehicleScore {
    /// `band_m`: the thesis's per-axis settling band; `settle_band_m`: the
    /// band (error norm) of the `settled` verdict.
    pub fn new(band_m: f64, settle_band_m: f64) -> VehicleScore {
        VehicleScore {
            band_m,
            settle_band_m,
            last_outside_settle_s: None,
            samples: 0,
            sum_sq: Vector3::zeros(),
            max_error_m: 0.0,
            last_error_m: Vector3::zeros(),
            initial_error_m: None,
            overshoot_m: Vector3::zeros(),
            last_outside_s: [None; 3],
            first_time_s: None,
            pred_sum_sq: 0.0,
            pred_samples: 0,
            non_finite: false,
        }
    }

    /// One tracking sample at `t_s`: true position against the reference.
    pub fn on_tracking(&mut self, t_s: f64, position_m: &Vector3<f64>, reference_m: &Vector3<f64>) {
        // error = position - reference: its sign against the initial error
        // tells overshoot (crossing to the other side of the target).
        let error = position_m - reference_m;
        if !error.iter().all(|v| v.is_finite()) {
            self.non_finite = true;
            return;
        }
        self.first_time_s.get_or_insert(t_s);
        let initial = *self.initial_error_m.get_or_insert(error);
        self.samples += 1;
        self.sum_sq += error.component_mul(&error);
        self.max_error_m = self.max_error_m.max(error.norm());
        self.last_error_m = error;
        if error.norm() > self.settle_band_m {
            self.last_outside_settle_s = Some(t_s);
        }
        for axis in 0..3 {
            if error[axis].abs() > self.band_m {
                self.last_outside_s[axis] = Some(t_s);
            }
            let past = -error[axis] * initial[axis].signum();
            self.overshoot_m[axis] = self.overshoot_m[axis].max(past);
        }
    }

    /// One prediction sample: the predicted position for an instant against
    /// the true position at that instant.
    pub fn on_prediction(&mut self, predicted_m: &Vector3<f64>, true_m: &Vector3<f64>) {
        let e = (predicted_m - true_m).norm();
        if e.is_finite() {
            self.pred_sum_sq += e * e;
            self.pred_samples += 1;
        } else {
            self.non_finite = true;
        }
    }

    pub fn current_error_m(&self) -> f64 {
        self.last_error_m.norm()
    }

    pub fn non_finite(&self) -> bool {
        self.non_finite
    }

    pub fn max_error_m(&self) -> f64 {
        self.max_error_m
    }

    /// The vehicle's metrics; counters and saturation come from the cores.
    pub fn finish(
        &self,
        id: u32,
        saturation_time_s: f64,
        packets: PacketCounts,
        failsafe_events: u64,
    ) -> VehicleMetrics {
        let n = self.samples.max(1) as f64;
        let rms = (self.sum_sq / n).map(f64::sqrt);
        let start = self.first_time_s.unwrap_or(0.0);
        let initial = self.initial_error_m.unwrap_or_else(Vector3::zeros);
        let mut settling = [None; 3];
        let mut overshoot = [0.0; 3];
        for axis in 0..3 {
            settling[axis] = if self.samples == 0 || self.last_error_m[axis].abs() > self.band_m {
                None
            } else {
                Some(self.last_outside_s[axis].map_or(0.0, |t| t - start))
            };
            if initial[axis].abs() > self.band_m {
                overshoot[axis] = self.overshoot_m[axis].max(0.0) / initial[axis].abs();
            }
        }
        let settled = self.samples > 0 && !self.non_finite && self.last_error_m.norm() <= self.settle_band_m;
        VehicleMetrics {
            id,
            settled,
            settle_time_s: settled.then(|| self.last_outside_settle_s.map_or(0.0, |t| t - start)),
            drops: DropCounts::default(),
            cmd_on_time_fraction: None,
            playout_delay: None,
            forward_delay: None,
            backward_delay: None,
            rms_position_m: [rms.x, rms.y, rms.z],
            max_position_error_m: self.max_error_m,
            final_position_error_m: self.last_error_m.norm(),
            settling_time_s: settling,
            overshoot,
            prediction_error_rms_m: (self.pred_sum_sq / self.pred_samples.max(1) as f64).sqrt(),
            saturation_time_s,
            packets,
            failsafe_events,
            clock_error_max_s: None,
        }
    }
}

impl RunMetrics {
    /// The headline verdict: `settled`, `stable, not settled` or `UNSTABLE`.
    pub fn verdict(&self) -> &'static str {
        match (self.stable, self.settled) {
            (false, _) => "UNSTABLE",
            (true, true) => "settled",
            (true, false) => "stable, not settled",
        }
    }

    /// Sets the run's `settled` verdict from its vehicles' (and `stable`).
    pub fn conclude(&mut self) {
        self.settled = self.stable && !self.vehicles.is_empty() && self.vehicles.iter().all(|v| v.settled);
    }

    /// The metrics table printed by `teleop run`.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut out = String::new();
        let _ = writeln!(
            out,
            "scenario {} ({} runtime, {:.2} s): {}",
            self.scenario,
            self.runtime,
            self.duration_s,
            self.verdict()
        );
        let fmt_opt = |v: Option<f64>| v.map_or("never".to_string(), |t| format!("{t:.2}"));
        for v in &self.vehicles {
            let _ = writeln!(out, "vehicle {}", v.id);
            let _ = writeln!(out, "  {:<28}{:>10}{:>10}{:>10}", "", "x", "y", "z");
            let r = v.rms_position_m.map(|x| readable(x, 4));
            let _ = writeln!(out, "  {:<28}{:>10}{:>10}{:>10}", "rms position error (m)", r[0], r[1], r[2]);
            let s = v.settling_time_s;
            let _ = writeln!(
                out,
                "  {:<28}{:>10}{:>10}{:>10}",
                "settling time (s)",
                fmt_opt(s[0]),
                fmt_opt(s[1]),
                fmt_opt(s[2])
            );
            let o = v.overshoot.map(|x| readable(x * 100.0, 1));
            let _ =
                writeln!(out, "  {:<28}{:>9}%{:>9}%{:>9}%", "overshoot (of initial error)", o[0], o[1], o[2]);
            let _ = writeln!(
                out,
                "  max / final position error  {} / {} m",
                readable(v.max_position_error_m, 4),
                readable(v.final_position_error_m, 4)
            );
            let _ = writeln!(out, "  prediction error rms        {:.3e} m", v.prediction_error_rms_m);
            let _ = writeln!(out, "  saturation time             {:.3} s", v.saturation_time_s);
            let p = v.packets;
            let _ = writeln!(
                out,
                "  commands sent/applied/late/lost  {}/{}/{}/{}   states sent/received  {}/{}",
                p.cmd_sent, p.cmd_applied, p.cmd_late, p.cmd_lost, p.state_sent, p.state_received
            );
            let d = v.drops;
            let _ = writeln!(
                out,
                "  commands dropped: lost {} rejected {} invalid {} duplicate {} stale {} late {} superseded {} disarmed {} not-in-control {}   (reordered {} acted in order, late {} acted late, recovered {} from repeats, clamped {} acted clamped)",
                d.cmd_lost, d.cmd_rejected, d.cmd_invalid, d.cmd_duplicate, d.cmd_stale, d.cmd_late_dropped,
                d.cmd_superseded, d.cmd_disarmed, d.cmd_not_in_control, d.cmd_reordered, d.cmd_late, d.cmd_recovered,
                d.cmd_clamped
            );
            let _ = writeln!(
                out,
                "  states dropped:   lost {} rejected {} invalid {} duplicate {}   (reordered {} measured, not used)",
                d.state_lost, d.state_rejected, d.state_invalid, d.state_duplicate, d.state_reordered
            );
            if let Some(f) = v.cmd_on_time_fraction {
                let _ =
                    writeln!(out, "  commands on time            {:.2} % of those that arrived", f * 100.0);
            }
            if let Some(p) = v.playout_delay {
                let _ = writeln!(
                    out,
                    "  playout delay start/final/max  {:.1} / {:.1} / {:.1} ms (capped at the certified bound {} times)",
                    p.start_s * 1e3,
                    p.final_s * 1e3,
                    p.max_s * 1e3,
                    p.cap_events
                );
            }
            for (name, d) in [("forward", v.forward_delay), ("backward", v.backward_delay)] {
                if let Some(d) = d {
                    let _ = writeln!(
                        out,
                        "  {name:<8} delay p50/p90/p99/p99.5/max  {:.1} / {:.1} / {:.1} / {:.1} / {:.1} ms ({} samples)",
                        d.p50_s * 1e3,
                        d.p90_s * 1e3,
                        d.p99_s * 1e3,
                        d.p99_5_s * 1e3,
                        d.max_s * 1e3,
                        d.samples
                    );
                }
            }
            let settle = match (v.settled, v.settle_time_s) {
                (true, Some(t)) => format!("settled after {t:.2} s"),
                _ => "not settled".to_string(),
            };
            let _ = writeln!(out, "  settle band                 {settle}");
            let _ = writeln!(out, "  failsafe events             {}", v.failsafe_events);
            if let Some(error_s) = v.clock_error_max_s {
                let _ = writeln!(out, "  clock estimate error max    {:.3} ms", error_s * 1e3);
            }
        }
        out
    }
}

/// `value` with `decimals` places, or in scientific notation beyond 1e6 in
/// size, so a diverged run's figures keep the summary's columns.
fn readable(value: f64, decimals: usize) -> String {
    if value.is_finite() && value.abs() >= 1e6 {
        format!("{value:.2e}")
    } else {
        format!("{value:.decimals$}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn settling_overshoot_and_rms_of_a_known_signal() {
        // x goes 0 -> 1.2 -> 1.0 against a target of 1.0: initial error -1,
        // peak 0.2 past the target (20 % overshoot), settled from t = 3.
        let mut s = VehicleScore::new(0.02, 0.05);
        let target = Vector3::new(1.0, 0.0, 0.0);
        let path = [(0.0, 0.0), (1.0, 1.2), (2.0, 1.05), (3.0, 1.01), (4.0, 1.0)];
        for (t, x) in path {
            s.on_tracking(t, &Vector3::new(x, 0.0, 0.0), &target);
        }
        let m = s.finish(1, 0.0, PacketCounts::default(), 0);
        assert!((m.overshoot[0] - 0.2).abs() < 1e-12);
        assert_eq!(m.settling_time_s[0], Some(2.0));
        assert_eq!(m.settling_time_s[1], Some(0.0));
        let expected_rms = ((1.0 + 0.04 + 0.0025 + 0.0001) / 5.0f64).sqrt();
        assert!((m.rms_position_m[0] - expected_rms).abs() < 1e-12);
        assert_eq!(m.overshoot[1], 0.0);
        assert!((m.max_position_error_m - 1.0).abs() < 1e-12);
    }

    #[test]
    fn never_settling_is_null_and_non_finite_is_flagged() {
        let mut s = VehicleScore::new(0.02, 0.05);
        s.on_tracking(0.0, &Vector3::new(1.0, 0.0, 0.0), &Vector3::zeros());
        s.on_tracking(1.0, &Vector3::new(0.5, 0.0, 0.0), &Vector3::zeros());
        assert_eq!(s.finish(1, 0.0, PacketCounts::default(), 0).settling_time_s[0], None);
        s.on_tracking(2.0, &Vector3::new(f64::NAN, 0.0, 0.0), &Vector3::zeros());
        assert!(s.non_finite());
        let json = serde_json::to_string(&s.finish(1, 0.0, PacketCounts::default(), 0)).unwrap();
        assert!(json.contains("\"settling_time_s\":[null,0.0,0.0]"), "{json}");
    }

    #[test]
    fn a_diverged_runs_figures_keep_their_columns() {
        assert_eq!(readable(0.123456, 4), "0.1235");
        assert_eq!(readable(2.54e28, 4), "2.54e28");
        assert_eq!(readable(-3.0e7, 1), "-3.00e7");
        assert_eq!(readable(f64::INFINITY, 4), "inf");
        assert!(readable(6.4e31, 1).len() <= 9, "fits the overshoot column");
    }
}
