//! Rerun logging (issue 7): a [`RunObserver`] that logs a run to a live
//! viewer or an `.rrd` file, in both runtimes, and the ground node's view
//! (no truth there) through the same entities.
//!
//! Entities (world frame z up, SPEC section 1), per vehicle `v{id}`:
//! - `world/v{id}/{true,measured,predicted,reference}`: 3D transforms
//!   (`world_from_body`) carrying a "+" quadrotor shape (front arm, rotor 1
//!   on +x, drawn red); the reference carries its position and heading.
//!   The predicted pose is logged at the apply time it estimates.
//! - `world/v{id}/paths/{true,measured,predicted,reference}`: the last
//!   [`TRAIL_S`] seconds of each, as line strips.
//! - `plots/v{id}/...`: position error (x, y, z, norm), prediction error,
//!   measurement age (the backward delay plus sampling), thrust, body
//!   torques, motor speeds; `events/v{id}`: mode changes.
//! - `links/{forward,backward}[/v{id}]/...`: netsim delay percentiles and
//!   packet counts.
//!
//! Time: the `run_time` timeline, seconds since the run's start (lockstep:
//! virtual time; live: the wall clock since the start).

use anyhow::{bail, Context, Result};
use nalgebra::{UnitQuaternion, Vector3};
use std::collections::{BTreeMap, BTreeSet, VecDeque};
use std::path::{Path, PathBuf};
use std::str::FromStr;
use teleop_ground::station::TickRecord;
use teleop_protocol::{LinkStats, StatsSource};
use teleop_scenarios::trace::{RunObserver, TraceRow};
use teleop_vehicle::frames::{euler_zyx_from_world_from_body, world_from_body_from_euler_zyx};
use teleop_vehicle::RigidBodyState;

/// Rows per second logged by default: smooth in the viewer, small files.
pub const DEFAULT_RERUN_RATE_HZ: f64 = 30.0;
/// Length of the trailing paths, s.
pub const TRAIL_S: f64 = 10.0;
/// The trailing paths are re-logged at this rate, Hz (each is a whole strip).
const TRAIL_RATE_HZ: f64 = 5.0;
/// The timeline every entity is logged on.
pub const TIMELINE: &str = "run_time";
/// Longest wait for the log to reach its sink at the end.
pub const FLUSH_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);
/// Vehicles with a tab of their own in the viewer's layout ([`blueprint`]).
pub const MAX_LAID_OUT_VEHICLES: usize = 16;
/// Drawn arm length when the vehicle's is unknown, m.
const DEFAULT_ARM_M: f64 = 0.25;

/// Where the log goes (`--rerun`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RerunTarget {
    /// Start a viewer (`rerun` on PATH, e.g. from `pip install rerun-sdk`)
    /// and stream to it.
    Spawn,
    /// Write an `.rrd` file (open it later with `rerun FILE`).
    Save(PathBuf),
    /// Stream to a running viewer, e.g. `rerun+http://127.0.0.1:9876/proxy`.
    Connect(String),
    /// No logging.
    Off,
}

impl FromStr for RerunTarget {
    type Err = String;

    fn from_str(text: &str) -> Result<RerunTarget, String> {
        match text.split_once('=') {
            None if text == "spawn" => Ok(RerunTarget::Spawn),
            None if text == "off" => Ok(RerunTarget::Off),
            Some(("save", path)) if !path.is_empty() => Ok(RerunTarget::Save(PathBuf::from(path))),
            Some(("connect", url)) if !url.is_empty() => Ok(RerunTarget::Connect(url.to_string())),
            _ => Err(format!("`{text}`: expected spawn, save=PATH, connect=URL or off")),
        }
    }
}

/// The default of `teleop run`: `out/<scenario name>.rrd`.
pub fn default_rrd_path(scenario_name: &str) -> PathBuf {
    Path::new("out").join(format!("{scenario_name}.rrd"))
}

/// One of the four poses drawn per vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
enum PoseKind {
    True,
    Measured,
    Predicted,
    Reference,
}

impl PoseKind {
    fn name(self) -> &'static str {
        match self {
            PoseKind::True => "true",
            PoseKind::Measured => "measured",
            PoseKind::Predicted => "predicted",
            PoseKind::Reference => "reference",
        }
    }

    fn color(self) -> rerun::Color {
        match self {
            PoseKind::True => rerun::Color::from_rgb(230, 230, 230),
            PoseKind::Measured => rerun::Color::from_rgb(255, 160, 40),
            PoseKind::Predicted => rerun::Color::from_rgb(60, 170, 255),
            PoseKind::Reference => rerun::Color::from_rgb(80, 220, 100),
        }
    }
}

