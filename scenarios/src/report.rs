//! `teleop report` (issue 6): the thesis's simulations (SPEC section 7,
//! chapters 3, 4, 6 and 7) run from the shipped scenario files, our figures
//! beside the thesis's with their ratio, a plot per scenario, and the same
//! runs through a delayed link with and without a predictor, which the thesis
//! never did for these controllers.
//!
//! Every compared pair is one scenario file and the overrides that switch the
//! compared feature off, listed in [`experiments`] (and in each file's header
//! comment). Runs go through [`crate::sweep::parallel_map`], so the report is
//! the same whatever the number of workers: no timings, no dates.

use crate::lockstep::{run_lockstep, RunOptions};
use crate::metrics::RunMetrics;
use crate::plot::{LinePlot, PlotPoint, PlotSeries};
use crate::scenario::{Override, Scenario};
use crate::sweep::parallel_map;
use crate::trace::Trace;
use nalgebra::{Matrix3, Vector3};
use std::fmt::Write;
use std::path::Path;
use teleop_vehicle::frames::world_from_body_from_euler_zyx;

/// `Psi = tr(I - R) / 2` at or below this counts as attitude stabilised
/// (about 0.8 degrees of rotation).
pub const ATTITUDE_BAND_PSI: f64 = 1e-4;

/// The exponential law compared with chapter 7's finite-time law: chapter 3's
/// law without observer, with table 7.1's counterparts (the thesis gives no
/// gains for it).
pub const CH7_EXPONENTIAL: &str = "ground.controller={kind=\"geometric\",observer_enabled=false,\
position_gain_n_m=[2.0,2.0,2.0],velocity_gain_n_s_m=[2.0,2.0,2.0],attitude_gain_nm=[1.0,1.0,1.0],\
angular_rate_gain_nm_s_rad=[2.0,2.0,2.0]}";

/// One run of a comparison: a scenario file and overrides on top of it.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    pub label: String,
    /// File name inside the scenario directory.
    pub file: String,
    /// `path=value` texts, as for `--set`.
    pub overrides: Vec<String>,
}

impl Variant {
    fn new(label: &str, file: &str, overrides: &[&str]) -> Variant {
        Variant {
            label: label.to_string(),
            file: file.to_string(),
            overrides: overrides.iter().map(|s| s.to_string()).collect(),
        }
    }

    /// The command line that runs this variant.
    pub fn command(&self) -> String {
        let mut c = format!("teleop run scenarios/{} --lockstep", self.file);
        for o in &self.overrides {
            let _ = write!(c, " --set '{o}'");
        }
        c
    }
}

/// What the thesis reports for a comparison.
#[derive(Debug, Clone, PartialEq)]
pub enum ThesisClaim {
    /// RMS position error per axis, m, with and without the feature.
    Rms { with_m: [f64; 3], without_m: [f64; 3] },
    /// Time to enter (and stay in) the 0.02 m band, s, roughly, all axes.
    Settling { with_s: f64, without_s: f64 },
    /// The attitude stabilises within `within_s` with the feature; the
    /// baseline does not.
    Attitude { within_s: f64 },
}

/// One row of SPEC section 7: the feature run, its baseline, extra runs
/// (chapter 6's other delays and the mismatch) and the thesis's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Experiment {
    pub id: String,
    pub title: String,
    pub feature: Variant,
    pub baseline: Variant,
    pub extra: Vec<Variant>,
    pub claim: ThesisClaim,
}

impl Experiment {
    fn is_attitude(&self) -> bool {
        matches!(self.claim, ThesisClaim::Attitude { .. })
    }
}

