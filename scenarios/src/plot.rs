//! PNG line plots for `teleop report` and `teleop sweep` (plotters, bitmap
//! backend). Text uses DejaVu Sans, embedded in the binary
//! (`scenarios/fonts/`, Bitstream Vera licence beside it), so no system font
//! package is needed.
//!
//! The same data give the same PNG bytes (no time stamps, fixed size).

use crate::metrics::RunMetrics;
use crate::sweep::{Axis, SweepPoint};
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The plots' font: DejaVu Sans 2.37 (the file Debian's fonts-dejavu-core
/// ships, so plots drawn before it was embedded keep their bytes).
const FONT_TTF: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");

/// The font family name the plots use (registered at run time).
const FAMILY: &str = "sans-serif";

/// Plot size, pixels.
const SIZE_PX: (u32, u32) = (1000, 600);

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("the embedded plot font was refused: {0}")]
    Font(String),
    #[error("plot {path}: {message}")]
    Draw { path: PathBuf, message: String },
    #[error("plot {title}: no finite data to draw")]
    Empty { title: String },
}

/// One point; `flagged` points (e.g. unstable runs) get a cross marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlotPoint {
    pub x: f64,
    pub y: f64,
    pub flagged: bool,
}

/// One line of a plot.
#[derive(Debug, Clone, PartialEq)]
pub struct PlotSeries {
    pub label: String,
    pub points: Vec<PlotPoint>,
    /// Draw a marker at each point (sweeps) or only the line (time series).
    pub markers: bool,
}

/// A whole line plot.
#[derive(Debug, Clone, PartialEq)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// Logarithmic y axis: values are drawn as log10, clamped into
    /// `[y_floor, y_ceiling]`.
    pub log_y: bool,
    /// Lowest value drawn (log axes only; smaller and non-positive values
    /// are clamped to it).
    pub y_floor: f64,
    /// Highest value drawn; larger ones (a run that blew up) are clamped to it.
    pub y_ceiling: f64,
    /// Legend entry for flagged points, if any are.
    pub flag_label: Option<String>,
    /// Legend in the lower right corner instead of the upper left.
    pub legend_lower_right: bool,
    pub series: Vec<PlotSeries>,
}

impl LinePlot {
    pub fn new(title: &str, x_label: &str, y_label: &str) -> LinePlot {
        LinePlot {
            title: title.to_string(),
            x_label: x_label.to_string(),
            y_label: y_label.to_string(),
            log_y: false,
            y_floor: 1e-6,
            y_ceiling: f64::INFINITY,
            flag_label: None,
            legend_lower_right: false,
            series: Vec::new(),
        }
    }
}

static FONT: OnceLock<Result<(), String>> = OnceLock::new();

/// Registers the embedded font (once per process).
pub fn ensure_font() -> Result<(), PlotError> {
    let outcome = FONT.get_or_init(|| {
        plotters::style::register_font(FAMILY, FontStyle::Normal, FONT_TTF)
            .map_err(|_| "not a font plotters reads".to_string())
    });
    outcome.clone().map_err(PlotError::Font)
}

/// Colours of successive series: the colour-blind-safe Okabe-Ito order,
/// then darker tones, so sweeps of up to 12 lines repeat no colour.
const COLOURS: [RGBColor; 12] = [
    RGBColor(0, 114, 178),
    RGBColor(213, 94, 0),
    RGBColor(0, 158, 115),
    RGBColor(204, 121, 167),
    RGBColor(86, 180, 233),
    RGBColor(230, 159, 0),
    RGBColor(0, 0, 0),
    RGBColor(128, 0, 0),
    RGBColor(0, 0, 128),
    RGBColor(128, 128, 0),
    RGBColor(0, 128, 128),
    RGBColor(128, 0, 128),
];