/// Per-vehicle state kept between rows.
#[derive(Debug, Default)]
struct VehicleLog {
    /// Poses whose static shape is logged already.
    shapes_logged: BTreeSet<PoseKind>,
    arm_m: Option<f64>,
    trails: BTreeMap<PoseKind, VecDeque<(f64, [f32; 3])>>,
    next_trail_s: f64,
    last_mode: Option<String>,
    /// The playout cap's state and entry count as last logged.
    playout_cap: (bool, u64),
}

/// A Rerun recording of one run or one ground node.
pub struct RerunLog {
    stream: rerun::RecordingStream,
    rows_per_s: f64,
    vehicles: BTreeMap<u32, VehicleLog>,
    /// The first logging error, reported once at [`RerunLog::finish`]: a
    /// viewer that goes away must not stop the flight.
    first_error: Option<String>,
    /// Scalar series whose name and colour are logged (once each, static).
    styled: BTreeSet<String>,
    /// The vehicles the blueprint sent last lays out ([`blueprint`]).
    laid_out: BTreeSet<u32>,
}

impl RerunLog {
    /// Opens the target; `None` for [`RerunTarget::Off`]. `recording` names
    /// the recording (the scenario). A save target's directory is created.
    pub fn open(target: &RerunTarget, recording: &str, rows_per_s: f64) -> Result<Option<RerunLog>> {
        if !(rows_per_s.is_finite() && rows_per_s > 0.0) {
            bail!("--rerun-rate must be a positive number of rows per second, got {rows_per_s}");
        }
        let builder = rerun::RecordingStreamBuilder::new("teleop").recording_name(recording);
        let stream = match target {
            RerunTarget::Off => return Ok(None),
            RerunTarget::Spawn => builder
                .spawn()
                .context("starting the Rerun viewer (is `rerun` on PATH? `pip install rerun-sdk==0.36.3`)")?,
            RerunTarget::Save(path) => {
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
                }
                builder.save(path).with_context(|| format!("opening {} for the Rerun log", path.display()))?
            }
            RerunTarget::Connect(url) => builder
                .connect_grpc_opts(url.clone())
                .with_context(|| format!("connecting to the Rerun viewer at {url}"))?,
        };
        let log = RerunLog {
            stream,
            rows_per_s,
            vehicles: BTreeMap::new(),
            first_error: None,
            styled: BTreeSet::new(),
            laid_out: BTreeSet::new(),
        };
        log.check(log.stream.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP()));
        Ok(Some(log))
    }

    /// Lays the viewer out for `ids` as well as the vehicles already laid
    /// out: sends the [`blueprint`] again when one is new (a ground node
    /// learns its fleet as it flies). The viewer shows the latest.
    /// Past [`MAX_LAID_OUT_VEHICLES`] a vehicle gets no tab of its own
    /// (its poses are still in the 3D view): a fleet's layout stays
    /// readable and is not re-sent for each of hundreds of vehicles.
    pub fn lay_out(&mut self, ids: impl IntoIterator<Item = u32>) {
        let before = self.laid_out.len();
        for id in ids {
            if self.laid_out.len() < MAX_LAID_OUT_VEHICLES {
                self.laid_out.insert(id);
            }
        }
        if self.laid_out.len() == before {
            return;
        }
        let activation = rerun::blueprint::BlueprintActivation { make_active: true, make_default: true };
        if let Err(error) = blueprint(&self.laid_out).send(&self.stream, activation) {
            self.first_error.get_or_insert(error.to_string());
        }
    }

    /// The vehicle's arm length, for its drawn shape (else [`DEFAULT_ARM_M`]).
    pub fn set_arm_m(&mut self, id: u32, arm_m: f64) {
        self.vehicles.entry(id).or_default().arm_m = (arm_m.is_finite() && arm_m > 0.0).then_some(arm_m);
    }

    /// Flushes everything logged (waiting at most [`FLUSH_TIMEOUT`]: a
    /// viewer that never answers must not hang the command) and reports the
    /// first logging error, if any.
    pub fn finish(self) -> Result<()> {
        let RerunLog { stream, first_error, .. } = self;
        if let Err(error) = stream.flush_with_timeout(FLUSH_TIMEOUT) {
            // The gRPC sink's drop waits without limit for a peer that took
            // the connection but reads nothing: leave it to the exit.
            std::mem::forget(stream);
            bail!("flushing the Rerun log: {error}");
        }
        // The drop closes the sink (a file's end, a connection's). For a
        // viewer that took the connection and reads nothing it can still
        // wait without limit after a flush said done (seen in a suite run:
        // `a_viewer_that_never_answers_loses_the_log_not_the_run` hung with
        // the main thread joining the sink's thread in a blocking flush), so
        // it runs on its own thread, waited for at most FLUSH_TIMEOUT.
        let (closed_tx, closed) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            drop(stream);
            let _ = closed_tx.send(());
        });
        if closed.recv_timeout(FLUSH_TIMEOUT).is_err() {
            bail!("closing the Rerun log: the viewer did not answer within {FLUSH_TIMEOUT:?}");
        }
        match first_error {
            Some(error) => bail!("the Rerun log is incomplete: {error}"),
            None => Ok(()),
        }
    }

    fn check(&self, result: rerun::RecordingStreamResult<()>) {
        if let Err(error) = result {
            tracing::warn!(%error, "rerun: logging failed");
        }
    }

    /// Logs `archetype` at `path`, keeping the first error.
    fn log(&mut self, path: impl Into<rerun::EntityPath>, archetype: &impl rerun::AsComponents) {
        if let Err(error) = self.stream.log(path, archetype) {
            if self.first_error.is_none() {
                tracing::warn!(%error, "rerun: logging failed");
                self.first_error = Some(error.to_string());
            }
        }
    }

    /// One value of the series at `path`; the first time, its name in
    /// words with its unit and its colour ([`series_style`]), static.
    fn scalar(&mut self, path: String, value: f64) {
        if !value.is_finite() {
            return;
        }
        if self.styled.insert(path.clone()) {
            let (name, [r, g, b]) = series_style(&path);
            let style = rerun::SeriesLines::new().with_names([name]).with_colors([[r, g, b]]);
            if let Err(error) = self.stream.log_static(path.as_str(), &style) {
                self.first_error.get_or_insert(error.to_string());
            }
        }
        self.log(path, &rerun::Scalars::single(value));
    }

    /// One pose of one vehicle at the current time; its shape the first time.
    fn pose(
        &mut self,
        id: u32,
        kind: PoseKind,
        t_s: f64,
        position_m: &Vector3<f64>,
        euler_zyx_rad: &Vector3<f64>,
    ) {
        if !(position_m.iter().chain(euler_zyx_rad.iter()).all(|x| x.is_finite())) {
            return;
        }
        let path = format!("world/v{id}/{}", kind.name());
        let world_from_body = UnitQuaternion::from_matrix(&world_from_body_from_euler_zyx(euler_zyx_rad));
        let q = world_from_body.coords;
        let translation = position_m.map(|x| x as f32);
        self.log(
            path.clone(),
            &rerun::Transform3D::from_translation_rotation(
                [translation.x, translation.y, translation.z],
                rerun::Quaternion::from_xyzw([q.x as f32, q.y as f32, q.z as f32, q.w as f32]),
            ),
        );
        let vehicle = self.vehicles.entry(id).or_default();
        if vehicle.shapes_logged.insert(kind) {
            let arm_m = vehicle.arm_m.unwrap_or(DEFAULT_ARM_M) as f32;
            let (strips, colors) = quadrotor_shape(arm_m, kind);
            let shape = rerun::LineStrips3D::new(strips).with_colors(colors).with_radii([0.04 * arm_m]);
            if let Err(error) = self.stream.log_static(path, &shape) {
                self.first_error.get_or_insert(error.to_string());
            }
        }
        let vehicle = self.vehicles.entry(id).or_default();
        let trail = vehicle.trails.entry(kind).or_default();
        if trail.back().is_none_or(|&(t, _)| t_s - t >= 1.0 / (2.0 * TRAIL_RATE_HZ)) {
            trail.push_back((t_s, [translation.x, translation.y, translation.z]));
        }
        while trail.front().is_some_and(|&(t, _)| t_s - t > TRAIL_S) {
            trail.pop_front();
        }
    }

    /// The trails, re-logged at [`TRAIL_RATE_HZ`].
    fn trails(&mut self, id: u32, t_s: f64) {
        let vehicle = self.vehicles.entry(id).or_default();
        if t_s < vehicle.next_trail_s {
            return;
        }
        vehicle.next_trail_s = t_s + 1.0 / TRAIL_RATE_HZ;
        let strips: Vec<(PoseKind, Vec<[f32; 3]>)> =
            vehicle.trails.iter().map(|(k, t)| (*k, t.iter().map(|(_, p)| *p).collect())).collect();
        for (kind, points) in strips {
            self.log(
                format!("world/v{id}/paths/{}", kind.name()),
                &rerun::LineStrips3D::new([points]).with_colors([kind.color()]),
            );
        }
    }

    fn mode(&mut self, id: u32, mode: &str) {
        let vehicle = self.vehicles.entry(id).or_default();
        if vehicle.last_mode.as_deref() == Some(mode) {
            return;
        }
        let text = match &vehicle.last_mode {
            Some(from) => format!("vehicle {id}: {from} -> {mode}"),
            None => format!("vehicle {id}: {mode}"),
        };
        vehicle.last_mode = Some(mode.to_string());
        self.log(format!("events/v{id}"), &rerun::TextLog::new(text).with_level(rerun::TextLogLevel::INFO));
    }

    /// The chapter-5 certificate's playout cap (SPEC section 3): an event on
    /// every entry (counted by the station, so none is missed between
    /// logged rows) and on release, and a 0/1 plot.
    fn playout_cap(&mut self, id: u32, capped: bool, entries: u64) {
        self.scalar(format!("plots/v{id}/playout_capped"), f64::from(u8::from(capped)));
        let vehicle = self.vehicles.entry(id).or_default();
        let event = playout_cap_event(id, vehicle.playout_cap, (capped, entries));
        vehicle.playout_cap = (capped, entries);
        if let Some((warn, text)) = event {
            let level = if warn { rerun::TextLogLevel::WARN } else { rerun::TextLogLevel::INFO };
            self.log(format!("events/v{id}"), &rerun::TextLog::new(text).with_level(level));
        }
    }

    /// The prediction made at `t_s` is the estimate of the pose at the
    /// command's apply time `apply_s`: logged at `apply_s`, where it lies
    /// on the true pose when right (logged at `t_s`, it would run a playout
    /// delay ahead of it and look like prediction error).
    fn predicted_pose(
        &mut self,
        t_s: f64,
        apply_s: f64,
        id: u32,
        position_m: &Vector3<f64>,
        euler_zyx_rad: &Vector3<f64>,
    ) {
        self.set_time(apply_s);
        self.pose(id, PoseKind::Predicted, apply_s, position_m, euler_zyx_rad);
        self.set_time(t_s);
    }

    fn set_time(&self, t_s: f64) {
        self.stream.set_duration_secs(TIMELINE, t_s);
    }

    /// The ground node's view at `t_s` (ground clock): the measurement, the
    /// prediction and the reference of the command just sent.
    pub fn on_ground_record(&mut self, t_s: f64, id: u32, record: &TickRecord) {
        self.lay_out([id]);
        self.set_time(t_s);
        let measured = RigidBodyState::from_wire(&record.measurement);
        let euler = |r: &RigidBodyState| euler_zyx_from_world_from_body(&r.world_from_body);
        self.pose(id, PoseKind::Measured, t_s, &measured.position_m, &euler(&measured));
        let apply_s = t_s + record.apply_at_ground.saturating_sub(record.now_ground).as_secs_f64();
        self.predicted_pose(t_s, apply_s, id, &record.predicted.position_m, &euler(&record.predicted));
        let reference = &record.reference;
        self.pose(
            id,
            PoseKind::Reference,
            t_s,
            &reference.position_m,
            &Vector3::new(0.0, 0.0, reference.yaw_rad),
        );
        self.trails(id, t_s);
        let plots = format!("plots/v{id}");
        self.scalar(
            format!("{plots}/measurement_age_s"),
            (record.now_ground - record.measurement_sample_time_ground).as_secs_f64(),
        );
        self.scalar(format!("{plots}/thrust_n/commanded"), record.wrench.thrust_n);
        for (axis, value) in ["x", "y", "z"].iter().zip(record.wrench.torque_body_nm.iter()) {
            self.scalar(format!("{plots}/torque_nm/commanded_{axis}"), *value);
        }
        self.scalar(
            format!("{plots}/playout_delay_s"),
            record.apply_at_ground.saturating_sub(record.now_ground).as_secs_f64(),
        );
        self.playout_cap(id, record.playout_capped, record.playout_cap_events);
        self.mode(id, &format!("{:?}", record.measurement.mode));
    }

    /// One direction's statistics as the relay publishes them (the ground
    /// node's view): the direction comes from `stats.source`.
    pub fn on_netsim_stats(&mut self, t_s: f64, stats: &LinkStats) {
        let direction = match stats.source {
            StatsSource::NetsimForward => "forward",
            StatsSource::NetsimBackward => "backward",
            StatsSource::Vehicle | StatsSource::Ground => return,
        };
        self.set_time(t_s);
        self.link_direction(format!("links/{direction}"), stats);
    }

    /// The ground loop's processing time of one control tick, us.
    pub fn on_ground_loop_us(&mut self, t_s: f64, loop_us: u32) {
        self.set_time(t_s);
        self.scalar("plots/ground/loop_us".to_string(), f64::from(loop_us));
    }

    fn link_direction(&mut self, prefix: String, stats: &LinkStats) {
        self.scalar(format!("{prefix}/delay_s/p50"), stats.delay_p50.as_secs_f64());
        self.scalar(format!("{prefix}/delay_s/p99"), stats.delay_p99.as_secs_f64());
        self.scalar(format!("{prefix}/delay_s/max"), stats.delay_max.as_secs_f64());
        self.scalar(format!("{prefix}/packets/out"), stats.packets_out as f64);
        self.scalar(format!("{prefix}/packets/lost"), stats.lost as f64);
        self.scalar(format!("{prefix}/packets/reordered"), stats.reordered as f64);
        self.scalar(format!("{prefix}/packets/duplicated"), stats.duplicated as f64);
    }
}

