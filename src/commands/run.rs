//! `teleop run`: one scenario, its metrics table, and optionally the metrics
//! JSON, the trace CSV and the Rerun log (saved to out/<scenario>.rrd by
//! default).

use super::{parse_overrides, write_file};
use crate::cli::{RerunArgs, RunArgs};
use crate::viz::{default_rrd_path, RerunLog, RerunTarget};
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::process::ExitCode;
use teleop_live::run::{run_live, LiveOptions};
use teleop_live::spawn::{run_spawned, SpawnOptions};
use teleop_scenarios::{run_lockstep_observed, Override, RunObserver, RunOptions, Scenario};

/// `--threads`: 0 for one per core.
pub fn threads_or_cores(threads: usize) -> usize {
    if threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        threads
    }
}

pub fn run(args: RunArgs) -> Result<ExitCode> {
    let mut overrides = parse_overrides(&args.overrides.set)?;
    if args.force {
        overrides.push("ground.require_certified_gains=false".parse::<Override>()?);
    }
    let scenario = Scenario::load(&args.scenario, &overrides)?;
    let target =
        args.rerun.rerun.clone().unwrap_or_else(|| RerunTarget::Save(default_rrd_path(&scenario.name)));
    let mut rerun = open_rerun(&target, &args.rerun, &scenario)?;
    let bar = progress_bar(args.quiet, &scenario.name);
    let mut progress = |f: f64| bar.set_position((f * 1000.0) as u64);
    let trace = args.trace.is_some();
    let observer = rerun.as_mut().map(|log| log as &mut dyn RunObserver);
    let output = if args.lockstep {
        run_lockstep_observed(
            &scenario,
            RunOptions {
                trace,
                plant: teleop_pixhawk::lockstep_plant,
                threads: threads_or_cores(args.threads),
            },
            &mut progress,
            observer,
        )?
    } else if args.spawn {
        let runtime = teleop_live::runtime()?;
        let mut set = args.overrides.set.clone();
        if args.force {
            set.push("ground.require_certified_gains=false".into());
        }
        let options =
            SpawnOptions { scenario_path: args.scenario.clone(), set, trace, insecure: args.insecure };
        runtime.block_on(run_spawned(&scenario, &options, &mut progress, observer))?
    } else {
        let runtime = teleop_live::runtime()?;
        let options = LiveOptions {
            trace,
            insecure: args.insecure,
            loop_priority: args.scheduling.priority(),
            tls: args.tls,
        };
        runtime.block_on(run_live(&scenario, options, &mut progress, observer))?.output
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
    if let Some(log) = rerun {
        log.finish()?;
        if let (RerunTarget::Save(path), false) = (&target, args.quiet) {
            eprintln!("Rerun log saved to {} (view it with `rerun {}`)", path.display(), path.display());
        }
    }
    // 2: unstable; 3: stable but not settled in a scenario expected to settle.
    Ok(if !output.metrics.stable {
        ExitCode::from(2)
    } else if !output.metrics.settled && scenario.metrics.expect_settled {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}

/// Opens the Rerun log of a run, with each vehicle's arm length for its
/// shape and the viewer's layout for the whole fleet.
fn open_rerun(target: &RerunTarget, args: &RerunArgs, scenario: &Scenario) -> Result<Option<RerunLog>> {
    let mut log = RerunLog::open(target, &scenario.name, args.rerun_rate)?;
    if let Some(log) = log.as_mut() {
        for member in scenario.members() {
            log.set_arm_m(member.id, scenario.vehicle_config(&member).params().arm_m);
        }
        log.lay_out(scenario.members().iter().map(|member| member.id));
    }
    Ok(log)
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