/// Writes `plot` as a PNG at `path`, creating its directory.
pub fn write_png(path: &Path, plot: &LinePlot) -> Result<(), PlotError> {
    ensure_font()?;
    let draw_err = |e: String| PlotError::Draw { path: path.to_path_buf(), message: e };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| draw_err(format!("cannot create {}: {e}", dir.display())))?;
    }
    let to_y = |y: f64| -> f64 {
        let y = if y.is_nan() { plot.y_ceiling } else { y.min(plot.y_ceiling) };
        if plot.log_y {
            y.max(plot.y_floor).log10()
        } else {
            y
        }
    };
    let drawn: Vec<Vec<(f64, f64, bool)>> = plot
        .series
        .iter()
        .map(|s| {
            s.points
                .iter()
                .filter(|p| p.x.is_finite())
                .map(|p| (p.x, to_y(p.y), p.flagged))
                .filter(|(_, y, _)| y.is_finite())
                .collect()
        })
        .collect();
    let all = || drawn.iter().flatten();
    if all().next().is_none() {
        return Err(PlotError::Empty { title: plot.title.clone() });
    }
    let (mut x0, mut x1) =
        all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let (mut y0, mut y1) =
        all().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p.1), b.max(p.1)));
    if x1 <= x0 {
        x0 -= 0.5;
        x1 += 0.5;
    }
    if plot.log_y {
        // Whole decades, so the tick labels are round.
        y0 = y0.floor();
        y1 = y1.ceil().max(y0 + 1.0);
    } else {
        let pad = 0.05 * (y1 - y0).max(1e-12);
        y0 -= pad;
        y1 += pad;
    }

    let root = BitMapBackend::new(path, SIZE_PX).into_drawing_area();
    root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(&plot.title, (FAMILY, 24))
        .margin(16)
        .x_label_area_size(50)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| draw_err(e.to_string()))?;
    let log_y = plot.log_y;
    let y_fmt = move |v: &f64| {
        if log_y {
            let p = 10f64.powf(*v);
            if (v - v.round()).abs() < 1e-9 {
                format!("1e{}", v.round() as i64)
            } else {
                format!("{p:.1e}")
            }
        } else {
            format!("{v:.3}")
        }
    };
    let y_labels = if log_y { ((y1 - y0).round() as usize + 1).max(2) } else { 8 };
    chart
        .configure_mesh()
        .x_desc(plot.x_label.as_str())
        .y_desc(plot.y_label.as_str())
        .y_labels(y_labels)
        .y_label_formatter(&y_fmt)
        .label_style((FAMILY, 16))
        .axis_desc_style((FAMILY, 18))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(|e| draw_err(e.to_string()))?;

    for (i, (series, points)) in plot.series.iter().zip(&drawn).enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        chart
            .draw_series(LineSeries::new(points.iter().map(|p| (p.0, p.1)), colour.stroke_width(2)))
            .map_err(|e| draw_err(e.to_string()))?
            .label(series.label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2)));
        if series.markers {
            chart
                .draw_series(
                    points.iter().filter(|p| !p.2).map(|p| Circle::new((p.0, p.1), 3, colour.filled())),
                )
                .map_err(|e| draw_err(e.to_string()))?;
        }
        chart
            .draw_series(
                points.iter().filter(|p| p.2).map(|p| Cross::new((p.0, p.1), 5, colour.stroke_width(2))),
            )
            .map_err(|e| draw_err(e.to_string()))?;
    }
    if let Some(label) = plot.flag_label.as_ref().filter(|_| drawn.iter().flatten().any(|p| p.2)) {
        // An empty series that only adds the legend entry for the crosses.
        chart
            .draw_series(std::iter::empty::<Cross<(f64, f64), i32>>())
            .map_err(|e| draw_err(e.to_string()))?
            .label(label.as_str())
            .legend(|(x, y)| Cross::new((x + 10, y), 5, BLACK.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .label_font((FAMILY, 16))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(if plot.legend_lower_right {
            SeriesLabelPosition::LowerRight
        } else {
            SeriesLabelPosition::UpperLeft
        })
        .draw()
        .map_err(|e| draw_err(e.to_string()))?;
    root.present().map_err(|e| draw_err(e.to_string()))?;
    Ok(())
}

/// Highest value the sweep plot draws, m: a run that blew up numerically
/// reports an astronomically large error; it is drawn here, marked unstable.
pub const SWEEP_ERROR_CEILING_M: f64 = 1e3;

/// The sweep's plot: vehicle 1's maximum position error (log scale) against
/// the first axis, one line per combination of the other axes; unstable or
/// refused points are crosses (refused ones at the ceiling). A non-numeric
/// first axis is drawn by value index.
pub fn sweep_plot(scenario: &str, axes: &[Axis], points: &[SweepPoint]) -> LinePlot {
    let Some(first) = axes.first() else {
        return LinePlot::new(scenario, "", "");
    };
    let numeric = first.values.iter().all(|v| v.trim().parse::<f64>().is_ok());
    let x_of = |v: &str| -> f64 {
        if numeric {
            v.trim().parse::<f64>().unwrap_or(f64::NAN)
        } else {
            first.values.iter().position(|w| w == v).map_or(f64::NAN, |i| i as f64)
        }
    };
    let mut series: Vec<PlotSeries> = Vec::new();
    for p in points {
        let Some((_, x_text)) = p.settings.first() else { continue };
        let label = if p.settings.len() > 1 {
            p.settings[1..]
                .iter()
                .map(|(path, v)| format!("{}: {}", setting_in_words(path), value_in_words(v)))
                .collect::<Vec<_>>()
                .join(", ")
        } else {
            "max position error".to_string()
        };
        let (y, flagged) = match &p.outcome {
            Ok(m) => (headline_error_m(m), !m.stable),
            Err(_) => (SWEEP_ERROR_CEILING_M, true),
        };
        let point = PlotPoint { x: x_of(x_text), y, flagged };
        match series.iter_mut().find(|s| s.label == label) {
            Some(s) => s.points.push(point),
            None => series.push(PlotSeries { label, points: vec![point], markers: true }),
        }
    }
    let x_label = if numeric {
        setting_in_words(&first.path)
    } else {
        let values: Vec<String> = first.values.iter().map(|v| value_in_words(v)).collect();
        format!("{} (0 to {}: {})", setting_in_words(&first.path), values.len() - 1, values.join(", "))
    };
    LinePlot {
        title: format!("{scenario}: sweep"),
        x_label,
        // The axis's own range: what is outside is drawn at its edge.
        y_label: format!(
            "max position error (m, log scale; drawn between {:e} and {:e})",
            SWEEP_ERROR_FLOOR_M, SWEEP_ERROR_CEILING_M
        ),
        log_y: true,
        y_floor: SWEEP_ERROR_FLOOR_M,
        y_ceiling: SWEEP_ERROR_CEILING_M,
        flag_label: Some("unstable or refused".into()),
        // Unstable points sit at the top: keep the legend off them.
        legend_lower_right: true,
        series,
    }
}

/// Vehicle 1's maximum position error, m (NaN without vehicles).
fn headline_error_m(m: &RunMetrics) -> f64 {
    m.vehicles.first().map_or(f64::NAN, |v| v.max_position_error_m)
}

/// Lowest value the sweep plot draws, m (smaller errors are drawn here).
pub const SWEEP_ERROR_FLOOR_M: f64 = 1e-4;

/// Unit suffixes of field names (the project's naming rule) and how an
/// axis label writes them, longest first.
const UNIT_SUFFIXES: [(&str, &str); 12] = [
    ("_rad_s", "rad/s"),
    ("_m_s2", "m/s^2"),
    ("_m_s", "m/s"),
    ("_per_s", "1/s"),
    ("_kg_m2", "kg m^2"),
    ("_ppm", "ppm"),
    ("_rad", "rad"),
    ("_hz", "Hz"),
    ("_kg", "kg"),
    ("_nm", "N m"),
    ("_s", "s"),
    ("_m", "m"),
];

/// A swept setting in words with its unit, for axis labels and legends:
/// `netsim.forward.delay_s+netsim.backward.delay_s` is "delay each way
/// (s)", `ground.predictor.kind` "predictor", `vehicle.clock.drift_ppm`
/// "clock drift (ppm)". Linked paths that differ only in forward and
/// backward read "each way"; others are joined with "and".
pub fn setting_in_words(path: &str) -> String {
    let paths: Vec<&str> = path.split('+').map(str::trim).collect();
    if let [a, b] = paths.as_slice() {
        let (fa, fb) = (a.replacen(".forward.", ".*.", 1), b.replacen(".backward.", ".*.", 1));
        let (ba, bb) = (a.replacen(".backward.", ".*.", 1), b.replacen(".forward.", ".*.", 1));
        if (fa == fb && fa.contains(".*.")) || (ba == bb && ba.contains(".*.")) {
            let field = a.rsplit('.').next().unwrap_or(a);
            let (name, unit) = name_and_unit(field);
            return with_unit(&format!("{name} each way"), unit);
        }
    }
    paths.iter().map(|p| one_setting_in_words(p)).collect::<Vec<_>>().join(" and ")
}

/// One dotted path in words (see [`setting_in_words`]).
fn one_setting_in_words(path: &str) -> String {
    let segments: Vec<&str> = path.split('.').collect();
    let Some((field, parents)) = segments.split_last() else { return path.to_string() };
    // The section (`ground`, `netsim`, `vehicle`) says nothing an axis needs.
    let context: Vec<String> = parents.iter().skip(1).map(|s| s.replace('_', " ")).collect();
    let (name, unit) = name_and_unit(field);
    let words = match (*field, context.last()) {
        // `ground.predictor.kind` is the predictor, `ground.controller.kind` the controller.
        ("kind", Some(parent)) => parent.clone(),
        _ => context.iter().map(String::as_str).chain([name.as_str()]).collect::<Vec<_>>().join(" "),
    };
    with_unit(&words, unit)
}

fn name_and_unit(field: &str) -> (String, Option<&'static str>) {
    for (suffix, unit) in UNIT_SUFFIXES {
        if let Some(name) = field.strip_suffix(suffix).filter(|n| !n.is_empty()) {
            return (name.replace('_', " "), Some(unit));
        }
    }
    (field.replace('_', " "), None)
}

fn with_unit(words: &str, unit: Option<&str>) -> String {
    match unit {
        Some(unit) => format!("{words} ({unit})"),
        None => words.to_string(),
    }
}

/// An override value as a reader writes it: a TOML string without quotes.
pub fn value_in_words(value: &str) -> String {
    value.trim().trim_matches('"').trim_matches('\'').to_string()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::metrics::VehicleMetrics;

    fn metrics(max_error_m: f64, stable: bool) -> RunMetrics {
        RunMetrics {
            scenario: "s".into(),
            runtime: "lockstep".into(),
            duration_s: 1.0,
            stable,
            settled: false,
            vehicles: vec![VehicleMetrics {
                id: 1,
                max_position_error_m: max_error_m,
                ..VehicleMetrics::default()
            }],
        }
    }

    #[test]
    fn a_two_axis_sweep_gives_one_line_per_second_axis_value() {
        let axes = vec![
            Axis { path: "a+b".into(), values: vec!["0.0".into(), "0.5".into()] },
            Axis { path: "ground.predictor.kind".into(), values: vec!["none".into(), "replay".into()] },
        ];
        let points: Vec<SweepPoint> = crate::sweep::grid(&axes)
            .into_iter()
            .enumerate()
            .map(|(i, settings)| SweepPoint {
                settings,
                outcome: if i == 3 {
                    Err("refused".into())
                } else {
                    Ok(metrics(0.1 * (i + 1) as f64, i != 2))
                },
            })
            .collect();
        let plot = sweep_plot("s", &axes, &points);
        assert_eq!(plot.series.len(), 2);
        assert_eq!(plot.series[0].label, "predictor: none");
        let none: Vec<_> = plot.series[0].points.iter().map(|p| (p.x, p.flagged)).collect();
        assert_eq!(none, vec![(0.0, false), (0.5, true)]);
        // The refused point is drawn at the ceiling, flagged.
        let refused = plot.series[1].points[1];
        assert_eq!((refused.x, refused.y, refused.flagged), (0.5, SWEEP_ERROR_CEILING_M, true));
    }

    #[test]
    fn swept_settings_read_as_words_with_their_units() {
        let cases = [
            ("netsim.forward.delay_s+netsim.backward.delay_s", "delay each way (s)"),
            ("netsim.backward.jitter_s+netsim.forward.jitter_s", "jitter each way (s)"),
            ("netsim.forward.delay_s", "forward delay (s)"),
            ("ground.predictor.kind", "predictor"),
            ("ground.controller.kind", "controller"),
            ("vehicle.clock.drift_ppm", "clock drift (ppm)"),
            ("ground.forward_delay_nominal_s", "forward delay nominal (s)"),
            ("ground.control_rate_hz", "control rate (Hz)"),
            ("ground.predictor.disturbance_rate_per_s", "predictor disturbance rate (1/s)"),
            ("seed", "seed"),
            (
                "netsim.forward.delay_s+ground.forward_delay_nominal_s",
                "forward delay (s) and forward delay nominal (s)",
            ),
        ];
        for (path, words) in cases {
            assert_eq!(setting_in_words(path), words, "{path}");
        }
        assert_eq!(value_in_words("\"replay\""), "replay");
        assert_eq!(value_in_words(" 0.25 "), "0.25");
    }

    #[test]
    fn the_sweep_plot_says_its_axes_in_words_and_its_clipping_as_drawn() {
        let axes = vec![
            Axis {
                path: "netsim.forward.delay_s+netsim.backward.delay_s".into(),
                values: vec!["0.1".into()],
            },
            Axis { path: "ground.predictor.kind".into(), values: vec!["\"ch5\"".into()] },
        ];
        let points = vec![SweepPoint {
            settings: crate::sweep::grid(&axes).remove(0),
            outcome: Ok(metrics(0.01, true)),
        }];
        let plot = sweep_plot("s", &axes, &points);
        assert_eq!(plot.x_label, "delay each way (s)");
        assert_eq!(plot.series[0].label, "predictor: ch5");
        assert!(plot.y_label.contains(&format!("{:e}", plot.y_floor)), "{}", plot.y_label);
        assert!(plot.y_label.contains(&format!("{:e}", plot.y_ceiling)), "{}", plot.y_label);
        let by_name = vec![Axis {
            path: "ground.predictor.kind".into(),
            values: vec!["\"none\"".into(), "\"replay\"".into()],
        }];
        let points = vec![SweepPoint {
            settings: crate::sweep::grid(&by_name).remove(0),
            outcome: Ok(metrics(0.01, true)),
        }];
        assert_eq!(sweep_plot("s", &by_name, &points).x_label, "predictor (0 to 1: none, replay)");
    }

    #[test]
    fn png_is_written_and_identical_for_identical_data() {
        ensure_font().expect("the embedded font registers");
        let dir = std::env::temp_dir().join(format!("teleop-plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut plot = LinePlot::new("t", "x", "y");
        plot.log_y = true;
        plot.flag_label = Some("bad".into());
        plot.series.push(PlotSeries {
            label: "one".into(),
            points: (0..20)
                .map(|i| PlotPoint { x: i as f64, y: 10f64.powi(i % 5 - 2), flagged: i == 7 })
                .collect(),
            markers: true,
        });
        let (a, b) = (dir.join("a.png"), dir.join("b.png"));
        write_png(&a, &plot).unwrap();
        write_png(&b, &plot).unwrap();
        let bytes = std::fs::read(&a).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        assert_eq!(bytes, std::fs::read(&b).unwrap());
        let empty = LinePlot::new("e", "x", "y");
        assert!(matches!(write_png(&dir.join("e.png"), &empty), Err(PlotError::Empty { .. })));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