/// The viewer's layout (issue 17) for the vehicles `ids` (the first
/// [`MAX_LAID_OUT_VEHICLES`]): on the left the
/// 3D world (true, measured, predicted and reference poses with their
/// paths) over the mode and playout events; on the right a tab per vehicle
/// (position error, prediction error, measurement age with playout delay,
/// thrust) and a tab for the links (delay percentiles, packet counts, the
/// ground loop's time). Entity paths as in the module documentation; a
/// view whose entities a runtime does not log stays empty (the live relay
/// logs `links/forward/...`, lockstep `links/forward/v{id}/...`).
pub fn blueprint(ids: &BTreeSet<u32>) -> rerun::blueprint::Blueprint {
    use rerun::blueprint::{
        Blueprint, BlueprintPanel, ContainerLike, Horizontal, SelectionPanel, Spatial3DView, Tabs,
        TextLogView, TimePanel, TimeSeriesView, Vertical,
    };
    let world =
        Spatial3DView::new("world: true (white), measured (orange), predicted (blue), reference (green)")
            .with_origin("/world");
    let events = TextLogView::new("events").with_origin("/events");
    let left = Vertical::new([world.into(), events.into()]).with_row_shares([4.0, 1.0]);
    let mut tabs: Vec<ContainerLike> = ids
        .iter()
        .map(|id| {
            let plots = format!("/plots/v{id}");
            let views: [ContainerLike; 4] = [
                TimeSeriesView::new(format!("vehicle {id}: position error (m)"))
                    .with_origin(format!("{plots}/position_error_m"))
                    .into(),
                TimeSeriesView::new(format!("vehicle {id}: prediction error (m)"))
                    .with_origin(plots.clone())
                    .with_contents(["$origin/prediction_error_m"])
                    .into(),
                TimeSeriesView::new(format!("vehicle {id}: measurement age and playout delay (s)"))
                    .with_origin(plots.clone())
                    .with_contents(["$origin/measurement_age_s", "$origin/playout_delay_s"])
                    .into(),
                TimeSeriesView::new(format!("vehicle {id}: thrust (N)"))
                    .with_origin(format!("{plots}/thrust_n"))
                    .into(),
            ];
            Vertical::new(views).with_name(format!("vehicle {id}")).into()
        })
        .collect();
    let per_direction = |leaf: &str| -> Vec<String> {
        let mut queries = Vec::new();
        for direction in ["forward", "backward"] {
            queries.push(format!("/links/{direction}/{leaf}/**"));
            queries.extend(ids.iter().map(|id| format!("/links/{direction}/v{id}/{leaf}/**")));
        }
        queries
    };
    let links: [ContainerLike; 3] = [
        TimeSeriesView::new("link delay (s)")
            .with_origin("/links")
            .with_contents(per_direction("delay_s"))
            .into(),
        TimeSeriesView::new("link packets")
            .with_origin("/links")
            .with_contents(per_direction("packets"))
            .into(),
        TimeSeriesView::new("ground loop time (us)").with_origin("/plots/ground").into(),
    ];
    tabs.push(Vertical::new(links).with_name("links").into());
    let root = Horizontal::new([left.into(), Tabs::new(tabs).into()]).with_column_shares([3.0, 2.0]);
    // The views get the window: the blueprint tree and the selection
    // panel start folded (a click opens them).
    let folded = || rerun::blueprint::components::PanelState::Collapsed;
    Blueprint::new(root)
        .with_blueprint_panel(BlueprintPanel::from_state(folded()))
        .with_selection_panel(SelectionPanel::from_state(folded()))
        .with_time_panel(TimePanel::new().with_timeline(TIMELINE))
}

