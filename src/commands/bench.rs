//! `teleop bench`: timing measurements of the live system on this machine
//! (issue 7), reported against the deadline they must meet.

use crate::live::run::{run_live, LiveOptions};
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::Path;
use std::process::ExitCode;
use teleop_scenarios::Scenario;

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchKind,
}

#[derive(Debug, Subcommand)]
pub enum BenchKind {
    /// The most vehicles one ground process keeps at its control rate:
    /// live in-process runs with 1, 2, 4, ... vehicles hovering in a line,
    /// each timed for the ground loop's p99 processing time against the
    /// control period, and for the control rate achieved.
    Fleet(FleetArgs),
}

#[derive(Debug, Args)]
pub struct FleetArgs {
    /// Control rate per vehicle, Hz (the deadline is its period).
    #[arg(long, default_value_t = 500.0)]
    pub rate_hz: f64,
    /// Largest fleet tried (powers of two up to it).
    #[arg(long, default_value_t = 64)]
    pub max: u32,
    /// Seconds per run.
    #[arg(long, default_value_t = 3.0)]
    pub duration: f64,
}

pub fn bench(args: BenchArgs) -> Result<ExitCode> {
    match args.which {
        BenchKind::Fleet(a) => fleet(a),
    }
}

fn fleet_scenario(n: u32, rate_hz: f64, duration_s: f64) -> Result<Scenario> {
    let mut text = format!(
        "name = \"bench-fleet-{n}\"\nduration_s = {duration_s}\nground_knows_initial_state = true\n\
         [vehicle.initial]\nposition_m = [0.0, 0.0, 1.0]\n\
         [netsim.forward]\ndelay_s = 0.05\n[netsim.backward]\ndelay_s = 0.05\n\
         [ground]\ncontrol_rate_hz = {rate_hz}\nwait_for_clock_estimate = false\n\
         [ground.reference]\nkind = \"hover\"\nposition_m = [0.0, 0.0, 1.0]\n"
    );
    for id in 1..=n {
        text.push_str(&format!("[[fleet]]\nid = {id}\noffset_m = [{}.0, 0.0, 0.0]\n", id * 2));
    }
    Ok(Scenario::from_toml_str(&text, Path::new("<bench fleet>"), &[])?)
}

fn percentile(sorted: &[u32], p: f64) -> u32 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn fleet(args: FleetArgs) -> Result<ExitCode> {
    let runtime =
        tokio::runtime::Builder::new_multi_thread().enable_all().build().context("tokio runtime")?;
    let period_us = 1e6 / args.rate_hz;
    println!(
        "ground loop at {} Hz per vehicle: deadline {:.0} us per control period; runs of {} s on {} cores",
        args.rate_hz,
        period_us,
        args.duration,
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    println!(
        "{:>9} {:>10} {:>10} {:>12} {:>12} {:>9}",
        "vehicles", "p50 (us)", "p99 (us)", "p99/deadline", "rate (Hz)", "met"
    );
    let mut best = 0;
    let mut n = 1;
    while n <= args.max {
        let scenario = fleet_scenario(n, args.rate_hz, args.duration)?;
        let run = runtime.block_on(run_live(&scenario, LiveOptions::default(), &mut |_| {}))?;
        let mut loop_us = run.ground_loop_us;
        loop_us.sort_unstable();
        let (p50, p99) = (percentile(&loop_us, 0.5), percentile(&loop_us, 0.99));
        let sent: u64 = run.output.metrics.vehicles.iter().map(|v| v.packets.cmd_sent).sum();
        let rate = sent as f64 / n as f64 / run.output.metrics.duration_s.max(1e-9);
        // Met: the p99 iteration fits in the period and every vehicle got at
        // least 90 % of its commands (the loop runs on a 1 ms timer).
        let met = (p99 as f64) < period_us && rate >= 0.9 * args.rate_hz;
        println!(
            "{n:>9} {p50:>10} {p99:>10} {:>12.2} {rate:>12.1} {:>9}",
            p99 as f64 / period_us,
            if met { "yes" } else { "no" }
        );
        if !met {
            break;
        }
        best = n;
        n *= 2;
    }
    println!("most vehicles kept at {} Hz with the deadline met at p99: {best}", args.rate_hz);
    Ok(ExitCode::SUCCESS)
}
