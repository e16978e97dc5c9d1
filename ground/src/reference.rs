//! Reference trajectories (SPEC section 7), each analytic in time: position
//! and its first three derivatives, heading and its first two derivatives, at
//! `t` seconds since the scenario start.

use crate::controllers::ReferenceSample;
use crate::error::{finite, positive, ConfigError};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use teleop_model::frames::wrap_angle_rad;

/// Which reference a vehicle follows (`[ground.reference] kind = "..."`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ReferenceConfig {
    /// Hold a fixed setpoint (also the pilot-override target).
    Hover(HoverReference),
    /// Rest-to-rest minimum-jerk segments between timed waypoints.
    Waypoints(WaypointsReference),
    /// The thesis's helix of chapters 3 and 7.
    Helix(HelixReference),
    /// The chapter-3 flight plan flown on the Pixhawk (SPEC section 7).
    FlightPlan(FlightPlanReference),
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        ReferenceConfig::Hover(HoverReference::default())
    }
}

impl ReferenceConfig {
    /// The reference at `t_s` seconds since the scenario start. Non-finite
    /// `t_s` is read as 0.
    pub fn sample(&self, t_s: f64) -> ReferenceSample {
        let t_s = if t_s.is_finite() { t_s } else { 0.0 };
        match self {
            ReferenceConfig::Hover(h) => h.sample(),
            ReferenceConfig::Waypoints(w) => w.sample(t_s),
            ReferenceConfig::Helix(h) => h.sample(t_s),
            ReferenceConfig::FlightPlan(f) => f.sample(t_s),
        }
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        match self {
            ReferenceConfig::Hover(h) => h.validate(),
            ReferenceConfig::Waypoints(w) => w.validate(),
            ReferenceConfig::Helix(h) => h.validate(),
            ReferenceConfig::FlightPlan(f) => f.validate(),
        }
    }
}

fn finite3(field: &str, v: &[f64; 3]) -> Result<(), ConfigError> {
    for (i, x) in v.iter().enumerate() {
        finite(&format!("{field}[{i}]"), *x)?;
    }
    Ok(())
}

/// Hold still at a point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HoverReference {
    /// Target position, world frame [m]. Default `[0, 0, 1]`.
    pub position_m: [f64; 3],
    /// Target heading [rad]. Default 0.
    pub yaw_rad: f64,
}

impl Default for HoverReference {
    fn default() -> Self {
        HoverReference { position_m: [0.0, 0.0, 1.0], yaw_rad: 0.0 }
    }
}

impl HoverReference {
    fn sample(&self) -> ReferenceSample {
        ReferenceSample::hover(Vector3::from(self.position_m), self.yaw_rad)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        finite3("position_m", &self.position_m)?;
        finite("yaw_rad", self.yaw_rad)
    }
}

/// One timed waypoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Waypoint {
    /// When the vehicle should be here, seconds since the scenario start [s]. Default 0.
    pub time_s: f64,
    /// Position, world frame [m]. Default `[0, 0, 1]`.
    pub position_m: [f64; 3],
    /// Heading [rad]; the turn to it takes the shorter way. Default 0.
    pub yaw_rad: f64,
}

impl Default for Waypoint {
    fn default() -> Self {
        Waypoint { time_s: 0.0, position_m: [0.0, 0.0, 1.0], yaw_rad: 0.0 }
    }
}

/// Timed waypoints joined by rest-to-rest minimum-jerk (quintic) segments, so
/// position, velocity and acceleration are continuous; the vehicle holds the
/// first waypoint before its time and the last one after.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WaypointsReference {
    /// The waypoints, in strictly increasing `time_s`. Default: hover at
    /// `[0, 0, 1]` from 0 s, then `[1, 0, 1]` at 5 s.
    pub waypoints: Vec<Waypoint>,
}