/// A scalar series' name in words with its unit, and its colour, from its
/// entity path (`plots/v1/position_error_m/x`: "position error x (m)",
/// red): x, y and z red, green and blue as in the 3D view's axes, a norm
/// black, the rest from the plots' colour-blind-safe palette by name.
pub fn series_style(path: &str) -> (String, [u8; 3]) {
    let segments: Vec<&str> = path.split('/').collect();
    let leaf = segments.last().copied().unwrap_or(path);
    let group = segments.len().checked_sub(2).map(|i| segments[i]).unwrap_or("");
    // `links/forward/...`: the direction names the series.
    let direction = segments.get(1).copied().filter(|_| segments.first() == Some(&"links")).unwrap_or("");
    let (axis_name, axis) = match leaf.rsplit_once('_') {
        Some((kind, axis @ ("x" | "y" | "z"))) => (format!("{axis} {kind}"), Some(axis)),
        _ => (leaf.to_string(), ["x", "y", "z", "norm"].contains(&leaf).then_some(leaf)),
    };
    let name = match group {
        "position_error_m" => format!("position error {leaf} (m)"),
        "torque_nm" => format!("torque {axis_name} (N m)"),
        "thrust_n" => format!("thrust {leaf} (N)"),
        "motor_rad_s" => format!("motor {leaf} (rad/s)"),
        "delay_s" => format!("{direction} delay {leaf} (s)"),
        "packets" => format!("{direction} packets {leaf}"),
        _ => match leaf {
            "prediction_error_m" => "prediction error (m)".to_string(),
            "measurement_age_s" => "measurement age (s)".to_string(),
            "playout_delay_s" => "playout delay (s)".to_string(),
            "playout_capped" => "playout capped (1: capped)".to_string(),
            "loop_us" => "ground loop time (us)".to_string(),
            other => other.replace('_', " "),
        },
    };
    const PALETTE: [[u8; 3]; 6] =
        [[0, 114, 178], [213, 94, 0], [0, 158, 115], [204, 121, 167], [86, 180, 233], [230, 159, 0]];
    let colour = match axis {
        Some("x") => [220, 50, 50],
        Some("y") => [40, 160, 60],
        Some("z") => [50, 90, 220],
        Some(_) => [30, 30, 30],
        None => PALETTE[leaf.bytes().map(usize::from).sum::<usize>() % PALETTE.len()],
    };
    (name, colour)
}

