//! `teleop report`: runs the thesis's simulations (chapters 3, 4, 6, 7) from
//! the shipped scenario files, with and without each compared feature and
//! through a delayed link, and writes `docs/reproduction.md` with a plot per
//! scenario under `docs/img/` (issue 6). Deterministic: the same files give
//! the same report, whatever `--jobs`.

use super::write_file;
use anyhow::{bail, Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::process::ExitCode;
use teleop_scenarios::plot::write_png;
use teleop_scenarios::report::build_report;

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// Directory holding the scenario files.
    #[arg(long, value_name = "DIR", default_value = "scenarios")]
    pub scenarios: PathBuf,
    /// The markdown report to write; plots go to `img/` beside it.
    #[arg(long, value_name = "PATH", default_value = "docs/reproduction.md")]
    pub out: PathBuf,
    /// Parallel runs. Default: the number of cores.
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

pub fn report(args: ReportArgs) -> Result<ExitCode> {
    if !args.scenarios.is_dir() {
        bail!(
            "scenario directory {} not found (run from the repository root or pass --scenarios)",
            args.scenarios.display()
        );
    }
    let jobs = args.jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(0) };
    bar.set_style(
        ProgressStyle::with_template("report [{bar:40}] {pos}/{len} runs ({elapsed}, eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let report = build_report(&args.scenarios, "img", jobs, &|done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    });
    bar.finish_and_clear();
    write_file(&args.out, report.markdown.as_bytes())?;
    let img_dir = args.out.parent().map_or_else(|| PathBuf::from("img"), |d| d.join("img"));
    std::fs::create_dir_all(&img_dir).with_context(|| format!("cannot create {}", img_dir.display()))?;
    // A plot that cannot be drawn (an unwritable path) fails the plots, not the report.
    let mut plot_errors = Vec::new();
    for (name, plot) in &report.plots {
        if let Err(e) = write_png(&img_dir.join(name), plot) {
            plot_errors.push(e.to_string());
        }
    }
    println!(
        "wrote {} ({} plots in {}); {} runs failed to load or run",
        args.out.display(),
        report.plots.len() - plot_errors.len(),
        img_dir.display(),
        report.failures
    );
    if let Some(first) = plot_errors.first() {
        eprintln!("error: {} plots not written: {first}", plot_errors.len());
        return Ok(ExitCode::FAILURE);
    }
    Ok(if report.failures == 0 { ExitCode::SUCCESS } else { ExitCode::from(2) })
}