impl Default for WaypointsReference {
    fn default() -> Self {
        WaypointsReference {
            waypoints: vec![
                Waypoint::default(),
                Waypoint { time_s: 5.0, position_m: [1.0, 0.0, 1.0], yaw_rad: 0.0 },
            ],
        }
    }
}

/// Minimum-jerk blend `s(u) = 10u^3 - 15u^4 + 6u^5` and its derivatives with
/// respect to time for a segment of length `duration_s`.
fn min_jerk(u: f64, duration_s: f64) -> [f64; 4] {
    let u = u.clamp(0.0, 1.0);
    let (u2, u3) = (u * u, u * u * u);
    let t = duration_s;
    [
        10.0 * u3 - 15.0 * u3 * u + 6.0 * u3 * u2,
        (30.0 * u2 - 60.0 * u3 + 30.0 * u2 * u2) / t,
        (60.0 * u - 180.0 * u2 + 120.0 * u3) / (t * t),
        (60.0 - 360.0 * u + 360.0 * u2) / (t * t * t),
    ]
}

impl WaypointsReference {
    fn sample(&self, t_s: f64) -> ReferenceSample {
        let w = &self.waypoints;
        let Some(first) = w.first() else {
            return ReferenceSample::hover(Vector3::zeros(), 0.0);
        };
        if t_s <= first.time_s || w.len() == 1 {
            return ReferenceSample::hover(Vector3::from(first.position_m), first.yaw_rad);
        }
        // Unwrapped heading of each waypoint: every turn takes the short way.
        let mut yaw = first.yaw_rad;
        for pair in w.windows(2) {
            let (a, b) = (&pair[0], &pair[1]);
            let yaw_to = yaw + wrap_angle_rad(b.yaw_rad - a.yaw_rad);
            if t_s < b.time_s {
                let duration = b.time_s - a.time_s;
                let s = min_jerk((t_s - a.time_s) / duration, duration);
                let p0 = Vector3::from(a.position_m);
                let dp = Vector3::from(b.position_m) - p0;
                let dyaw = yaw_to - yaw;
                return ReferenceSample {
                    position_m: p0 + dp * s[0],
                    velocity_m_s: dp * s[1],
                    acceleration_m_s2: dp * s[2],
                    jerk_m_s3: dp * s[3],
                    yaw_rad: wrap_angle_rad(yaw + dyaw * s[0]),
                    yaw_rate_rad_s: dyaw * s[1],
                    yaw_accel_rad_s2: dyaw * s[2],
                };
            }
            yaw = yaw_to;
        }
        let last = &w[w.len() - 1];
        ReferenceSample::hover(Vector3::from(last.position_m), wrap_angle_rad(yaw))
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.waypoints.is_empty() {
            return Err(ConfigError::invalid("waypoints", "must hold at least one waypoint"));
        }
        for (i, w) in self.waypoints.iter().enumerate() {
            finite(&format!("waypoints[{i}].time_s"), w.time_s)?;
            finite3(&format!("waypoints[{i}].position_m"), &w.position_m)?;
            finite(&format!("waypoints[{i}].yaw_rad"), w.yaw_rad)?;
            if i > 0 && w.time_s <= self.waypoints[i - 1].time_s {
                return Err(ConfigError::invalid(
                    format!("waypoints[{i}].time_s"),
                    format!(
                        "must be later than waypoints[{}].time_s ({}), got {}",
                        i - 1,
                        self.waypoints[i - 1].time_s,
                        w.time_s
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// Heading along the horizontal velocity, `psi = atan2(v_y, v_x)`, with its
/// analytic rate and acceleration; `None` when the horizontal speed is too
/// small for a heading.
fn heading_along(v: &Vector3<f64>, a: &Vector3<f64>, j: &Vector3<f64>) -> Option<[f64; 3]> {
    let d = v.x * v.x + v.y * v.y;
    if d < 1e-12 {
        return None;
    }
    let n = v.x * a.y - v.y * a.x;
    let dn = v.x * j.y - v.y * j.x;
    let dd = 2.0 * (v.x * a.x + v.y * a.y);
    Some([v.y.atan2(v.x), n / d, (dn * d - n * dd) / (d * d)])
}

/// A sample facing along its horizontal velocity ([`heading_along`]; yaw 0
/// when there is too little of it).
fn sample_heading_along(
    p: Vector3<f64>,
    v: Vector3<f64>,
    a: Vector3<f64>,
    j: Vector3<f64>,
) -> ReferenceSample {
    let [yaw, yaw_rate, yaw_accel] = heading_along(&v, &a, &j).unwrap_or([0.0; 3]);
    ReferenceSample {
        position_m: p,
        velocity_m_s: v,
        acceleration_m_s2: a,
        jerk_m_s3: j,
        yaw_rad: yaw,
        yaw_rate_rad_s: yaw_rate,
        yaw_accel_rad_s2: yaw_accel,
    }
}

/// `x_d = c + [r cos(w t), r sin(w t), v_z t]`, heading along `x_d'`
/// (`b1d = x_d'/|x_d'|` projected on the horizontal plane, chapter 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HelixReference {
    /// Centre of the helix at t = 0, world frame [m]. Default `[0, 0, 0]`.
    pub center_m: [f64; 3],
    /// Radius [m]. Default 2 (thesis).
    pub radius_m: f64,
    /// Angular rate `w` [rad/s]. Default `pi/10` (thesis).
    pub angular_rate_rad_s: f64,
    /// Climb rate [m/s]. Default 0.5 (thesis).
    pub climb_rate_m_s: f64,
    /// Ease onto the helix over this long [s], from rest at `blend_from_m`:
    /// `x_d = a + s(t / T) (h(t) - a)` with the minimum-jerk `s`, so the
    /// reference starts where the vehicle waits instead of a radius away
    /// (the thesis's start is a 2 m step). Default 0: the thesis's helix.
    pub blend_in_s: f64,
    /// Where the blend starts, world frame [m]. Default `[0, 0, 0]`.
    pub blend_from_m: [f64; 3],
    /// The helix's (and the blend's) clock starts this long into the run
    /// [s]; until then the reference rests at its start point, heading as
    /// there. Through a link `d` seconds long towards the vehicle no
    /// command acts before `t = d`: starting the helix then, not at 0,
    /// keeps it from running away while nothing can follow it (the
    /// thesis's start has the vehicle follow from its first instant).
    /// Default 0.
    pub start_s: f64,
}

impl Default for HelixReference {
    fn default() -> Self {
        HelixReference {
            center_m: [0.0, 0.0, 0.0],
            radius_m: 2.0,
            angular_rate_rad_s: PI / 10.0,
            climb_rate_m_s: 0.5,
            blend_in_s: 0.0,
            blend_from_m: [0.0, 0.0, 0.0],
            start_s: 0.0,
        }
    }
}

impl HelixReference {
    fn sample(&self, t_s: f64) -> ReferenceSample {
        if t_s >= self.start_s {
            return self.blended(t_s - self.start_s);
        }
        // At rest where it will start.
        let start = self.blended(0.0);
        ReferenceSample::hover(start.position_m, start.yaw_rad)
    }

    /// The helix, eased in with `blend_in_s`, on its own clock.
    fn blended(&self, t_s: f64) -> ReferenceSample {
        let helix = self.helix(t_s);
        if !(self.blend_in_s > 0.0 && t_s < self.blend_in_s) {
            return helix;
        }
        // Product rule on a + s (h - a), up to the jerk.
        let [s0, s1, s2, s3] = min_jerk(t_s.max(0.0) / self.blend_in_s, self.blend_in_s);
        let d = helix.position_m - Vector3::from(self.blend_from_m);
        let (h1, h2, h3) = (helix.velocity_m_s, helix.acceleration_m_s2, helix.jerk_m_s3);
        let p = Vector3::from(self.blend_from_m) + d * s0;
        let v = d * s1 + h1 * s0;
        let a = d * s2 + h1 * (2.0 * s1) + h2 * s0;
        let j = d * s3 + h1 * (3.0 * s2) + h2 * (3.0 * s1) + h3 * s0;
        sample_heading_along(p, v, a, j)
    }

    /// The helix itself, `h(t)`.
    fn helix(&self, t_s: f64) -> ReferenceSample {
        let (r, w) = (self.radius_m, self.angular_rate_rad_s);
        let (s, c) = (w * t_s).sin_cos();
        let p = Vector3::from(self.center_m) + Vector3::new(r * c, r * s, self.climb_rate_m_s * t_s);
        let v = Vector3::new(-r * w * s, r * w * c, self.climb_rate_m_s);
        let a = Vector3::new(-r * w * w * c, -r * w * w * s, 0.0);
        let j = Vector3::new(r * w * w * w * s, -r * w * w * w * c, 0.0);
        sample_heading_along(p, v, a, j)
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        finite3("center_m", &self.center_m)?;
        finite("radius_m", self.radius_m)?;
        finite("angular_rate_rad_s", self.angular_rate_rad_s)?;
        finite("climb_rate_m_s", self.climb_rate_m_s)?;
        crate::error::non_negative("blend_in_s", self.blend_in_s)?;
        crate::error::non_negative("start_s", self.start_s)?;
        finite3("blend_from_m", &self.blend_from_m)
    }
}

/// The chapter-3 flight plan (SPEC section 7): climb at `climb_rate_m_s` for
/// `climb_duration_s`, fly a circle of `radius_m` with period `period_s` at
/// the reached altitude until `circle_end_s`, hover until `hover_end_s`,
/// descend at `descent_rate_m_s` until `descent_end_s`, then hold.
///
/// The circle's centre lies `radius_m` towards -x of the start, so the circle
/// starts (phase 0) exactly above the climb point: position is continuous at
/// every phase change. Velocity is not (0.5 m/s up, then 0.63 m/s tangential,
/// then 0, then 0.5 m/s down): the plan is flown as written, each instant
/// sampled from the phase it lies in (right-continuous at the boundaries), so
/// the controller sees the velocity step once per boundary; acceleration
/// and jerk are those of the active phase. Use `waypoints` for a reference
/// smooth in velocity.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FlightPlanReference {
    /// Take-off point, world frame [m]. Default `[0, 0, 0]`.
    pub start_m: [f64; 3],
    /// Heading held throughout [rad]. Default 0.
    pub yaw_rad: f64,
    /// Climb rate [m/s]. Default 0.5.
    pub climb_rate_m_s: f64,
    /// Climb duration [s] (altitude gain = rate x duration = 5 m). Default 10.
    pub climb_duration_s: f64,
    /// Circle radius [m]. Default 2.
    pub radius_m: f64,
    /// Circle period [s]. Default 20.
    pub period_s: f64,
    /// End of the circle phase [s since start]. Default 90.
    pub circle_end_s: f64,
    /// End of the hover phase [s since start]. Default 100.
    pub hover_end_s: f64,
    /// Descent rate [m/s]. Default 0.5.
    pub descent_rate_m_s: f64,
    /// End of the descent [s since start]. Default 110.
    pub descent_end_s: f64,
}

impl Default for FlightPlanReference {
    fn default() -> Self {
        FlightPlanReference {
            start_m: [0.0, 0.0, 0.0],
            yaw_rad: 0.0,
            climb_rate_m_s: 0.5,
            climb_duration_s: 10.0,
            radius_m: 2.0,
            period_s: 20.0,
            circle_end_s: 90.0,
            hover_end_s: 100.0,
            descent_rate_m_s: 0.5,
            descent_end_s: 110.0,
        }
    }
}

impl FlightPlanReference {
    fn sample(&self, t_s: f64) -> ReferenceSample {
        let start = Vector3::from(self.start_m);
        let hold = |p: Vector3<f64>| ReferenceSample::hover(p, self.yaw_rad);
        let top = start + Vector3::new(0.0, 0.0, self.climb_rate_m_s * self.climb_duration_s);
        let w = 2.0 * PI / self.period_s;
        let r = self.radius_m;
        let centre = top - Vector3::new(r, 0.0, 0.0);
        let on_circle = |t: f64| {
            let (s, c) = (w * (t - self.climb_duration_s)).sin_cos();
            (
                centre + Vector3::new(r * c, r * s, 0.0),
                Vector3::new(-r * w * s, r * w * c, 0.0),
                Vector3::new(-r * w * w * c, -r * w * w * s, 0.0),
                Vector3::new(r * w * w * w * s, -r * w * w * w * c, 0.0),
            )
        };
        if t_s < 0.0 {
            return hold(start);
        }
        if t_s < self.climb_duration_s {
            let mut s = hold(start + Vector3::new(0.0, 0.0, self.climb_rate_m_s * t_s));
            s.velocity_m_s.z = self.climb_rate_m_s;
            return s;
        }
        if t_s < self.circle_end_s {
            let (p, v, a, j) = on_circle(t_s);
            let mut s = hold(p);
            s.velocity_m_s = v;
            s.acceleration_m_s2 = a;
            s.jerk_m_s3 = j;
            return s;
        }
        let end_of_circle = on_circle(self.circle_end_s).0;
        if t_s < self.hover_end_s {
            return hold(end_of_circle);
        }
        let descent_t = t_s.min(self.descent_end_s) - self.hover_end_s;
        let mut s = hold(end_of_circle - Vector3::new(0.0, 0.0, self.descent_rate_m_s * descent_t));
        if t_s < self.descent_end_s {
            s.velocity_m_s.z = -self.descent_rate_m_s;
        }
        s
    }

    pub fn validate(&self) -> Result<(), ConfigError> {
        finite3("start_m", &self.start_m)?;
        finite("yaw_rad", self.yaw_rad)?;
        finite("climb_rate_m_s", self.climb_rate_m_s)?;
        positive("climb_duration_s", self.climb_duration_s)?;
        finite("radius_m", self.radius_m)?;
        positive("period_s", self.period_s)?;
        finite("descent_rate_m_s", self.descent_rate_m_s)?;
        let order = [
            ("climb_duration_s", self.climb_duration_s),
            ("circle_end_s", self.circle_end_s),
            ("hover_end_s", self.hover_end_s),
            ("descent_end_s", self.descent_end_s),
        ];
        for pair in order.windows(2) {
            finite(pair[1].0, pair[1].1)?;
            if pair[1].1 < pair[0].1 {
                return Err(ConfigError::invalid(
                    pair[1].0,
                    format!("must not be before {} ({}), got {}", pair[0].0, pair[0].1, pair[1].1),
                ));
            }
        }
        Ok(())
    }
}

impl ReferenceConfig {
    /// The same reference shifted by `offset_m` (world frame): a formation
    /// member flies the shared reference at its own offset.
    pub fn offset_by(&self, offset_m: [f64; 3]) -> ReferenceConfig {
        let shift = |p: &mut [f64; 3]| {
            for (axis, value) in p.iter_mut().enumerate() {
                *value += offset_m[axis];
            }
        };
        let mut shifted = self.clone();
        match &mut shifted {
            ReferenceConfig::Hover(h) => shift(&mut h.position_m),
            ReferenceConfig::Waypoints(w) => w.waypoints.iter_mut().for_each(|p| shift(&mut p.position_m)),
            ReferenceConfig::Helix(h) => shift(&mut h.center_m),
            ReferenceConfig::FlightPlan(f) => shift(&mut f.start_m),
        }
        shifted
    }
}