/// The compared runs of chapters 3, 4, 6 and 7, in report order.
pub fn experiments() -> Vec<Experiment> {
    let rms = |with_m, without_m| ThesisClaim::Rms { with_m, without_m };
    let pair = |id: &str, title: &str, feature: &str, baseline: &str, off: &str, claim| Experiment {
        id: id.to_string(),
        title: title.to_string(),
        feature: Variant::new(feature, &format!("{id}.toml"), &[]),
        baseline: Variant::new(baseline, &format!("{id}.toml"), &[off]),
        extra: Vec::new(),
        claim,
    };
    let no_obs = "ground.controller.observer_enabled=false";
    let no_cg = "ground.controller.cg_compensation_enabled=false";
    let mut ch6 = pair(
        "ch6-attitude",
        "Chapter 6: predictor-feedback attitude stabilisation, input delay D = 0.1 s",
        "predictor feedback (replay), D = 0.1 s",
        "same law, no predictor, D = 0.1 s",
        "ground.predictor.kind=none",
        ThesisClaim::Attitude { within_s: 5.0 },
    );
    for d in ["0.05", "0.2", "0.3"] {
        ch6.extra.push(Variant::new(
            &format!("predictor feedback (replay), D = {d} s"),
            "ch6-attitude.toml",
            &[&format!("netsim.forward.delay_s={d}")],
        ));
    }
    ch6.extra.push(Variant::new(
        "predictor feedback (replay), D0 = 0.1 s, true D = 0.11 s",
        "ch6-attitude-mismatch.toml",
        &[],
    ));
    vec![
        pair(
            "ch3-ndob-I",
            "Chapter 3, scenario I: geometric control with disturbance observer, ramp disturbance",
            "with NDOB",
            "without NDOB (exponential)",
            no_obs,
            rms([0.3363, 0.0771, 0.0253], [0.4069, 0.2450, 0.1039]),
        ),
        pair(
            "ch3-ndob-II",
            "Chapter 3, scenario II: geometric control with disturbance observer, constant disturbance",
            "with NDOB",
            "without NDOB (exponential)",
            no_obs,
            rms([0.3358, 0.0749, 0.0245], [0.3634, 0.1809, 0.0716]),
        ),
        pair(
            "ch4-cg-I",
            "Chapter 4, scenario I: adaptive CG compensation, r_G = [0.02, 0.02, 0.01] m",
            "with CG compensation",
            "without CG compensation",
            no_cg,
            rms([0.2627, 0.1157, 0.0328], [0.3287, 0.2652, 0.0275]),
        ),
        pair(
            "ch4-cg-II",
            "Chapter 4, scenario II: adaptive CG compensation, r_G = [0.04, 0.04, 0.02] m",
            "with CG compensation",
            "without CG compensation",
            no_cg,
            rms([0.2625, 0.1159, 0.0329], [0.5497, 0.5049, 0.0930]),
        ),
        ch6,
        pair(
            "ch7-ft",
            "Chapter 7: finite-time geometric control, no disturbance",
            "finite-time",
            "exponential",
            CH7_EXPONENTIAL,
            ThesisClaim::Settling { with_s: 5.0, without_s: 25.0 },
        ),
        pair(
            "ch7-dist",
            "Chapter 7: finite-time geometric control, ramp disturbance",
            "finite-time",
            "exponential",
            CH7_EXPONENTIAL,
            rms([0.3621, 0.1880, 0.0849], [2.9028, 2.8644, 0.6898]),
        ),
    ]
}

/// Delays of the link study, seconds each way.
pub const LINK_DELAYS_S: [f64; 2] = [0.1, 0.5];

/// Predictors of the link study: label and the `ground.predictor` value.
pub const LINK_PREDICTORS: [(&str, &str); 3] = [
    ("none", "ground.predictor={kind=\"none\"}"),
    ("replay", "ground.predictor={kind=\"replay\"}"),
    ("ch5 (auto gains)", "ground.predictor={kind=\"ch5\",gains=\"auto\"}"),
];

/// Delays of the jitter study (issue 18), seconds each way.
pub const JITTER_DELAYS_S: [f64; 3] = [0.25, 0.5, 1.0];

/// Jitter of the jitter study: 20 ms normal, each way.
pub const JITTER_OVERRIDES: [&str; 4] = [
    "netsim.forward.jitter_s=0.02",
    "netsim.backward.jitter_s=0.02",
    "netsim.forward.distribution=normal",
    "netsim.backward.distribution=normal",
];

/// The replay settings that fly chapter 3's ramp disturbance through delay
/// (issue 18): the residual observer at 10 1/s tracking the disturbance's
/// slope and extrapolating it up to 0.5 s ahead (`disturbance_trend_s`),
/// and a vehicle that holds level until the first command, which is sent
/// at once (the ramp starts at zero: there is nothing to learn first).
pub const CH3_TREND_OVERRIDES: [&str; 4] = [
    "ground.predictor.disturbance_rate_per_s=10.0",
    "ground.predictor.disturbance_trend_s=0.5",
    "ground.predictor.idle_learning_s=0.0",
    "vehicle.idle_hold=\"hold_level\"",
];

/// [`CH3_TREND_OVERRIDES`] with the helix started when the first command
/// can act, a forward delay into the run (`start_s`; [`DELAY_PLACEHOLDER`]
/// is the row's delay each way).
pub const CH3_TREND_DELAYED_START_OVERRIDES: [&str; 5] = [
    CH3_TREND_OVERRIDES[0],
    CH3_TREND_OVERRIDES[1],
    CH3_TREND_OVERRIDES[2],
    CH3_TREND_OVERRIDES[3],
    "ground.reference.start_s={delay}",
];

/// In an override of [`JITTER_CONTROLLERS`], replaced by the row's delay
/// each way [s].
pub const DELAY_PLACEHOLDER: &str = "{delay}";

/// The replay settings that fly chapter 4's CG scenario through delay
/// (issue 18): the residual torque as a lever on the thrust at 10 1/s, the
/// nominal model rather than the adaptive law's estimates, and a vehicle
/// that holds level while the observer learns.
pub const CH4_LEVER_OVERRIDES: [&str; 4] = [
    "ground.predictor.disturbance_rate_per_s=10.0",
    "ground.predictor.torque_per_thrust=true",
    "ground.predictor.use_controller_model=false",
    "vehicle.idle_hold=\"hold_level\"",
];

