//! Sweeps: a scenario run over the product of swept fields, in parallel
//! (issue 5). Each grid point is a list of overrides applied on top of the
//! file, checked like the file itself; results come back in grid order, so
//! the output does not depend on the number of workers.

use crate::lockstep::{run_lockstep, RunOptions};
use crate::metrics::RunMetrics;
use crate::scenario::{parse_value, Override, Scenario, ScenarioError};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// One swept (or fixed) field.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    pub path: String,
    /// The values as override text, in order.
    pub values: Vec<String>,
}

/// Parses `PATH=START:STOP:STEP` (inclusive, step > 0), `PATH=A,B,C` or a
/// fixed `PATH=VALUE`.
pub fn parse_axis(text: &str) -> Result<Axis, ScenarioError> {
    let err = |message: String| ScenarioError::Override { text: text.to_string(), message };
    let (path, spec) = text.split_once('=').ok_or_else(|| err("expected PATH=VALUES".into()))?;
    let path = path.trim().to_string();
    let spec = spec.trim();
    let parts: Vec<&str> = spec.split(':').collect();
    let values: Vec<String> = if parts.len() == 3 && parts.iter().all(|p| p.trim().parse::<f64>().is_ok()) {
        let [start, stop, step] = [0, 1, 2].map(|i| parts[i].trim().parse::<f64>().unwrap_or(f64::NAN));
        if !(step > 0.0 && start.is_finite() && stop.is_finite() && stop >= start) {
            return Err(err(format!("range {spec}: need START <= STOP and STEP > 0")));
        }
        let count = ((stop - start) / step + 1e-9).floor() as usize + 1;
        if count > 100_000 {
            return Err(err(format!("range {spec} has {count} points; at most 100000")));
        }
        // Round to the step's decimals so 0.1 * 3 prints as 0.3.
        let decimals = parts[2]
            .trim()
            .split('.')
            .nth(1)
            .map_or(0, str::len)
            .max(parts[0].trim().split('.').nth(1).map_or(0, str::len));
        (0..count).map(|i| format!("{:.*}", decimals, start + step * i as f64)).collect()
    } else {
        spec.split(',').map(|v| v.trim().to_string()).filter(|v| !v.is_empty()).collect()
    };
    if values.is_empty() {
        return Err(err("no values".into()));
    }
    Ok(Axis { path, values })
}

/// One point of the grid and its outcome.
#[derive(Debug, Clone)]
pub struct SweepPoint {
    /// `(path, value)` per axis, in axis order.
    pub settings: Vec<(String, String)>,
    pub outcome: Result<RunMetrics, String>,
}

/// The product of the axes, first axis slowest.
pub fn grid(axes: &[Axis]) -> Vec<Vec<(String, String)>> {
    let mut points = vec![Vec::new()];
    for axis in axes {
        points = points
            .into_iter()
            .flat_map(|p| {
                axis.values.iter().map(move |v| {
                    let mut q = p.clone();
                    q.push((axis.path.clone(), v.clone()));
                    q
                })
            })
            .collect();
    }
    points
}

/// Runs every grid point on `jobs` threads. A point whose overrides are
/// refused, or whose run fails, is recorded with its error; the others go on.
/// `progress(done, total)` is called after each point.
pub fn run_sweep(
    file: &Path,
    axes: &[Axis],
    extra: &[Override],
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<SweepPoint> {
    let points = grid(axes);
    let total = points.len();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<SweepPoint>>> = Mutex::new(vec![None; total]);
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(total.max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= total {
                    break;
                }
                let settings = points[i].clone();
                let outcome = run_point(file, &settings, extra);
                if let Ok(mut r) = results.lock() {
                    r[i] = Some(SweepPoint { settings, outcome });
                }
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            });
        }
    });
    results.into_inner().unwrap_or_default().into_iter().flatten().collect()
}

fn run_point(file: &Path, settings: &[(String, String)], extra: &[Override]) -> Result<RunMetrics, String> {
    let mut overrides = extra.to_vec();
    for (path, value) in settings {
        overrides.push(Override {
            path: path.split('.').map(str::to_string).collect(),
            value: parse_value(value),
            text: format!("{path}={value}"),
        });
    }
    let scenario = Scenario::load(file, &overrides).map_err(|e| e.to_string())?;
    run_lockstep(&scenario, RunOptions::default(), &mut |_| {}).map(|o| o.metrics).map_err(|e| e.to_string())
}

/// The sweep CSV: the swept fields, then the headline metrics of vehicle 1
/// (or the error).
pub fn to_csv(axes: &[Axis], points: &[SweepPoint]) -> String {
    let mut out = String::new();
    for a in axes {
        out.push_str(&a.path);
        out.push(',');
    }
    out.push_str(
        "stable,rms_x_m,rms_y_m,rms_z_m,max_position_error_m,final_position_error_m,\
settling_x_s,settling_y_s,settling_z_s,prediction_error_rms_m,error\n",
    );
    for p in points {
        for (_, v) in &p.settings {
            out.push_str(v);
            out.push(',');
        }
        match &p.outcome {
            Ok(m) => {
                let Some(v) = m.vehicles.first() else { continue };
                let s = |t: Option<f64>| t.map(|t| t.to_string()).unwrap_or_default();
                out.push_str(&format!(
                    "{},{},{},{},{},{},{},{},{},{},\n",
                    m.stable,
                    v.rms_position_m[0],
                    v.rms_position_m[1],
                    v.rms_position_m[2],
                    v.max_position_error_m,
                    v.final_position_error_m,
                    s(v.settling_time_s[0]),
                    s(v.settling_time_s[1]),
                    s(v.settling_time_s[2]),
                    v.prediction_error_rms_m
                ));
            }
            Err(e) => {
                out.push_str(&format!("false,,,,,,,,,,\"{}\"\n", e.replace('"', "'").replace('\n', " ")))
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_lists_and_fixed_values_parse() {
        let a = parse_axis("netsim.forward.delay_s=0:0.3:0.1").unwrap();
        assert_eq!(a.values, vec!["0.0", "0.1", "0.2", "0.3"]);
        let b = parse_axis("ground.predictor.kind=none,ch5,replay").unwrap();
        assert_eq!(b.values, vec!["none", "ch5", "replay"]);
        assert_eq!(parse_axis("seed=3").unwrap().values, vec!["3"]);
        assert!(parse_axis("x=1:0:0.1").is_err());
        assert!(parse_axis("x=0:1:0").is_err());
        assert!(parse_axis("novalue").is_err());
        assert_eq!(grid(&[a, b]).len(), 12);
    }
}
