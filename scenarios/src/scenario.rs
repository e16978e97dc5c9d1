//! Scenario files: one TOML document that sets up a whole run (vehicle,
//! netsim per direction, ground, duration, seeds, metrics), and the
//! `--set path=value` overrides applied on top of it before it is checked.
//!
//! Each section is the owning crate's own configuration type, embedded as is
//! (one place for each fact): `[vehicle]` is `teleop_vehicle::VehicleConfig`,
//! `[netsim.forward]`/`[netsim.backward]` are `teleop_netsim::LinkConfig`,
//! `[ground]` is `teleop_ground::GroundConfig`.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use teleop_ground::GroundConfig;
use teleop_netsim::NetsimConfig;
use teleop_protocol::EARLIER_COMMANDS;
use teleop_vehicle::VehicleConfig;

/// A whole run. Only `duration_s` is required; every other field has the
/// default written on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Name in reports and output files. Default: the file name without
    /// its extension.
    #[serde(default)]
    pub name: String,
    /// One line on what the scenario shows. Default: empty.
    #[serde(default)]
    pub description: String,
    /// Simulated time to run, seconds. Required.
    pub duration_s: f64,
    /// Master seed; every random stream (sensor noise, gusts, each netsim
    /// direction) derives its own seed from it. Default: 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// The ground starts from each vehicle's true initial state at t = 0
    /// instead of waiting for its first state packet, as chapter 5 does ("the
    /// state predictor was initialised with the same initial condition as
    /// that of the system"). Default false.
    #[serde(default)]
    pub ground_knows_initial_state: bool,
    /// The vehicle (or every vehicle of a fleet, before each member's
    /// changes). Default: `VehicleConfig::default()`.
    #[serde(default)]
    pub vehicle: VehicleConfig,
    /// Extra vehicles flown by the same ground (centralised control); empty
    /// for a single vehicle with id 1.
    #[serde(default)]
    pub fleet: Vec<FleetMember>,
    /// Link impairments per direction. Default: perfect links.
    #[serde(default)]
    pub netsim: NetsimConfig,
    /// The ground station. Default: `GroundConfig::default()`, except that
    /// `forward_delay_nominal_s` / `backward_delay_nominal_s`, unless given,
    /// are the netsim links' `delay_s + jitter_s`; the forward one at least
    /// the delay within which the playout quantile of the commands reach
    /// the vehicle, repeats included ([`forward_prior_s`]: on a FIFO link
    /// that is far past one jitter).
    #[serde(default)]
    pub ground: GroundConfig,
    /// How the run is scored.
    #[serde(default)]
    pub metrics: MetricsConfig,
    /// Live runs add this to the ground's nominal forward delay, s: the
    /// transport's own latency (zenoh through the relay on loopback: a
    /// fraction of a millisecond on an idle host, but 2-5 ms at the median
    /// on a 2-core VM slow to wake its threads), so commands reach the
    /// vehicle before their apply time and wait in its jitter buffer
    /// instead of arriving late. Default 0.005 (0.002 left three quarters
    /// of the commands late on such a VM, 0.005 about a quarter).
    #[serde(default = "default_live_transport_margin_s")]
    pub live_transport_margin_s: f64,
}

fn default_live_transport_margin_s() -> f64 {
    0.005
}

fn default_seed() -> u64 {
    1
}

/// One vehicle of a fleet: its id and its offset from the shared reference
/// and initial position (a formation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FleetMember {
    /// Vehicle id; unique, and not 0.
    pub id: u32,
    /// Offset added to the reference and to the initial position, world
    /// frame, metres. Default: zero.
    #[serde(default)]
    pub offset_m: [f64; 3],
}

/// How a run is scored (metrics JSON, SPEC section 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MetricsConfig {
    /// Half-width of the settling band per axis, metres. Default 0.02
    /// (the thesis's band).
    pub band_m: f64,
    /// A position error beyond this, metres, is divergence: the run is
    /// unstable and stops early. Default 50.
    pub divergence_m: f64,
    /// Whether failsafe entries are part of the plan (a link-loss test);
    /// otherwise any failsafe makes the run unstable. Default false.
    pub expect_failsafe: bool,
    /// Rate of the trace CSV rows, Hz (metrics use every plant step).
    /// Default 100.
    pub trace_rate_hz: f64,
    /// Radius of the `settled` verdict's band around the reference (norm of
    /// the position error at the end of the run), metres. Default 0.05.
    pub settle_band_m: f64,
    /// Whether the run is expected to end settled: `teleop run` then exits
    /// non-zero (3) when it does not. Default true; tracking scenarios that
    /// end off their reference by design, and sweeps probing the edge, set
    /// it false.
    pub expect_settled: bool,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        MetricsConfig {
            band_m: 0.02,
            divergence_m: 50.0,
            expect_failsafe: false,
            trace_rate_hz: 100.0,
            settle_band_m: 0.05,
            expect_settled: true,
        }
    }
}