/// [`CH4_LEVER_OVERRIDES`] with the helix eased in from rest over 3 s
/// instead of the thesis's 2 m step start.
pub const CH4_LEVER_EASED_OVERRIDES: [&str; 5] = [
    CH4_LEVER_OVERRIDES[0],
    CH4_LEVER_OVERRIDES[1],
    CH4_LEVER_OVERRIDES[2],
    CH4_LEVER_OVERRIDES[3],
    "ground.reference.blend_in_s=3.0",
];

/// In an override of [`JITTER_CONTROLLERS`], replaced by the dead time
/// before a vehicle that holds level while the replay learns is first
/// commanded: both of the row's delays plus the replay's default
/// `idle_learning_s` (0.5 s) [s].
pub const DEAD_TIME_PLACEHOLDER: &str = "{dead_time}";

/// [`CH4_LEVER_EASED_OVERRIDES`] with the measurements held to a constant
/// age (`ground.measurement_hold`), an adaptive playout (the scenario's
/// fixed one is for the thesis's delay-free run), and the eased-in helix
/// started when the first command acts ([`DEAD_TIME_PLACEHOLDER`]).
pub const CH4_HELD_OVERRIDES: [&str; 8] = [
    CH4_LEVER_OVERRIDES[0],
    CH4_LEVER_OVERRIDES[1],
    CH4_LEVER_OVERRIDES[2],
    CH4_LEVER_OVERRIDES[3],
    CH4_LEVER_EASED_OVERRIDES[4],
    "ground.measurement_hold.enabled=true",
    "ground.playout.adaptive=true",
    "ground.reference.start_s={dead_time}",
];

/// An override of [`JITTER_CONTROLLERS`] for the row's delay each way `d`
/// [s]: its placeholders replaced.
pub fn jitter_override(override_: &str, d: f64) -> String {
    let dead_time = 2.0 * d + teleop_ground::predictors::ReplayPredictorConfig::default().idle_learning_s;
    override_
        .replace(DELAY_PLACEHOLDER, &d.to_string())
        .replace(DEAD_TIME_PLACEHOLDER, &dead_time.to_string())
}

/// Every controller on its chapter's scenario for the jitter study:
/// controller label, scenario file, and overrides after the replay
/// predictor's defaults.
pub const JITTER_CONTROLLERS: [(&str, &str, &[&str]); 10] = [
    ("geometric + NDOB (ch3)", "ch3-ndob-I.toml", &[]),
    ("geometric + NDOB (ch3), trend observer", "ch3-ndob-I.toml", &CH3_TREND_OVERRIDES),
    (
        "the same, helix started after the forward delay",
        "ch3-ndob-I.toml",
        &CH3_TREND_DELAYED_START_OVERRIDES,
    ),
    ("adaptive CG (ch4)", "ch4-cg-I.toml", &[]),
    ("adaptive CG (ch4), thrust-lever observer", "ch4-cg-I.toml", &CH4_LEVER_OVERRIDES),
    ("the same, helix eased in over 3 s", "ch4-cg-I.toml", &CH4_LEVER_EASED_OVERRIDES),
    ("the same, measurements held, helix started at the first command", "ch4-cg-I.toml", &CH4_HELD_OVERRIDES),
    ("backstepping (ch5)", "ch5-regulation.toml", &[]),
    ("predictor feedback (ch6)", "ch6-attitude.toml", &[]),
    ("finite-time (ch7)", "ch7-ft.toml", &[]),
];

/// Attitude figures from a trace.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeScore {
    /// Time after which `Psi <= ATTITUDE_BAND_PSI` to the end; `None` if it
    /// ends outside the band.
    pub settle_s: Option<f64>,
    pub final_psi: f64,
    pub max_psi: f64,
}

/// `Psi = tr(I - R) / 2` of the attitude given as ZYX Euler angles (the
/// trace's; the rotation rebuilt from them is exact even near pitch pi/2).
pub fn psi_of_euler(euler_zyx_rad: &Vector3<f64>) -> f64 {
    0.5 * (Matrix3::identity() - world_from_body_from_euler_zyx(euler_zyx_rad)).trace()
}

/// The attitude error against `R = I` over a trace (vehicle 1).
pub fn attitude_score(trace: &Trace) -> AttitudeScore {
    let mut last_outside: Option<f64> = None;
    let mut first: Option<f64> = None;
    let mut final_psi = f64::NAN;
    let mut max_psi: f64 = 0.0;
    for row in trace.rows.iter().filter(|r| r.id == 1) {
        first.get_or_insert(row.t_s);
        let psi = psi_of_euler(&row.true_euler_zyx_rad);
        final_psi = psi;
        max_psi = max_psi.max(psi);
        if psi.is_nan() || psi > ATTITUDE_BAND_PSI {
            last_outside = Some(row.t_s);
        }
    }
    let start = first.unwrap_or(0.0);
    let settle_s =
        if final_psi <= ATTITUDE_BAND_PSI { Some(last_outside.map_or(0.0, |t| t - start)) } else { None };
    AttitudeScore { settle_s, final_psi, max_psi }
}