impl RunObserver for RerunLog {
    fn rows_per_s(&self) -> f64 {
        self.rows_per_s
    }

    fn on_row(&mut self, row: &TraceRow) {
        let (t_s, id) = (row.t_s, row.id);
        self.lay_out([id]);
        self.set_time(t_s);
        self.pose(id, PoseKind::True, t_s, &row.true_position_m, &row.true_euler_zyx_rad);
        if let (Some(p), Some(e)) = (row.measured_position_m, row.measured_euler_zyx_rad) {
            self.pose(id, PoseKind::Measured, t_s, &p, &e);
        }
        if let (Some(p), Some(e)) = (row.predicted_position_m, row.predicted_euler_zyx_rad) {
            self.predicted_pose(t_s, t_s + row.playout_delay_s.unwrap_or(0.0), id, &p, &e);
        }
        if let (Some(p), Some(yaw)) = (row.reference_position_m, row.reference_yaw_rad) {
            self.pose(id, PoseKind::Reference, t_s, &p, &Vector3::new(0.0, 0.0, yaw));
            let error = row.true_position_m - p;
            for (axis, value) in ["x", "y", "z"].iter().zip(error.iter()) {
                self.scalar(format!("plots/v{id}/position_error_m/{axis}"), *value);
            }
            self.scalar(format!("plots/v{id}/position_error_m/norm"), error.norm());
        }
        self.trails(id, t_s);
        let plots = format!("plots/v{id}");
        if let Some(error) = row.prediction_error_m {
            self.scalar(format!("{plots}/prediction_error_m"), error);
        }
        if let Some(sample_s) = row.measured_sample_time_s {
            self.scalar(format!("{plots}/measurement_age_s"), t_s - sample_s);
        }
        if let Some(delay_s) = row.playout_delay_s {
            self.scalar(format!("{plots}/playout_delay_s"), delay_s);
        }
        if let Some((capped, entries)) = row.playout_capped {
            self.playout_cap(id, capped, entries);
        }
        self.scalar(format!("{plots}/thrust_n/applied"), row.thrust_n);
        for (axis, value) in ["x", "y", "z"].iter().zip(row.torque_body_nm.iter()) {
            self.scalar(format!("{plots}/torque_nm/applied_{axis}"), *value);
        }
        for (i, speed) in row.motor_speeds_rad_s.iter().enumerate() {
            self.scalar(format!("{plots}/motor_rad_s/{}", i + 1), *speed);
        }
        self.mode(id, &row.mode);
    }

