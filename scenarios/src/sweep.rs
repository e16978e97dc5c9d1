//! Sweeps: a scenario run over the product of swept fields, in parallel
//! (issue 5). Each grid point is a list of overrides applied on top of the
//! file, checked like the file itself; results come back in grid order, so
//! the output does not depend on the number of workers.
//!
//! An axis may set one value on several fields at once (`a+b=0:1:0.1`, e.g.
//! the delay of both links), and its values may be TOML inline tables or
//! arrays (`ground.predictor={kind="none"},{kind="ch5",gains="auto"}`): list
//! items are split on the commas outside braces, brackets and quotes, so a
//! setting that only one predictor kind accepts travels with that kind.

use crate::lockstep::{run_lockstep, RunOptions};
use crate::metrics::RunMetrics;
use crate::scenario::{parse_value, Override, Scenario, ScenarioError};
use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use teleop_vehicle::PlantFactory;

/// One swept (or fixed) field, or several linked fields set to the same value.
#[derive(Debug, Clone, PartialEq)]
pub struct Axis {
    /// As typed: one dotted path, or several joined by `+`.
    pub path: String,
    /// The values as override text, in order.
    pub values: Vec<String>,
}

impl Axis {
    /// The dotted field paths this axis sets (one unless linked with `+`).
    pub fn paths(&self) -> Vec<&str> {
        self.path.split('+').map(str::trim).collect()
    }
}

/// Splits `text` on `separator` where it is outside `{}`, `[]` and quoted
/// strings, trimming each item and dropping empty ones.
pub fn split_top_level(text: &str, separator: char) -> Vec<String> {
    let mut items = Vec::new();
    let mut depth = 0i32;
    let mut quote: Option<char> = None;
    let mut current = String::new();
    for c in text.chars() {
        match quote {
            Some(q) => {
                if c == q {
                    quote = None;
                }
            }
            None => match c {
                '"' | '\'' => quote = Some(c),
                '{' | '[' => depth += 1,
                '}' | ']' => depth -= 1,
                _ if c == separator && depth == 0 => {
                    items.push(std::mem::take(&mut current));
                    continue;
                }
                _ => {}
            },
        }
        current.push(c);
    }
    items.push(current);
    items.into_iter().map(|s| s.trim().to_string()).filter(|s| !s.is_empty()).collect()
}

/// Parses `PATH=START:STOP:STEP` (inclusive, step > 0), `PATH=A,B,C` or a
/// fixed `PATH=VALUE`.
pub fn parse_axis(text: &str) -> Result<Axis, ScenarioError> {
    let err = |message: String| ScenarioError::Override { text: text.to_string(), message };
    let (path, spec) = text.split_once('=').ok_or_else(|| err("expected PATH=VALUES".into()))?;
    let path = path.trim().to_string();
    if path.split('+').any(|p| p.trim().is_empty() || p.split('.').any(|s| s.trim().is_empty())) {
        return Err(err(format!("path `{path}` has an empty segment")));
    }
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
        split_top_level(spec, ',')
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
/// `progress(done, total)` is called after each point; `plant` builds the
/// plants (see [`RunOptions::plant`]).
pub fn run_sweep(
    file: &Path,
    axes: &[Axis],
    extra: &[Override],
    jobs: usize,
    plant: PlantFactory,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> Vec<SweepPoint> {
    let points = grid(axes);
    parallel_map(&points, jobs, progress, |settings| SweepPoint {
        settings: settings.clone(),
        outcome: run_point(file, settings, extra, plant),
    })
}

/// `work` over `items` on `jobs` threads (at least one, at most one per
/// item), results in item order whatever the number of workers, so callers
/// stay deterministic. `progress(done, total)` is called after each item.
pub fn parallel_map<T: Sync, R: Send>(
    items: &[T],
    jobs: usize,
    progress: &(dyn Fn(usize, usize) + Sync),
    work: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let total = items.len();
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<R>>> = Mutex::new((0..total).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1).min(total.max(1)) {
            scope.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                if i >= total {
                    break;
                }
                let result = work(&items[i]);
                // A worker that panicked poisons the lock; keep the others' results.
                let mut r = results.lock().unwrap_or_else(|e| e.into_inner());
                r[i] = Some(result);
                drop(r);
                progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            });
        }
    });
    results.into_inner().unwrap_or_else(|e| e.into_inner()).into_iter().flatten().collect()
}