/// Why a scenario was refused. Every message names the file and the field.
#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("cannot read scenario {path}: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("scenario {path}: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("scenario {path}: {field}: {message}")]
    Invalid { path: PathBuf, field: String, message: String },
    #[error("override `{text}`: {message}")]
    Override { text: String, message: String },
}

/// One `--set path=value` override: a dotted field path and a TOML value
/// (a bare word that is not valid TOML is taken as a string, so
/// `--set ground.predictor.kind=replay` works without quotes).
#[derive(Debug, Clone, PartialEq)]
pub struct Override {
    pub path: Vec<String>,
    pub value: toml::Value,
    /// As typed, for messages.
    pub text: String,
}

impl std::str::FromStr for Override {
    type Err = ScenarioError;

    fn from_str(text: &str) -> Result<Override, ScenarioError> {
        let err =
            |message: &str| ScenarioError::Override { text: text.to_string(), message: message.to_string() };
        let (path, value) = text.split_once('=').ok_or_else(|| err("expected path=value"))?;
        let path: Vec<String> = path.trim().split('.').map(|s| s.trim().to_string()).collect();
        if path.iter().any(|p| p.is_empty()) {
            return Err(err("the path has an empty segment"));
        }
        Ok(Override { path, value: parse_value(value.trim()), text: text.to_string() })
    }
}

/// A TOML value from command-line text; bare words become strings.
pub fn parse_value(text: &str) -> toml::Value {
    match toml::from_str::<toml::Table>(&format!("v = {text}")) {
        Ok(mut table) => table.remove("v").unwrap_or_else(|| toml::Value::String(text.to_string())),
        Err(_) => toml::Value::String(text.to_string()),
    }
}

/// Sets `path` in `table` to `value`, creating tables on the way; refuses
/// to descend into a value that is not a table.
pub fn apply_override(table: &mut toml::Table, ov: &Override) -> Result<(), ScenarioError> {
    let (last, parents) = ov.path.split_last().expect("paths have at least one segment");
    let mut node = table;
    for (i, segment) in parents.iter().enumerate() {
        let entry = node.entry(segment.clone()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        node = entry.as_table_mut().ok_or_else(|| ScenarioError::Override {
            text: ov.text.clone(),
            message: format!("`{}` is a value, not a table", ov.path[..=i].join(".")),
        })?;
    }
    node.insert(last.clone(), ov.value.clone());
    Ok(())
}

impl Scenario {
    /// Reads, overrides and checks a scenario file. Relative paths inside it
    /// (delay tables) are taken relative to the file.
    pub fn load(path: &Path, overrides: &[Override]) -> Result<Scenario, ScenarioError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ScenarioError::Read { path: path.to_path_buf(), source })?;
        let mut scenario = Scenario::from_toml_str(&text, path, overrides)?;
        if let Some(dir) = path.parent() {
            scenario.netsim.resolve_paths(dir);
        }
        if scenario.name.is_empty() {
            scenario.name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        }
        Ok(scenario)
    }

    /// Parses `text` (named `origin` in messages), applies the overrides and
    /// checks every section.
    pub fn from_toml_str(
        text: &str,
        origin: &Path,
        overrides: &[Override],
    ) -> Result<Scenario, ScenarioError> {
        let parse_err = |message: String| ScenarioError::Parse { path: origin.to_path_buf(), message };
        let mut table: toml::Table = toml::from_str(text).map_err(|e| parse_err(e.to_string()))?;
        for ov in overrides {
            apply_override(&mut table, ov)?;
        }
        // Re-serialise so errors from the typed parse carry the offending
        // key path and its line, overrides included.
        let merged = toml::to_string(&table).map_err(|e| parse_err(e.to_string()))?;
        let mut scenario: Scenario = toml::from_str(&merged).map_err(|e| parse_err(e.to_string()))?;
        // The ground is told the link's nominal delays unless the file says
        // otherwise (set them to model a mismatch): base delay plus jitter,
        // so jittered commands arrive early and wait in the jitter buffer.
        let ground = table.get("ground").and_then(toml::Value::as_table);
        let given = |key: &str| ground.is_some_and(|g| g.contains_key(key));
        if !given("forward_delay_nominal_s") {
            scenario.ground.forward_delay_nominal_s = forward_prior_s(&scenario);
        }
        if !given("backward_delay_nominal_s") {
            let link = &scenario.netsim.backward;
            scenario.ground.backward_delay_nominal_s = link.delay_s + link.jitter_s;
        }
        scenario.validate().map_err(|(field, message)| ScenarioError::Invalid {
            path: origin.to_path_buf(),
            field,
            message,
        })?;
        Ok(scenario)
    }

    /// Checks ranges that serde cannot: returns the field path and the reason.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(self.duration_s.is_finite() && self.duration_s > 0.0) {
            return Err((
                "duration_s".into(),
                format!("must be a positive number of seconds, got {}", self.duration_s),
            ));
        }
        self.vehicle.validate().map_err(|e| ("vehicle".to_string(), e.to_string()))?;
        self.netsim.validate().map_err(|e| ("netsim".to_string(), e.to_string()))?;
        self.ground.validate().map_err(|e| ("ground".to_string(), e.to_string()))?;
        let m = &self.metrics;
        if !(m.band_m.is_finite() && m.band_m > 0.0) {
            return Err(("metrics.band_m".into(), format!("must be positive, got {}", m.band_m)));
        }
        if !(m.divergence_m.is_finite() && m.divergence_m > m.band_m) {
            return Err((
                "metrics.divergence_m".into(),
                format!("must exceed metrics.band_m, got {}", m.divergence_m),
            ));
        }
        if !(m.settle_band_m.is_finite() && m.settle_band_m > 0.0) {
            return Err((
                "metrics.settle_band_m".into(),
                format!("must be positive, got {}", m.settle_band_m),
            ));
        }
        if !(m.trace_rate_hz.is_finite() && m.trace_rate_hz > 0.0) {
            return Err((
                "metrics.trace_rate_hz".into(),
                format!("must be positive, got {}", m.trace_rate_hz),
            ));
        }
        if !(self.live_transport_margin_s.is_finite() && self.live_transport_margin_s >= 0.0) {
            return Err((
                "live_transport_margin_s".into(),
                format!("must be a non-negative number of seconds, got {}", self.live_transport_margin_s),
            ));
        }
        let mut ids: Vec<u32> = self.fleet.iter().map(|f| f.id).collect();
        ids.sort_unstable();
        if ids.windows(2).any(|w| w[0] == w[1]) || ids.contains(&0) {
            return Err(("fleet".into(), "ids must be unique and non-zero".into()));
        }
        if let Some((i, _)) =
            self.fleet.iter().enumerate().find(|(_, f)| f.offset_m.iter().any(|v| !v.is_finite()))
        {
            return Err((format!("fleet[{i}].offset_m"), "must be finite".into()));
        }
        Ok(())
    }

    /// The vehicles of the run: id and formation offset.
    pub fn members(&self) -> Vec<FleetMember> {
        if self.fleet.is_empty() {
            vec![FleetMember { id: 1, offset_m: [0.0; 3] }]
        } else {
            self.fleet.clone()
        }
    }
}

