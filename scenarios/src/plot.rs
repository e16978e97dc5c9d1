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
                .map(|(path, v)| format!("{}={v}", short_path(path)))
                .collect::<Vec<_>>()
                .join(" ")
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
        first.path.clone()
    } else {
        format!("{} (index: {})", first.path, first.values.join(" | "))
    };
    LinePlot {
        title: format!("{scenario}: sweep"),
        x_label,
        y_label: format!("max position error, m (log; clipped at {SWEEP_ERROR_CEILING_M:e})"),
        log_y: true,
        y_floor: 1e-4,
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

/// The last segment of each `+`-linked dotted path, for legends.
fn short_path(path: &str) -> String {
    path.split('+').map(|p| p.rsplit('.').next().unwrap_or(p).trim()).collect::<Vec<_>>().join("+")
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
        assert_eq!(plot.series[0].label, "kind=none");
        let none: Vec<_> = plot.series[0].points.iter().map(|p| (p.x, p.flagged)).collect();
        assert_eq!(none, vec![(0.0, false), (0.5, true)]);
        // The refused point is drawn at the ceiling, flagged.
        let refused = plot.series[1].points[1];
        assert_eq!((refused.x, refused.y, refused.flagged), (0.5, SWEEP_ERROR_CEILING_M, true));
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