/// One finished run, reduced to what the report shows.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub metrics: Result<RunMetrics, String>,
    pub attitude: Option<AttitudeScore>,
    /// `(t, |x - x_d|)` of vehicle 1, m, at the trace rate.
    pub position_error: Vec<(f64, f64)>,
    /// `(t, Psi)` of vehicle 1.
    pub psi: Vec<(f64, f64)>,
}

impl RunSummary {
    pub fn stable(&self) -> bool {
        self.metrics.as_ref().is_ok_and(|m| m.stable)
    }
    pub fn rms_m(&self) -> Option<[f64; 3]> {
        self.metrics.as_ref().ok().and_then(|m| m.vehicles.first()).map(|v| v.rms_position_m)
    }
    pub fn settling_s(&self) -> Option<[Option<f64>; 3]> {
        self.metrics.as_ref().ok().and_then(|m| m.vehicles.first()).map(|v| v.settling_time_s)
    }
}

/// Loads `dir/file` with `overrides` and runs it with a trace.
pub fn run_variant(dir: &Path, file: &str, overrides: &[String]) -> RunSummary {
    let failed = |e: String| RunSummary {
        metrics: Err(e),
        attitude: None,
        position_error: Vec::new(),
        psi: Vec::new(),
    };
    let parsed: Result<Vec<Override>, _> = overrides.iter().map(|o| o.parse::<Override>()).collect();
    let overrides = match parsed {
        Ok(o) => o,
        Err(e) => return failed(e.to_string()),
    };
    let scenario = match Scenario::load(&dir.join(file), &overrides) {
        Ok(s) => s,
        Err(e) => return failed(e.to_string()),
    };
    match run_lockstep(&scenario, RunOptions { trace: true, ..RunOptions::default() }, &mut |_| {}) {
        Ok(out) => {
            let trace = out.trace.unwrap_or_default();
            let rows = || trace.rows.iter().filter(|r| r.id == 1);
            let position_error = rows()
                .map(|r| (r.t_s, r.reference_position_m.map_or(f64::NAN, |p| (r.true_position_m - p).norm())))
                .collect();
            let psi = rows().map(|r| (r.t_s, psi_of_euler(&r.true_euler_zyx_rad))).collect();
            RunSummary {
                metrics: Ok(out.metrics),
                attitude: Some(attitude_score(&trace)),
                position_error,
                psi,
            }
        }
        Err(e) => failed(e.to_string()),
    }
}

/// One run of the report's plan.
#[derive(Debug, Clone)]
struct Job {
    file: String,
    overrides: Vec<String>,
}

/// The finished report: the markdown and the plots it links (file name
/// inside the image directory, plot).
#[derive(Debug, Clone)]
pub struct Report {
    pub markdown: String,
    pub plots: Vec<(String, LinePlot)>,
    /// Runs that failed to load or run (their errors are in the markdown too).
    pub failures: usize,
}