/// Random-stream ids under the master seed, the same in both runtimes.
pub const STREAM_VEHICLE: u64 = 1;
pub const STREAM_FORWARD: u64 = 2;
pub const STREAM_BACKWARD: u64 = 3;
/// The live relay's seed (it derives its two lines from it).
pub const STREAM_RELAY: u64 = 4;

impl Scenario {
    /// The configuration of one fleet member: the shared vehicle section
    /// with the member's offset added to its initial position.
    pub fn vehicle_config(&self, member: &FleetMember) -> VehicleConfig {
        let mut config = self.vehicle.clone();
        for (axis, offset) in member.offset_m.iter().enumerate() {
            config.initial.position_m[axis] += offset;
        }
        config
    }

    /// The reference one fleet member flies: the shared one at its offset.
    pub fn reference(&self, member: &FleetMember) -> teleop_ground::reference::ReferenceConfig {
        self.ground.reference.offset_by(member.offset_m)
    }
}

/// A seed for stream `stream` of vehicle `id`, derived from the master seed
/// (splitmix64), so streams are independent and stable.
pub fn derive_seed(master: u64, id: u32, stream: u64) -> u64 {
    let mut z = master ^ (u64::from(id) << 32) ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The forward delay the ground is told when the file does not say:
/// `delay_s + jitter_s`, or, if longer, the delay within which the
/// playout's quantile of the commands, sent at the control rate and each
/// repeated by the [`EARLIER_COMMANDS`] after it, reach the vehicle on the
/// configured link (`teleop_netsim::availability_delay_s`, losses left
/// out). With overtaking the repeats keep that below one jitter, so such
/// links keep `delay_s + jitter_s`; on a FIFO link a slow packet holds back
/// every one behind it and commands stamped `delay_s + jitter_s` ahead
/// mostly arrived late (20 ms normal jitter at 1 kHz: 75 % until the
/// playout had measured the link, which chapter 3's scenario did not
/// survive at 0.5 s each way). An empirical table's link, or one the
/// netsim section refuses (reported by its own check), keeps `delay_s +
/// jitter_s`.
fn forward_prior_s(scenario: &Scenario) -> f64 {
    let link = &scenario.netsim.forward;
    let nominal = link.delay_s + link.jitter_s;
    if link.jitter_s <= 0.0 || link.distribution == teleop_netsim::Distribution::Empirical {
        return nominal;
    }
    let period_s = 1.0 / scenario.ground.control_rate_hz;
    let quantile = scenario.ground.playout.quantile;
    match teleop_netsim::availability_delay_s(link, period_s, EARLIER_COMMANDS, quantile, PRIOR_SEED) {
        Ok(prior) => nominal.max(prior),
        Err(_) => nominal,
    }
}

/// Seed of [`forward_prior_s`]'s draws: a property of the link, the same
/// for every run seed.
const PRIOR_SEED: u64 = 0x0070_7269_6f72;