    fn on_link_stats(&mut self, t_s: f64, vehicle: Option<u32>, forward: &LinkStats, backward: &LinkStats) {
        self.set_time(t_s);
        let suffix = vehicle.map(|id| format!("/v{id}")).unwrap_or_default();
        self.link_direction(format!("links/forward{suffix}"), forward);
        self.link_direction(format!("links/backward{suffix}"), backward);
    }
}

/// The event for a move of vehicle `id`'s playout cap from `logged` to
/// `now` (each `(capped, entries so far)`): a warning on new entries, a note
/// on release, nothing otherwise. `true`: a warning.
fn playout_cap_event(id: u32, logged: (bool, u64), now: (bool, u64)) -> Option<(bool, String)> {
    let ((was_capped, logged_entries), (capped, entries)) = (logged, now);
    if entries > logged_entries {
        let text = format!(
            "vehicle {id}: playout delay capped at the chapter-5 certified bound (entry {entries}): \
             the measured delays ask for more, commands may arrive late"
        );
        Some((true, text))
    } else if was_capped && !capped {
        Some((false, format!("vehicle {id}: playout delay back under the certified bound")))
    } else {
        None
    }
}

/// The "+" quadrotor (SPEC section 1: rotor 1 on +x, 2 on +y, 3 on -x, 4 on
/// -y) in body coordinates: two arms and a ring per rotor; the front arm and
/// rotor 1 are red so the heading shows. The reference is drawn as a
/// heading arrow only.
fn quadrotor_shape(arm_m: f32, kind: PoseKind) -> (Vec<Vec<[f32; 3]>>, Vec<rerun::Color>) {
    let red = rerun::Color::from_rgb(230, 50, 50);
    if kind == PoseKind::Reference {
        let a = arm_m;
        let arrow = vec![
            [0.0, 0.0, 0.0],
            [a, 0.0, 0.0],
            [0.8 * a, 0.15 * a, 0.0],
            [a, 0.0, 0.0],
            [0.8 * a, -0.15 * a, 0.0],
        ];
        return (vec![arrow], vec![kind.color()]);
    }
    let rotors = [[arm_m, 0.0], [0.0, arm_m], [-arm_m, 0.0], [0.0, -arm_m]];
    let mut strips = vec![
        vec![[0.0, 0.0, 0.0], [arm_m, 0.0, 0.0]],
        vec![[0.0, arm_m, 0.0], [0.0, -arm_m, 0.0]],
        vec![[0.0, 0.0, 0.0], [-arm_m, 0.0, 0.0]],
    ];
    let mut colors = vec![red, kind.color(), kind.color()];
    let ring_m = 0.4 * arm_m;
    for (i, [x, y]) in rotors.into_iter().enumerate() {
        let ring = (0..=16)
            .map(|k| {
                let a = k as f32 * std::f32::consts::TAU / 16.0;
                [x + ring_m * a.cos(), y + ring_m * a.sin(), 0.0]
            })
            .collect();
        strips.push(ring);
        colors.push(if i == 0 { red } else { kind.color() });
    }
    (strips, colors)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn series_are_named_in_words_with_units_and_axes_coloured_as_in_3d() {
        let cases = [
            ("plots/v1/position_error_m/x", "position error x (m)", Some([220, 50, 50])),
            ("plots/v1/position_error_m/norm", "position error norm (m)", Some([30, 30, 30])),
            ("plots/v2/torque_nm/commanded_z", "torque z commanded (N m)", Some([50, 90, 220])),
            ("plots/v1/thrust_n/applied", "thrust applied (N)", None),
            ("plots/v1/motor_rad_s/3", "motor 3 (rad/s)", None),
            ("plots/v1/prediction_error_m", "prediction error (m)", None),
            ("links/forward/delay_s/p99", "forward delay p99 (s)", None),
            ("links/backward/v1/packets/lost", "backward packets lost", None),
            ("plots/ground/loop_us", "ground loop time (us)", None),
        ];
        for (path, name, colour) in cases {
            let (got, got_colour) = series_style(path);
            assert_eq!(got, name, "{path}");
            if let Some(colour) = colour {
                assert_eq!(got_colour, colour, "{path}");
            }
        }
        // Different series of one plot get different colours.
        assert_ne!(
            series_style("plots/v1/thrust_n/applied").1,
            series_style("plots/v1/thrust_n/commanded").1
        );
    }

    #[test]
    fn every_entry_into_the_playout_cap_is_an_event_even_between_logged_rows() {
        assert_eq!(playout_cap_event(1, (false, 0), (false, 0)), None);
        let (warn, text) = playout_cap_event(2, (false, 0), (true, 1)).expect("entry");
        assert!(warn && text.contains("vehicle 2") && text.contains("entry 1"), "{text}");
        assert_eq!(playout_cap_event(2, (true, 1), (true, 1)), None, "still capped: once");
        // Capped and released between two logged rows: the count says so.
        assert!(playout_cap_event(2, (false, 1), (false, 2)).is_some_and(|(w, _)| w));
        let (warn, text) = playout_cap_event(2, (true, 2), (false, 2)).expect("release");
        assert!(!warn && text.contains("back under"), "{text}");
    }

    #[test]
    fn a_fleet_gets_tabs_for_its_first_vehicles_only() {
        let dir = std::env::temp_dir().join(format!("teleop-viz-{}", std::process::id()));
        let target = RerunTarget::Save(dir.join("fleet.rrd"));
        let mut log = RerunLog::open(&target, "fleet", 10.0).unwrap().expect("a save target logs");
        log.lay_out(1..=40);
        assert_eq!(log.laid_out, (1..=MAX_LAID_OUT_VEHICLES as u32).collect::<BTreeSet<_>>());
        log.lay_out([99]);
        assert_eq!(log.laid_out.len(), MAX_LAID_OUT_VEHICLES, "no 17th tab");
        log.finish().unwrap();
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn targets_parse_and_bad_ones_say_what_is_expected() {
        assert_eq!("spawn".parse(), Ok(RerunTarget::Spawn));
        assert_eq!("off".parse(), Ok(RerunTarget::Off));
        assert_eq!("save=out/a.rrd".parse(), Ok(RerunTarget::Save(PathBuf::from("out/a.rrd"))));
        assert_eq!(
            "connect=rerun+http://127.0.0.1:9876/proxy".parse(),
            Ok(RerunTarget::Connect("rerun+http://127.0.0.1:9876/proxy".into()))
        );
        for bad in ["", "save=", "connect=", "file=x", "spawn=1"] {
            let error = bad.parse::<RerunTarget>().unwrap_err();
            assert!(error.contains("expected spawn, save=PATH, connect=URL or off"), "{bad}: {error}");
        }
    }

    #[test]
    fn the_quadrotor_has_two_arms_and_four_rotor_rings_with_rotor_1_in_front() {
        let (strips, colors) = quadrotor_shape(0.2, PoseKind::True);
        assert_eq!(strips.len(), 3 + 4);
        assert_eq!(strips.len(), colors.len());
        // The front arm ends at rotor 1 on +x.
        assert_eq!(strips[0][1], [0.2, 0.0, 0.0]);
        // Every ring point is 0.4 arm from its rotor's centre (f32: 1e-6).
        for (ring, [x, y]) in strips[3..].iter().zip([[0.2f32, 0.0], [0.0, 0.2], [-0.2, 0.0], [0.0, -0.2]]) {
            for p in ring {
                assert!(((p[0] - x).hypot(p[1] - y) - 0.08).abs() < 1e-6);
            }
        }
    }
}