/// Runs every experiment and the link study from the scenario files in
/// `dir` on `jobs` threads; `progress(done, total, what)` after each run.
/// `img_prefix` is how the markdown reaches the image directory (e.g. `img`).
pub fn build_report(
    dir: &Path,
    img_prefix: &str,
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Report {
    let experiments = experiments();
    let mut plan: Vec<Job> = Vec::new();
    for e in &experiments {
        for v in std::iter::once(&e.feature).chain(std::iter::once(&e.baseline)).chain(&e.extra) {
            plan.push(Job { file: v.file.clone(), overrides: v.overrides.clone() });
        }
    }
    let main_runs = plan.len();
    for e in &experiments {
        for d in LINK_DELAYS_S {
            for (_, predictor) in LINK_PREDICTORS {
                let mut overrides = e.feature.overrides.clone();
                overrides.push(format!("netsim.forward.delay_s={d}"));
                overrides.push(format!("netsim.backward.delay_s={d}"));
                overrides.push(predictor.to_string());
                plan.push(Job { file: e.feature.file.clone(), overrides });
            }
        }
    }
    let link_runs = plan.len() - main_runs;
    // The jitter study: each controller's file without delay, then through
    // each delay with jitter, all with the replay predictor.
    for (_, file, extra) in JITTER_CONTROLLERS {
        for d in std::iter::once(0.0).chain(JITTER_DELAYS_S) {
            let mut overrides = vec![
                "ground.predictor={kind=\"replay\"}".to_string(),
                format!("netsim.forward.delay_s={d}"),
                format!("netsim.backward.delay_s={d}"),
            ];
            overrides.extend(extra.iter().map(|o| jitter_override(o, d)));
            if d > 0.0 {
                overrides.extend(JITTER_OVERRIDES.iter().map(|o| o.to_string()));
            }
            plan.push(Job { file: file.to_string(), overrides });
        }
    }
    let results = parallel_map(&plan, jobs, progress, |job| run_variant(dir, &job.file, &job.overrides));
    let failures = results.iter().filter(|r| r.metrics.is_err()).count();
    let (main, rest) = results.split_at(main_runs);
    let (link, jitter) = rest.split_at(link_runs);

    let mut md = String::new();
    let mut plots = Vec::new();
    md.push_str(HEADER);
    // Summary: the thesis's claims, each with our verdict.
    let mut at = 0;
    let mut sections = String::new();
    let _ = writeln!(md, "## Summary\n");
    let _ = writeln!(md, "| scenario | the thesis | ours | holds |");
    let _ = writeln!(md, "|---|---|---|---|");
    for e in &experiments {
        let n = 2 + e.extra.len();
        let runs = &main[at..at + n];
        at += n;
        let (claim, ours, holds) = verdict(e, runs);
        let _ = writeln!(
            md,
            "| [{}](#{}) | {claim} | {ours} | {} |",
            e.id,
            e.id,
            if holds { "yes" } else { "**no**" }
        );
        sections.push_str(&section(e, runs, img_prefix));
        plots.push((format!("{}.png", e.id), experiment_plot(e, runs)));
    }
    md.push('\n');
    md.push_str(&sections);
    md.push_str(&link_section(&experiments, link));
    md.push_str(&jitter_section(jitter));
    Report { markdown: md, plots, failures }
}

const HEADER: &str = "# Reproduction of the thesis's simulations\n\n\
Generated by `teleop report` from the scenario files in `scenarios/` (do not edit by hand; \
run `teleop report` again). Every run is the deterministic lockstep runtime: the same files give \
the same report.\n\n\
The thesis's runs have no network: the scenario files set both links' delays to 0 (so the \
ground's nominal delays are 0) and the predictor to `none`, except chapter 6, an input-delay \
problem, which puts the delay `D` on the forward link and uses the model-replay predictor. All run \
with ideal actuation, a 1 kHz plant (RK4), 1 kHz control and 1 kHz state sampling, the ground \
starting from the true initial state. Each file's header comment states every detail the thesis \
leaves out (horizon, filter constants, unstated gains) and the value chosen. The compared \
baseline of each pair is the same file with the overrides shown.\n\n\
Ratio = ours / thesis. RMS figures are over the whole horizon (60 s; the thesis does not state \
its horizon).\n\n";

/// A figure with `digits` decimals, or in scientific notation once a run
/// has blown up (beyond 1e4).
fn fmt_num(v: f64, digits: usize) -> String {
    if v.is_finite() && v.abs() < 1e4 {
        format!("{v:.digits$}")
    } else {
        format!("{v:.2e}")
    }
}

fn fmt3(v: [f64; 3], digits: usize) -> String {
    format!("[{}, {}, {}]", fmt_num(v[0], digits), fmt_num(v[1], digits), fmt_num(v[2], digits))
}

fn fmt_settle(s: Option<f64>) -> String {
    s.map_or("never".to_string(), |t| format!("{t:.2}"))
}

fn error_text(r: &RunSummary) -> String {
    match &r.metrics {
        Ok(m) if m.stable => "stable".into(),
        Ok(m) => format!("unstable (stopped at {:.2} s)", m.duration_s),
        Err(e) => format!("failed: {}", e.replace('|', "/").replace('\n', " ")),
    }
}

/// The thesis's claim, ours, and whether ours agrees qualitatively.
fn verdict(e: &Experiment, runs: &[RunSummary]) -> (String, String, bool) {
    let (f, b) = (&runs[0], &runs[1]);
    match &e.claim {
        ThesisClaim::Rms { with_m, without_m } => {
            let (Some(fw), Some(bw)) = (f.rms_m(), b.rms_m()) else {
                return ("RMS".into(), format!("{} / {}", error_text(f), error_text(b)), false);
            };
            let lower: Vec<usize> = (0..3).filter(|&i| with_m[i] < without_m[i]).collect();
            let axes = |ax: &[usize]| ax.iter().map(|&i| ["x", "y", "z"][i]).collect::<Vec<_>>().join(", ");
            let holds = f.stable() && b.stable() && lower.iter().all(|&i| fw[i] < bw[i]);
            (
                format!(
                    "{} lowers RMS on {}: {} vs {} m",
                    e.feature.label,
                    axes(&lower),
                    fmt3(*with_m, 4),
                    fmt3(*without_m, 4)
                ),
                format!("{} vs {} m", fmt3(fw, 4), fmt3(bw, 4)),
                holds,
            )
        }
        ThesisClaim::Settling { with_s, without_s } => {
            let (Some(fs), Some(bs)) = (f.settling_s(), b.settling_s()) else {
                return ("settling".into(), format!("{} / {}", error_text(f), error_text(b)), false);
            };
            let sooner = (0..3).all(|i| match (fs[i], bs[i]) {
                (Some(a), Some(b)) => a < b,
                (Some(_), None) => true,
                _ => false,
            });
            let show = |s: [Option<f64>; 3]| {
                format!("[{}, {}, {}]", fmt_settle(s[0]), fmt_settle(s[1]), fmt_settle(s[2]))
            };
            (
                format!("within 0.02 m after ~{with_s} s vs ~{without_s} s for the {}", e.baseline.label),
                format!("{} vs {} s (x, y, z)", show(fs), show(bs)),
                sooner,
            )
        }
        ThesisClaim::Attitude { within_s } => {
            let settled = |r: &RunSummary| {
                r.stable() && r.attitude.and_then(|a| a.settle_s).is_some_and(|t| t < *within_s)
            };
            let all_settle = settled(f) && e.extra.iter().zip(&runs[2..]).all(|(_, r)| settled(r));
            let baseline_fails = !settled(b);
            let times: Vec<String> = std::iter::once(f)
                .chain(&runs[2..])
                .map(|r| r.attitude.map_or("-".into(), |a| fmt_settle(a.settle_s)))
                .collect();
            (
                format!(
                    "stabilises within {within_s} s at D = 0.1 s, also at 0.05, 0.2, 0.3 s and under the \
                     mismatch D0 = 0.1, dD = 0.01; the non-predictive law fails at D = 0.1 s"
                ),
                format!(
                    "Psi <= 1e-4 after {} s (D = 0.1, 0.05, 0.2, 0.3, mismatch); without predictor: {}",
                    times.join(", "),
                    if baseline_fails { "does not stabilise" } else { "stabilises" }
                ),
                all_settle && baseline_fails,
            )
        }
    }
}

fn section(e: &Experiment, runs: &[RunSummary], img_prefix: &str) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "## {}\n\n{}\n", e.id, e.title);
    let _ = writeln!(s, "- {}: `{}`", e.feature.label, e.feature.command());
    let _ = writeln!(s, "- {}: `{}`", e.baseline.label, e.baseline.command());
    for v in &e.extra {
        let _ = writeln!(s, "- {}: `{}`", v.label, v.command());
    }
    s.push('\n');
    let (f, b) = (&runs[0], &runs[1]);
    match &e.claim {
        ThesisClaim::Rms { with_m, without_m } => {
            let _ = writeln!(
                s,
                "| RMS position error (m) | ours, {0} | thesis, {0} | ratio | ours, {1} | thesis, {1} | ratio |",
                e.feature.label, e.baseline.label
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|");
            let (fw, bw) = (f.rms_m(), b.rms_m());
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                let cell = |ours: Option<[f64; 3]>, thesis: [f64; 3]| match ours {
                    Some(o) => format!("{:.4} | {:.4} | {:.2}", o[i], thesis[i], o[i] / thesis[i]),
                    None => format!("- | {:.4} | -", thesis[i]),
                };
                let _ = writeln!(s, "| {axis} | {} | {} |", cell(fw, *with_m), cell(bw, *without_m));
            }
            let _ = writeln!(
                s,
                "\nOutcome: {}: {}; {}: {}.\n",
                e.feature.label,
                error_text(f),
                e.baseline.label,
                error_text(b)
            );
        }
        ThesisClaim::Settling { with_s, without_s } => {
            let _ = writeln!(
                s,
                "| time to enter and stay in the 0.02 m band (s) | ours, {0} | thesis, {0} | ratio | ours, {1} | thesis, {1} | ratio |",
                e.feature.label, e.baseline.label
            );
            let _ = writeln!(s, "|---|---|---|---|---|---|---|");
            let (fs, bs) = (f.settling_s(), b.settling_s());
            for (i, axis) in ["x", "y", "z"].iter().enumerate() {
                let cell = |ours: Option<[Option<f64>; 3]>, thesis: f64| match ours.and_then(|o| o[i]) {
                    Some(o) => format!("{o:.2} | ~{thesis} | {:.2}", o / thesis),
                    None => format!("never | ~{thesis} | -"),
                };
                let _ = writeln!(s, "| {axis} | {} | {} |", cell(fs, *with_s), cell(bs, *without_s));
            }
            if let (Some(fw), Some(bw)) = (f.rms_m(), b.rms_m()) {
                let _ = writeln!(
                    s,
                    "\nRMS position error (the thesis gives none for this run): {} {} m, {} {} m.",
                    e.feature.label,
                    fmt3(fw, 4),
                    e.baseline.label,
                    fmt3(bw, 4)
                );
            }
            let _ = writeln!(
                s,
                "\nOutcome: {}: {}; {}: {}.\n",
                e.feature.label,
                error_text(f),
                e.baseline.label,
                error_text(b)
            );
        }
        ThesisClaim::Attitude { within_s } => {
            let _ = writeln!(s, "| run | thesis | outcome | Psi <= 1e-4 from (s) | final Psi | max Psi |");
            let _ = writeln!(s, "|---|---|---|---|---|---|");
            let variants: Vec<&Variant> =
                std::iter::once(&e.feature).chain(std::iter::once(&e.baseline)).chain(&e.extra).collect();
            for (i, (v, r)) in variants.iter().zip(runs).enumerate() {
                let thesis =
                    if i == 1 { "fails".to_string() } else { format!("stabilises within {within_s} s") };
                let (settle, fin, max) = match r.attitude {
                    Some(a) => {
                        (fmt_settle(a.settle_s), format!("{:.1e}", a.final_psi), format!("{:.3}", a.max_psi))
                    }
                    None => ("-".into(), "-".into(), "-".into()),
                };
                let _ =
                    writeln!(s, "| {} | {thesis} | {} | {settle} | {fin} | {max} |", v.label, error_text(r));
            }
            s.push_str(
                "\n`Psi = tr(I - R) / 2` is the attitude error against `R = I`. The position is not \
                 controlled in this chapter (hover thrust along b3) and is not scored; a run is \
                 unstable here only on non-finite values.\n\n",
            );
        }
    }
    let what = if e.is_attitude() { "attitude error Psi" } else { "position error |x - x_d|" };
    let _ = writeln!(s, "![{} {what}]({img_prefix}/{}.png)\n", e.id, e.id);
    s
}

