//! The trace: a CSV time series of one run (issue 5): true state, the state
//! as received, the prediction, the reference, the command and the motors.
//! Numbers are written with Rust's shortest round-trip formatting, so the
//! same run gives the same bytes.

use nalgebra::Vector3;
use teleop_ground::controllers::ReferenceSample;
use teleop_ground::station::TickRecord;
use teleop_protocol::{LinkStats, Time, VehicleMode};
use teleop_vehicle::frames::euler_zyx_from_world_from_body;
use teleop_vehicle::{RigidBodyState, VehicleCore, Wrench};

/// What the trace reads from a vehicle, whichever runtime holds it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleView {
    /// The wrench acting on the plant (after mixing and saturation).
    pub applied: Wrench,
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: VehicleMode,
}

impl VehicleView {
    pub fn of(core: &VehicleCore) -> VehicleView {
        VehicleView {
            applied: core.applied_wrench(),
            motor_speeds_rad_s: core.motor_speeds_rad_s(),
            mode: core.mode(),
        }
    }
}

/// One row per vehicle per trace period.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceRow {
    pub t_s: f64,
    pub id: u32,
    pub true_position_m: Vector3<f64>,
    pub true_velocity_m_s: Vector3<f64>,
    pub true_euler_zyx_rad: Vector3<f64>,
    pub measured_position_m: Option<Vector3<f64>>,
    pub measured_euler_zyx_rad: Option<Vector3<f64>>,
    /// The measurement's sample time on the ground clock, seconds.
    pub measured_sample_time_s: Option<f64>,
    pub predicted_position_m: Option<Vector3<f64>>,
    pub predicted_euler_zyx_rad: Option<Vector3<f64>>,
    /// The latest prediction scored: the distance between the position
    /// predicted for an instant and the true position at that instant.
    pub prediction_error_m: Option<f64>,
    /// The reference at `t_s` (not at the command's apply time).
    pub reference_position_m: Option<Vector3<f64>>,
    pub reference_yaw_rad: Option<f64>,
    pub thrust_n: f64,
    pub torque_body_nm: Vector3<f64>,
    pub motor_speeds_rad_s: [f64; 4],
    pub mode: String,
    /// The playout delay of the latest command (apply minus issue time), s.
    pub playout_delay_s: Option<f64>,
    /// Whether the chapter-5 certificate holds the playout delay at its
    /// bound, and how many times it entered that state so far.
    pub playout_capped: Option<(bool, u64)>,
}

impl TraceRow {
    /// A row from the cores' current state.
    pub fn capture(
        t_s: f64,
        id: u32,
        truth: &RigidBodyState,
        vehicle: &VehicleView,
        record: Option<&TickRecord>,
        prediction_error_m: Option<f64>,
        reference: Option<&ReferenceSample>,
    ) -> TraceRow {
        let applied = vehicle.applied;
        let measured = record.map(|r| RigidBodyState::from_wire(&r.measurement));
        let predicted = record.map(|r| r.predicted);
        TraceRow {
            t_s,
            id,
            true_position_m: truth.position_m,
            true_velocity_m_s: truth.velocity_m_s,
            true_euler_zyx_rad: euler_zyx_from_world_from_body(&truth.world_from_body),
            measured_position_m: measured.map(|m| m.position_m),
            measured_euler_zyx_rad: measured.map(|m| euler_zyx_from_world_from_body(&m.world_from_body)),
            measured_sample_time_s: record.map(|r| r.measurement_sample_time_ground.as_secs_f64()),
            predicted_position_m: predicted.map(|p| p.position_m),
            predicted_euler_zyx_rad: predicted.map(|p| euler_zyx_from_world_from_body(&p.world_from_body)),
            prediction_error_m,
            reference_position_m: reference.map(|r| r.position_m),
            reference_yaw_rad: reference.map(|r| r.yaw_rad),
            thrust_n: applied.thrust_n,
            torque_body_nm: applied.torque_body_nm,
            motor_speeds_rad_s: vehicle.motor_speeds_rad_s,
            mode: format!("{:?}", vehicle.mode),
            playout_delay_s: record.map(|r| (r.apply_at_ground.saturating_sub(r.now_ground)).as_secs_f64()),
            playout_capped: record.map(|r| (r.playout_capped, r.playout_cap_events)),
        }
    }
}

/// A run's rows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Trace {
    pub rows: Vec<TraceRow>,
}

