//! `teleop sweep`: a scenario over a grid of overrides, in parallel, with a
//! progress bar; writes a CSV and a plot.

use super::write_file;
use crate::cli::SweepArgs;
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use teleop_scenarios::plot::{sweep_plot, write_png};
use teleop_scenarios::sweep::{parse_axis, run_sweep, to_csv};
use teleop_scenarios::{Override, Scenario};

pub fn sweep(args: SweepArgs) -> Result<ExitCode> {
    let axes = args.set.iter().map(|t| parse_axis(t)).collect::<Result<Vec<_>, _>>()?;
    let mut extra = Vec::new();
    if args.force {
        extra.push("ground.require_certified_gains=false".parse::<Override>()?);
    }
    // Check the file once up front, so a typo fails before any run starts.
    let scenario = Scenario::load(&args.scenario, &extra)?;
    let csv_path =
        args.csv.clone().unwrap_or_else(|| PathBuf::from(format!("out/{}-sweep.csv", scenario.name)));
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let total: usize = axes.iter().map(|a| a.values.len()).product();
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(total as u64) };
    bar.set_style(
        ProgressStyle::with_template("sweep [{bar:40}] {pos}/{len} runs ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let points =
        run_sweep(&args.scenario, &axes, &extra, jobs, teleop_pixhawk::lockstep_plant, &|done, _| {
            bar.set_position(done as u64)
        });
    bar.finish_and_clear();
    write_file(&csv_path, to_csv(&axes, &points).as_bytes())?;
    // The plot beside the CSV; a plot that cannot be drawn (an unwritable path) is
    // reported but does not lose the runs.
    let plot_path = args.plot.clone().unwrap_or_else(|| csv_path.with_extension("png"));
    let plot_result = write_png(&plot_path, &sweep_plot(&scenario.name, &axes, &points));
    let failed = points.iter().filter(|p| p.outcome.is_err()).count();
    let unstable = points.iter().filter(|p| p.outcome.as_ref().is_ok_and(|m| !m.stable)).count();
    println!(
        "{} runs: {} stable, {unstable} unstable, {failed} refused or failed; wrote {}",
        points.len(),
        points.len() - unstable - failed,
        csv_path.display()
    );
    match plot_result {
        Ok(()) => println!("wrote {}", plot_path.display()),
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::FAILURE);
        }
    }
    Ok(ExitCode::SUCCESS)
}