/// Position error (or Psi for chapter 6) against time, feature and baseline.
fn experiment_plot(e: &Experiment, runs: &[RunSummary]) -> LinePlot {
    let attitude = e.is_attitude();
    let mut plot = if attitude {
        LinePlot::new(&format!("{}: attitude error", e.id), "t (s)", "Psi = tr(I - R)/2 (log)")
    } else {
        LinePlot::new(&format!("{}: position error", e.id), "t (s)", "|x - x_d| (m, log)")
    };
    plot.log_y = true;
    plot.y_floor = if attitude { 1e-10 } else { 1e-4 };
    plot.y_ceiling = if attitude { 2.0 } else { 1e3 };
    let variants: Vec<&Variant> =
        std::iter::once(&e.feature).chain(std::iter::once(&e.baseline)).chain(&e.extra).collect();
    for (v, r) in variants.iter().zip(runs) {
        let data = if attitude { &r.psi } else { &r.position_error };
        plot.series.push(PlotSeries {
            label: v.label.clone(),
            points: data.iter().map(|&(x, y)| PlotPoint { x, y, flagged: false }).collect(),
            markers: false,
        });
    }
    plot
}

fn link_section(experiments: &[Experiment], link: &[RunSummary]) -> String {
    let mut s = String::new();
    s.push_str(
        "## Through a delayed link\n\n\
         The thesis runs these controllers without a network. Here each feature run above goes \
         through the netsim link with the same delay each way (`netsim.forward.delay_s` = \
         `netsim.backward.delay_s`, the ground's nominal delays following), with no predictor \
         (the latest measurement as is), the model-replay predictor (SPEC 5.2), and the chapter-5 \
         predictor with automatic gains (SPEC 5.1; it models the rigid body in Euler angles, with \
         no CG offset and no disturbance, so it is an approximation for chapters 3, 4 and 7, and \
         singular at chapter 6's start, pitch pi/2). Chapter 6's position is not scored: its column is the attitude (Psi <= \
         1e-4 from). A run stops (unstable) once the position error passes 50 m or a value \
         becomes non-finite; its RMS is over the time it ran.\n\n\
         | scenario | delay each way (s) | predictor | outcome | RMS position error (m) | max position error (m) | attitude settled (s) |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let mut i = 0;
    for e in experiments {
        for d in LINK_DELAYS_S {
            for (label, _) in LINK_PREDICTORS {
                let r = &link[i];
                i += 1;
                let (rms, max) = match (&r.metrics, e.is_attitude()) {
                    (Ok(m), false) => m.vehicles.first().map_or(("-".into(), "-".into()), |v| {
                        (fmt3(v.rms_position_m, 3), fmt_num(v.max_position_error_m, 3))
                    }),
                    _ => ("-".into(), "-".into()),
                };
                let att = if e.is_attitude() {
                    r.attitude.map_or("-".into(), |a| fmt_settle(a.settle_s))
                } else {
                    "-".into()
                };
                let _ =
                    writeln!(s, "| {} | {d} | {label} | {} | {rms} | {max} | {att} |", e.id, error_text(r));
            }
        }
    }
    s.push('\n');
    s
}

fn jitter_section(runs: &[RunSummary]) -> String {
    let mut s = String::new();
    s.push_str(
        "## Every controller through delay and jitter\n\n\
         Each controller on its chapter's scenario with the model-replay predictor (SPEC 5.2, with \
         its residual observer of the force and torque its model misses, and chapter 4's mass, \
         inertia and CG estimates when the controller has them), first without delay, then \
         through each delay each \
         way with 20 ms of normal jitter on both links. Settled: the final position error \
         within the scenario's band (default 0.05 m); settling per axis: the time to enter and \
         stay in the 0.02 m band (`never` if it does not within the horizon). Chapter 6 is an \
         attitude problem: its settling column is the attitude (Psi <= 1e-4 from) and it has no \
         position RMS. RMS ratio: against the same controller without delay. The trend-observer \
         row flies chapter 3 with the replay's residual observer at 10 1/s also tracking the \
         disturbance's slope and extrapolating it up to 0.5 s over the horizon \
         (`disturbance_trend_s`), the vehicle holding level until the first command, which is \
         sent at once (`idle_learning_s = 0`); the row after it also starts the helix one \
         forward delay into the run (`start_s`), when the first command can act, instead of \
         letting it run away from a vehicle nothing can move yet. The thrust-lever \
         rows fly chapter 4 with the replay's residual torque read as a lever on the thrust \
         (`torque_per_thrust`) at 10 1/s, the nominal model instead of the adaptive law's \
         estimates, and a vehicle that holds level while the observer learns (issue 18); the eased-in \
         rows also start the helix from rest where the vehicle waits (`blend_in_s`), not 2 m \
         away. The held-measurement rows also hold each state until it is the 0.99 quantile of \
         the backward delays old before the predictor gets it (`ground.measurement_hold`), so the \
         horizon stays constant under backward jitter instead of swinging with each state's \
         delay, fly an adaptive playout, and start the eased-in helix when the first command \
         acts (`start_s` = both delays plus the 0.5 s of idle learning).\n\n\
         | controller | scenario | delay each way (s) | outcome | settled | RMS position error (m) | RMS ratio | settling x, y, z (s) |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    let per = 1 + JITTER_DELAYS_S.len();
    for (c, (label, file, _)) in JITTER_CONTROLLERS.iter().enumerate() {
        let group = &runs[c * per..(c + 1) * per];
        let base_rms =
            group[0].metrics.as_ref().ok().and_then(|m| m.vehicles.first()).map(|v| v.rms_position_m);
        let attitude = file.starts_with("ch6");
        for (i, r) in group.iter().enumerate() {
            let delay =
                if i == 0 { "0 (no jitter)".to_string() } else { format!("{}", JITTER_DELAYS_S[i - 1]) };
            let v = r.metrics.as_ref().ok().and_then(|m| m.vehicles.first());
            let settled = match (&r.metrics, attitude) {
                (Ok(_), true) => r.attitude.map_or("-", |a| if a.settle_s.is_some() { "yes" } else { "no" }),
                (Ok(m), false) => {
                    if m.settled {
                        "yes"
                    } else {
                        "no"
                    }
                }
                _ => "-",
            };
            let (rms, ratio, settling) = match (v, attitude) {
                (Some(v), false) => (
                    fmt3(v.rms_position_m, 4),
                    base_rms.map_or("-".to_string(), |b| {
                        let worst = (0..3)
                            .filter(|&k| b[k] > 1e-9)
                            .map(|k| v.rms_position_m[k] / b[k])
                            .fold(0.0, f64::max);
                        fmt_num(worst, 2)
                    }),
                    format!(
                        "{}, {}, {}",
                        fmt_settle(v.settling_time_s[0]),
                        fmt_settle(v.settling_time_s[1]),
                        fmt_settle(v.settling_time_s[2])
                    ),
                ),
                (_, true) => {
                    ("-".into(), "-".into(), r.attitude.map_or("-".into(), |a| fmt_settle(a.settle_s)))
                }
                _ => ("-".into(), "-".into(), "-".into()),
            };
            let _ = writeln!(
                s,
                "| {label} | {file} | {delay} | {} | {settled} | {rms} | {ratio} | {settling} |",
                error_text(r)
            );
        }
    }
    s.push('\n');
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psi_is_zero_level_and_one_at_a_quarter_turn() {
        // Psi = (1 - cos angle): 0 at R = I, 1 at 90 degrees (ZYX pitch pi/2).
        assert!(psi_of_euler(&Vector3::zeros()).abs() < 1e-15);
        let quarter = psi_of_euler(&Vector3::new(0.0, std::f64::consts::FRAC_PI_2, 0.0));
        assert!((quarter - 1.0).abs() < 1e-12, "{quarter}");
    }

    #[test]
    fn every_variant_override_parses_and_every_file_is_shipped() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        for e in experiments() {
            for v in std::iter::once(&e.feature).chain(std::iter::once(&e.baseline)).chain(&e.extra) {
                let ovs: Vec<Override> = v.overrides.iter().map(|o| o.parse().unwrap()).collect();
                Scenario::load(&dir.join(&v.file), &ovs).unwrap_or_else(|err| panic!("{}: {err}", v.label));
            }
        }
        for (_, p) in LINK_PREDICTORS {
            p.parse::<Override>().unwrap();
        }
    }
}