/// The overrides of one grid point: each axis's value on each of its paths.
pub fn point_overrides(settings: &[(String, String)]) -> Vec<Override> {
    let mut overrides = Vec::new();
    for (path, value) in settings {
        for p in path.split('+').map(str::trim) {
            overrides.push(Override {
                path: p.split('.').map(|s| s.trim().to_string()).collect(),
                value: parse_value(value),
                text: format!("{p}={value}"),
            });
        }
    }
    overrides
}

fn run_point(
    file: &Path,
    settings: &[(String, String)],
    extra: &[Override],
    plant: PlantFactory,
) -> Result<RunMetrics, String> {
    let mut overrides = extra.to_vec();
    overrides.extend(point_overrides(settings));
    let scenario = Scenario::load(file, &overrides).map_err(|e| e.to_string())?;
    run_lockstep(&scenario, RunOptions { plant, ..RunOptions::default() }, &mut |_| {})
        .map(|o| o.metrics)
        .map_err(|e| e.to_string())
}

/// A CSV cell: quoted (with doubled quotes) when it holds a comma or a quote.
fn csv_cell(text: &str) -> String {
    if text.contains([',', '"', '\n']) {
        format!("\"{}\"", text.replace('"', "\"\""))
    } else {
        text.to_string()
    }
}

/// The sweep CSV: the swept fields, then the headline metrics of vehicle 1
/// (or the error).
pub fn to_csv(axes: &[Axis], points: &[SweepPoint]) -> String {
    let mut out = String::new();
    for a in axes {
        out.push_str(&csv_cell(&a.path));
        out.push(',');
    }
    out.push_str(
        "stable,rms_x_m,rms_y_m,rms_z_m,max_position_error_m,final_position_error_m,\
settling_x_s,settling_y_s,settling_z_s,prediction_error_rms_m,error\n",
    );
    for p in points {
        for (_, v) in &p.settings {
            out.push_str(&csv_cell(v));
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

    #[test]
    fn linked_paths_set_one_value_on_every_path() {
        let a = parse_axis("netsim.forward.delay_s+netsim.backward.delay_s=0:0.1:0.05").unwrap();
        assert_eq!(a.paths(), vec!["netsim.forward.delay_s", "netsim.backward.delay_s"]);
        assert_eq!(a.values, vec!["0.00", "0.05", "0.10"]);
        let points = grid(&[a]);
        let ovs = point_overrides(&points[2]);
        assert_eq!(ovs.len(), 2);
        assert_eq!(ovs[0].path, vec!["netsim", "forward", "delay_s"]);
        assert_eq!(ovs[1].path, vec!["netsim", "backward", "delay_s"]);
        assert!(ovs.iter().all(|o| o.value.as_float() == Some(0.1)));
        assert!(parse_axis("a++b=1").is_err());
        assert!(parse_axis("a.+b=1").is_err());
    }

    #[test]
    fn inline_tables_are_list_items_and_load_into_a_scenario() {
        let a = parse_axis(
            r#"ground.predictor={kind="none"},{kind="ch5",gains="auto"},{kind = "replay", max_steps = 100}"#,
        )
        .unwrap();
        assert_eq!(a.values.len(), 3, "{:?}", a.values);
        assert_eq!(a.values[1], r#"{kind="ch5",gains="auto"}"#);
        let b = parse_axis("x=[1, 2],[3, 4],'a,b'").unwrap();
        assert_eq!(b.values, vec!["[1, 2]", "[3, 4]", "'a,b'"]);
        // Each value replaces the whole predictor table, so `gains` reaches
        // only the ch5 predictor (the loader refuses it on the others).
        let text = "duration_s = 1.0\n[ground.predictor]\nkind = \"replay\"\n";
        let kinds: Vec<&str> = grid(&[a])
            .iter()
            .map(|settings| {
                let s =
                    Scenario::from_toml_str(text, Path::new("t.toml"), &point_overrides(settings)).unwrap();
                s.ground.predictor.kind()
            })
            .collect();
        assert_eq!(kinds, vec!["none", "ch5", "replay"]);
        // A value with commas is one quoted CSV cell.
        assert_eq!(csv_cell(r#"{kind="ch5",gains="auto"}"#), r#""{kind=""ch5"",gains=""auto""}""#);
        assert_eq!(csv_cell("0.1"), "0.1");
    }

    #[test]
    fn parallel_map_keeps_item_order_for_any_worker_count() {
        let items: Vec<u64> = (0..50).collect();
        let one = parallel_map(&items, 1, &|_, _| {}, |x| x * x);
        let four = parallel_map(&items, 4, &|_, _| {}, |x| x * x);
        assert_eq!(one, four);
        assert_eq!(four[7], 49);
        assert!(parallel_map(&Vec::<u64>::new(), 3, &|_, _| {}, |x| *x).is_empty());
    }
}