const HEADER: &str = "t_s,id,\
true_x_m,true_y_m,true_z_m,true_vx_m_s,true_vy_m_s,true_vz_m_s,true_roll_rad,true_pitch_rad,true_yaw_rad,\
meas_x_m,meas_y_m,meas_z_m,meas_roll_rad,meas_pitch_rad,meas_yaw_rad,meas_sample_time_s,\
pred_x_m,pred_y_m,pred_z_m,pred_roll_rad,pred_pitch_rad,pred_yaw_rad,pred_error_m,\
ref_x_m,ref_y_m,ref_z_m,ref_yaw_rad,\
thrust_n,torque_x_nm,torque_y_nm,torque_z_nm,motor1_rad_s,motor2_rad_s,motor3_rad_s,motor4_rad_s,mode,playout_delay_s,\
playout_capped,playout_cap_events";

impl Trace {
    /// The CSV text: a header line, then one line per row. Missing values
    /// (no measurement yet) are empty cells.
    pub fn to_csv(&self) -> String {
        let mut out = String::with_capacity(64 + self.rows.len() * 400);
        out.push_str(HEADER);
        out.push('\n');
        for r in &self.rows {
            let mut cells: Vec<String> = vec![r.t_s.to_string(), r.id.to_string()];
            let v3 = |cells: &mut Vec<String>, v: Option<Vector3<f64>>| match v {
                Some(v) => cells.extend(v.iter().map(|x| x.to_string())),
                None => cells.extend(std::iter::repeat_n(String::new(), 3)),
            };
            let opt = |cells: &mut Vec<String>, v: Option<f64>| {
                cells.push(v.map(|x| x.to_string()).unwrap_or_default())
            };
            v3(&mut cells, Some(r.true_position_m));
            v3(&mut cells, Some(r.true_velocity_m_s));
            v3(&mut cells, Some(r.true_euler_zyx_rad));
            v3(&mut cells, r.measured_position_m);
            v3(&mut cells, r.measured_euler_zyx_rad);
            opt(&mut cells, r.measured_sample_time_s);
            v3(&mut cells, r.predicted_position_m);
            v3(&mut cells, r.predicted_euler_zyx_rad);
            opt(&mut cells, r.prediction_error_m);
            v3(&mut cells, r.reference_position_m);
            opt(&mut cells, r.reference_yaw_rad);
            cells.push(r.thrust_n.to_string());
            v3(&mut cells, Some(r.torque_body_nm));
            cells.extend(r.motor_speeds_rad_s.iter().map(|x| x.to_string()));
            cells.push(r.mode.clone());
            opt(&mut cells, r.playout_delay_s);
            match r.playout_capped {
                Some((capped, entries)) => {
                    cells.push(u8::from(capped).to_string());
                    cells.push(entries.to_string());
                }
                None => cells.extend(std::iter::repeat_n(String::new(), 2)),
            }
            out.push_str(&cells.join(","));
            out.push('\n');
        }
        out
    }

    pub fn column_names() -> Vec<&'static str> {
        HEADER.split(',').collect()
    }
}

/// Watches a run as it goes (the Rerun log): rows at its own rate, link
/// statistics about once a second. Both runtimes feed it the same way, from
/// the same [`TraceRow`]s as the trace. `Send`, so that a scorer (which
/// holds it) may run on a lockstep shard's thread.
pub trait RunObserver: Send {
    /// Rows per second wanted: the runtimes decimate to it (they sample at
    /// most once per plant step).
    fn rows_per_s(&self) -> f64;
    fn on_row(&mut self, row: &TraceRow);
    /// Cumulative netsim statistics at `t_s`, per vehicle in lockstep (each
    /// vehicle has its own delay lines) and `None` live (the relay's lines
    /// carry every vehicle).
    fn on_link_stats(&mut self, t_s: f64, vehicle: Option<u32>, forward: &LinkStats, backward: &LinkStats);
}

/// Period of [`RunObserver::on_link_stats`] calls.
pub const LINK_STATS_PERIOD: Time = Time::from_millis(1000);

/// A periodic deadline on a run's clock: due at 0, then every period.
#[derive(Debug, Clone, Copy)]
pub struct Cadence {
    period: Time,
    next: Time,
}

impl Cadence {
    /// `rate_hz` must be positive (the scenario and the CLI check it); a
    /// non-positive or non-finite rate is due at every call.
    pub fn from_rate_hz(rate_hz: f64) -> Cadence {
        let period =
            if rate_hz.is_finite() && rate_hz > 0.0 { Time::from_secs_f64(1.0 / rate_hz) } else { Time(0) };
        Cadence { period, next: Time::ZERO }
    }

    pub fn from_period(period: Time) -> Cadence {
        Cadence { period, next: Time::ZERO }
    }

    /// Whether `now` has reached the deadline (does not advance it).
    pub fn is_due(&self, now: Time) -> bool {
        now >= self.next
    }

    /// Moves the deadline one period on, if due.
    pub fn advance(&mut self, now: Time) {
        if self.is_due(now) {
            self.next += self.period;
        }
    }
}
