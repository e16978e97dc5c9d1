//! `teleop run`: one scenario, its metrics table, and optionally the metrics
//! JSON and the trace CSV.

use super::{parse_overrides, write_file};
use crate::cli::RunArgs;
use crate::live::run::{run_live, LiveOptions};
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::process::ExitCode;
use teleop_scenarios::{run_lockstep, Override, RunOptions, Scenario};

pub fn run(args: RunArgs) -> Result<ExitCode> {
    let mut overrides = parse_overrides(&args.overrides.set)?;
    if args.force {
        overrides.push("ground.require_certified_gains=false".parse::<Override>()?);
    }
    let scenario = Scenario::load(&args.scenario, &overrides)?;
    let bar = progress_bar(args.quiet, &scenario.name);
    let mut progress = |f: f64| bar.set_position((f * 1000.0) as u64);
    let trace = args.trace.is_some();
    let output = if args.lockstep {
        run_lockstep(&scenario, RunOptions { trace }, &mut progress)?
    } else {
        let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
        let options = LiveOptions { trace, insecure: args.insecure };
        runtime.block_on(run_live(&scenario, options, &mut progress))?.output
    };
    bar.finish_and_clear();
    print!("{}", output.metrics.table());
    if let Some(path) = &args.json {
        let mut json = serde_json::to_string_pretty(&output.metrics)?;
        json.push('\n');
        write_file(path, json.as_bytes())?;
    }
    if let (Some(path), Some(trace)) = (&args.trace, &output.trace) {
        write_file(path, trace.to_csv().as_bytes())?;
    }
    Ok(if output.metrics.stable { ExitCode::SUCCESS } else { ExitCode::from(2) })
}

fn progress_bar(quiet: bool, name: &str) -> ProgressBar {
    if quiet {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(1000);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {percent}% ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message(name.to_string());
    bar
}
