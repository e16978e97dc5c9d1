//! `teleop bench`: timing measurements of the live system on this machine
//! (issue 7), reported against the deadline they must meet.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use std::path::Path;
use std::process::ExitCode;
use teleop_live::run::{run_live, LiveOptions};
use teleop_scenarios::{RunOptions, Scenario, Stage, StageLaps};

#[derive(Debug, Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchKind,
}

#[derive(Debug, Subcommand)]
pub enum BenchKind {
    /// The most vehicles one ground process keeps at its control rate:
    /// runs with 1, 2, 4, ... vehicles hovering in a line, each timed for
    /// the ground loop's p99 processing time against the control period,
    /// the control rate achieved and the commands acting on time. By
    /// default the ground, the netsim relay and a fleet simulator (every
    /// vehicle node in one process) run as three processes, whose CPU use
    /// is reported; `--in-process` runs every node in this process.
    Fleet(FleetArgs),
    /// Command-state round trip over zenoh on loopback, no injected delay:
    /// the teleop protocol (encode + sign, verify + decode at both ends)
    /// against a raw zenoh echo of the same bytes, in the same run.
    Roundtrip(RoundtripArgs),
    /// Lockstep speed: each scenario's real-time factor (simulated seconds
    /// per wall second, the median of several whole runs), where its time
    /// goes by stage, and formations of N vehicles in one lockstep world.
    Lockstep(LockstepArgs),
}

#[derive(Debug, Args)]
pub struct LockstepArgs {
    /// Scenario files to time (default: the chapters' main scenarios, from
    /// the repository's scenarios/ folder).
    #[arg(long = "scenario", value_name = "PATH")]
    pub scenarios: Vec<std::path::PathBuf>,
    /// Whole runs per case; the median is reported.
    #[arg(long, default_value_t = 5)]
    pub repeat: usize,
    /// Formation sizes to time (vehicles hovering in a line, 0.05 s each
    /// way, ground at 500 Hz per vehicle, 1 kHz plants); empty for none.
    #[arg(long, value_delimiter = ',', default_value = "1,10,100")]
    pub fleet: Vec<u32>,
    /// Simulated seconds of each formation run.
    #[arg(long, default_value_t = 10.0)]
    pub fleet_duration: f64,
}

#[derive(Debug, Args)]
pub struct RoundtripArgs {
    /// Round trips per case.
    #[arg(long, default_value_t = 2000)]
    pub samples: usize,
}

#[derive(Debug, Args)]
pub struct FleetArgs {
    /// Control rate per vehicle, Hz (the deadline is its period).
    #[arg(long, default_value_t = 500.0)]
    pub rate_hz: f64,
    /// Smallest fleet tried.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..))]
    pub from: u32,
    /// Largest fleet tried (doubling from `--from` up to it).
    #[arg(long, default_value_t = 256)]
    pub max: u32,
    /// Every node in this process (one tokio runtime), as `teleop run`
    /// flies live, instead of three processes.
    #[arg(long)]
    pub in_process: bool,
    /// Seconds per run.
    #[arg(long, default_value_t = 3.0)]
    pub duration: f64,
    /// Also write the table as CSV to this file (for
    /// `docs/tools/plot-performance.py`).
    #[arg(long)]
    pub csv: Option<std::path::PathBuf>,
}

pub fn bench(args: BenchArgs) -> Result<ExitCode> {
    match args.which {
        BenchKind::Fleet(a) => fleet(a),
        BenchKind::Roundtrip(a) => roundtrip(a),
        BenchKind::Lockstep(a) => lockstep(a),
    }
}

/// The bench's scenario: `n` vehicles hovering 2 m apart in a line, 0.05 s
/// each way, the ground at `rate_hz` per vehicle; as TOML (the processes
/// of the multi-process bench load it from a file) and loaded.
fn fleet_scenario_toml(n: u32, rate_hz: f64, duration_s: f64) -> String {
    let mut text = format!(
        "name = \"bench-fleet-{n}\"\nduration_s = {duration_s}\nground_knows_initial_state = true\n\
         [vehicle]\narmed_at_start = true\n[vehicle.initial]\nposition_m = [0.0, 0.0, 1.0]\n\
         [netsim.forward]\ndelay_s = 0.05\n[netsim.backward]\ndelay_s = 0.05\n\
         [ground]\ncontrol_rate_hz = {rate_hz}\nwait_for_clock_estimate = false\n\
         [ground.reference]\nkind = \"hover\"\nposition_m = [0.0, 0.0, 1.0]\n"
    );
    for id in 1..=n {
        text.push_str(&format!("[[fleet]]\nid = {id}\noffset_m = [{}.0, 0.0, 0.0]\n", id * 2));
    }
    text
}

fn fleet_scenario(n: u32, rate_hz: f64, duration_s: f64) -> Result<Scenario> {
    let text = fleet_scenario_toml(n, rate_hz, duration_s);
    Ok(Scenario::from_toml_str(&text, Path::new("<bench fleet>"), &[])?)
}

/// The main scenario of each chapter with a position problem.
const LOCKSTEP_SCENARIOS: [&str; 4] =
    ["ch5-regulation.toml", "ch3-ndob-I.toml", "ch4-cg-I.toml", "formation-4.toml"];

/// Wall time of each lockstep stage, from the laps the runtime reports.
struct StageClock {
    last: std::time::Instant,
    totals: [std::time::Duration; Stage::ALL.len()],
}

impl StageLaps for StageClock {
    fn lap(&mut self, stage: Stage) {
        let now = std::time::Instant::now();
        self.totals[stage as usize] += now - self.last;
        self.last = now;
    }
}

fn lockstep(args: LockstepArgs) -> Result<ExitCode> {
    if args.repeat == 0 {
        anyhow::bail!("--repeat must be at least 1");
    }
    let files: Vec<std::path::PathBuf> = if args.scenarios.is_empty() {
        LOCKSTEP_SCENARIOS.iter().map(|f| Path::new("scenarios").join(f)).collect()
    } else {
        args.scenarios.clone()
    };
    let mut cases = Vec::new();
    for file in &files {
        let scenario = Scenario::load(file, &[]).with_context(|| {
            format!("loading {} (run from the repository, or give --scenario)", file.display())
        })?;
        cases.push((scenario.name.clone(), scenario, 1));
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for &n in &args.fleet {
        if n == 0 {
            anyhow::bail!("--fleet sizes must be at least 1");
        }
        let mut scenario = fleet_scenario(n, 500.0, args.fleet_duration)?;
        scenario.vehicle.step_hz = 1000.0;
        // On one thread, and (as its baseline, in the same run) on every
        // core where the fleet is large enough to be split.
        cases.push((format!("formation of {n}"), scenario.clone(), 1));
        let shards = teleop_scenarios::lockstep::shard_count(n as usize, cores);
        if shards > 1 {
            cases.push((format!("  on {shards} threads"), scenario, cores));
        }
    }
    println!(
        "lockstep runs, median of {} whole runs each (release builds: `cargo run --release -- bench lockstep`)",
        args.repeat
    );
    println!(
        "{:<20} {:>9} {:>9} {:>11} {:>10}  where the time goes (one more run, timed by stage)",
        "case", "sim (s)", "wall (s)", "x real time", "us/veh-ms"
    );
    let mut one_thread_factor = f64::NAN;
    for (name, scenario, threads) in &cases {
        let options = RunOptions { trace: false, plant: teleop_pixhawk::lockstep_plant, threads: *threads };
        let mut walls = Vec::with_capacity(args.repeat);
        let mut simulated_s = 0.0;
        for _ in 0..args.repeat {
            let t0 = std::time::Instant::now();
            let out = teleop_scenarios::run_lockstep(scenario, options, &mut |_| {})?;
            walls.push(t0.elapsed().as_secs_f64());
            simulated_s = out.metrics.duration_s;
        }
        walls.sort_by(f64::total_cmp);
        let wall = walls[walls.len() / 2];
        let vehicle_ms = simulated_s * 1e3 * scenario.members().len() as f64;
        let factor = simulated_s / wall.max(1e-12);
        if *threads == 1 {
            let mut clock = StageClock {
                last: std::time::Instant::now(),
                totals: [Default::default(); Stage::ALL.len()],
            };
            teleop_scenarios::run_lockstep_timed(scenario, options, &mut clock)?;
            let total: f64 = clock.totals.iter().map(|d| d.as_secs_f64()).sum::<f64>().max(1e-12);
            let breakdown: Vec<String> = Stage::ALL
                .iter()
                .map(|s| {
                    format!("{} {:.0} %", s.name(), 100.0 * clock.totals[*s as usize].as_secs_f64() / total)
                })
                .collect();
            one_thread_factor = factor;
            println!(
                "{name:<20} {simulated_s:>9.1} {wall:>9.3} {factor:>11.1} {:>10.2}  {}",
                wall * 1e6 / vehicle_ms.max(1e-12),
                breakdown.join(", ")
            );
        } else {
            // The stages are timed on one thread: the line above has them.
            println!(
                "{name:<20} {simulated_s:>9.1} {wall:>9.3} {factor:>11.1} {:>10.2}  {:.2} times the one-thread run's factor",
                wall * 1e6 / vehicle_ms.max(1e-12),
                factor / one_thread_factor
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn percentile(sorted: &[u32], p: f64) -> u32 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn fleet(args: FleetArgs) -> Result<ExitCode> {
    if !(args.rate_hz.is_finite() && args.rate_hz > 0.0) {
        anyhow::bail!("--rate-hz must be positive, got {}", args.rate_hz);
    }
    if !(args.duration.is_finite() && args.duration > 0.0) {
        anyhow::bail!("--duration must be positive, got {}", args.duration);
    }
    // Opened first: a path that cannot be written fails before the runs.
    let mut csv_file = match &args.csv {
        Some(path) => {
            Some(std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?)
        }
        None => None,
    };
    let runtime = teleop_live::runtime()?;
    let period_us = 1e6 / args.rate_hz;
    println!(
        "ground loop at {} Hz per vehicle: deadline {:.0} us per control period; runs of {} s on {} cores; {}; \
         link traffic {}",
        args.rate_hz,
        period_us,
        args.duration,
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        if args.in_process {
            "every node in this process"
        } else {
            "ground, relay and fleet simulator as three processes"
        },
        if teleop_live::relay::link_batching() {
            "batched (--link-batching)"
        } else {
            "express (each sample sent at once; --link-batching batches it)"
        }
    );
    let mut best = 0;
    let mut n = args.from;
    let mut csv = String::new();
    if args.in_process {
        println!(
            "{:>9} {:>10} {:>10} {:>12} {:>12} {:>9}",
            "vehicles", "p50 (us)", "p99 (us)", "p99/deadline", "rate (Hz)", "met"
        );
        csv += "vehicles,p50_us,p99_us,p99_over_deadline,rate_hz,met\n";
    } else {
        println!(
            "{:>9} {:>10} {:>10} {:>12} {:>10} {:>9} {:>24} {:>5}",
            "vehicles",
            "p50 (us)",
            "p99 (us)",
            "p99/deadline",
            "rate (Hz)",
            "on time",
            "CPU ms/s per vehicle: ground relay fleet",
            "met"
        );
        csv += "vehicles,p50_us,p99_us,p99_over_deadline,rate_hz,on_time,received,\
                ground_cpu_ms_per_s_per_vehicle,relay_cpu_ms_per_s_per_vehicle,fleet_cpu_ms_per_s_per_vehicle,met\n";
    }
    // Each row is written as soon as it is measured: a size that fails
    // (say, out of file descriptors) loses nothing measured before it.
    let mut write_csv = |csv: &mut String| -> Result<()> {
        if let (Some(file), Some(path)) = (csv_file.as_mut(), &args.csv) {
            use std::io::Write;
            file.write_all(csv.as_bytes())
                .and_then(|()| file.flush())
                .with_context(|| format!("writing {}", path.display()))?;
        }
        csv.clear();
        Ok(())
    };
    write_csv(&mut csv)?;
    while n <= args.max {
        let met = if args.in_process {
            let scenario = fleet_scenario(n, args.rate_hz, args.duration)?;
            let run = match runtime.block_on(run_live(&scenario, LiveOptions::default(), &mut |_| {}, None)) {
                Ok(run) => run,
                Err(error) => return fleet_size_failed(n, best, args.rate_hz, &anyhow::Error::from(error)),
            };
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
            csv += &format!("{n},{p50},{p99},{:.4},{rate:.2},{met}\n", p99 as f64 / period_us);
            met
        } else {
            let text = fleet_scenario_toml(n, args.rate_hz, args.duration);
            let scenario = Scenario::from_toml_str(&text, Path::new("<bench fleet>"), &[])?;
            let run = match runtime.block_on(teleop_live::fleet_bench::run_fleet_processes(
                &scenario,
                &text,
                args.duration,
                false,
            )) {
                Ok(run) => run,
                Err(error) => return fleet_size_failed(n, best, args.rate_hz, &anyhow::Error::from(error)),
            };
            let (p50, p99) = (run.ground.p50_us, run.ground.p99_us);
            let rate = run.command_rate_hz();
            let on_time = run.on_time_fraction().unwrap_or(0.0);
            let received = run.received_fraction().unwrap_or(0.0);
            let cpu = |name: &str| {
                let cpu_s = run.cpu.iter().find(|c| c.name == name).map_or(0.0, |c| c.cpu_s);
                cpu_s * 1e3 / run.run_s.max(1e-9) / f64::from(n)
            };
            let (ground_cpu, relay_cpu, fleet_cpu) = (cpu("ground"), cpu("netsim"), cpu("fleet"));
            // Met: the p99 iteration fits in the period, 99 % of the
            // commands that reached a vehicle acted on time, and each
            // vehicle got at least 90 % of its control rate.
            let met = (p99 as f64) < period_us && on_time >= 0.99 && rate >= 0.9 * args.rate_hz;
            println!(
                "{n:>9} {p50:>10} {p99:>10} {:>12.2} {rate:>10.1} {:>8.2}% {:>8.3} {:>7.3} {:>7.3} {:>5}",
                p99 as f64 / period_us,
                on_time * 100.0,
                ground_cpu,
                relay_cpu,
                fleet_cpu,
                if met { "yes" } else { "no" }
            );
            csv += &format!(
                "{n},{p50},{p99},{:.4},{rate:.2},{on_time:.5},{received:.5},{ground_cpu:.4},{relay_cpu:.4},{fleet_cpu:.4},{met}\n",
                p99 as f64 / period_us
            );
            met
        };
        write_csv(&mut csv)?;
        if !met {
            break;
        }
        best = n;
        n = n.saturating_mul(2);
    }
    println!("most vehicles kept at {} Hz with the deadline met at p99: {best}", args.rate_hz);
    Ok(ExitCode::SUCCESS)
}

/// A fleet size whose run failed (the rows before it are written): said,
/// with the best size so far, and the bench fails.
fn fleet_size_failed(n: u32, best: u32, rate_hz: f64, error: &anyhow::Error) -> Result<ExitCode> {
    println!("{n:>9} run failed: {error:#}");
    println!("most vehicles kept at {rate_hz} Hz with the deadline met at p99: {best}");
    eprintln!("error: the run of {n} vehicles failed: {error:#}");
    Ok(ExitCode::FAILURE)
}

/// One round trip: the "ground" puts `request` on `teleop/bench/req`, the
/// "vehicle" answers on `teleop/bench/rep` with what `respond` makes of it.
async fn round_trips(
    samples: usize,
    request: impl Fn(u64) -> Vec<u8>,
    respond: impl Fn(&[u8]) -> Option<Vec<u8>> + Send + Sync + 'static,
    accept: impl Fn(&[u8]) -> bool,
) -> Result<Vec<u32>> {
    use teleop_live::session::{free_loopback_port, loopback_endpoint, open_session_with, SessionConfig};
    let endpoint = loopback_endpoint(free_loopback_port()?);
    let ground = open_session_with(&SessionConfig::listening(&endpoint)).await?;
    let vehicle = open_session_with(&SessionConfig::connecting(&endpoint)).await?;
    let zerr = |e: zenoh::Error| anyhow::anyhow!("{e}");
    let reply_pub = vehicle.declare_publisher("teleop/bench/rep").express(true).await.map_err(zerr)?;
    let _echo = vehicle
        .declare_subscriber("teleop/bench/req")
        .callback(move |sample| {
            if let Some(reply) = respond(&sample.payload().to_bytes()) {
                use zenoh::Wait;
                let _ = reply_pub.put(reply).wait();
            }
        })
        .await
        .map_err(zerr)?;
    let replies = ground.declare_subscriber("teleop/bench/rep").await.map_err(zerr)?;
    let request_pub = ground.declare_publisher("teleop/bench/req").express(true).await.map_err(zerr)?;
    tokio::time::sleep(std::time::Duration::from_millis(300)).await; // routes up
    let mut times = Vec::with_capacity(samples);
    for i in 0..samples as u64 + 100 {
        let start = std::time::Instant::now();
        request_pub.put(request(i)).await.map_err(zerr)?;
        let reply = tokio::time::timeout(std::time::Duration::from_secs(1), replies.recv_async())
            .await
            .context("no reply within 1 s")?
            .map_err(zerr)?;
        if !accept(&reply.payload().to_bytes()) {
            anyhow::bail!("reply {i} refused");
        }
        if i >= 100 {
            // The first 100 warm the routes and caches.
            times.push(start.elapsed().as_micros().min(u32::MAX as u128) as u32);
        }
    }
    Ok(times)
}

fn roundtrip(args: RoundtripArgs) -> Result<ExitCode> {
    use std::sync::Mutex;
    use teleop_live::auth::{random_key, LinkAuth, GROUND_LINK_ID, VEHICLE_LINK_ID};
    use teleop_protocol::{Command, CommandMode, Message, State, Time, VehicleMode};
    let runtime = teleop_live::runtime()?;
    let key = random_key()?;
    let command = |seq: u64| Command {
        seq,
        issue_time_ground: Time::from_millis(seq as i64),
        ground_id: 1,
        apply_at_vehicle: Time::from_millis(seq as i64 + 100),
        thrust_n: 4.6,
        torque_body_nm: [0.01, -0.02, 0.003],
        mode: CommandMode::Fly,
        earlier: Default::default(),
    };
    let state = |seq: u64| State {
        seq,
        sample_time_vehicle: Time::from_millis(seq as i64),
        position_m: [1.0, 2.0, 3.0],
        velocity_m_s: [0.1, 0.2, 0.3],
        world_from_body_wxyz: [1.0, 0.0, 0.0, 0.0],
        omega_body_rad_s: [0.0; 3],
        motor_speeds_rad_s: [600.0; 4],
        mode: VehicleMode::Remote,
        acting_cmd_seq: seq,
        acting_since_vehicle: Time::ZERO,
        arrival_cmd_seq: 0,
        arrival_vehicle: Time::ZERO,
        lease_ground_id: 1,
    };
    // Raw: the same byte counts, echoed as they are.
    let mut sizer = LinkAuth::new(Some(key.clone()), GROUND_LINK_ID);
    let request_len = sizer.encode(1, Message::Command(command(0)))?.len();
    let reply_len = sizer.encode(1, Message::State(state(0)))?.len();
    let raw_case = || {
        runtime.block_on(round_trips(
            args.samples,
            |_| vec![0u8; request_len],
            move |_| Some(vec![1u8; reply_len]),
            |_| true,
        ))
    };
    // Protocol: signed command -> verify + decode -> signed state -> verify + decode.
    let protocol_case = || {
        let ground = Mutex::new(LinkAuth::new(Some(key.clone()), GROUND_LINK_ID));
        let vehicle = Mutex::new(LinkAuth::new(Some(key.clone()), VEHICLE_LINK_ID));
        let encode = |i| {
            ground
                .lock()
                .map(|mut g| {
                    g.encode(1, Message::Command(command(i))).map(<[u8]>::to_vec).unwrap_or_default()
                })
                .unwrap_or_default()
        };
        runtime.block_on(round_trips(
            args.samples,
            encode,
            move |bytes| {
                let mut v = vehicle.lock().ok()?;
                let Message::Command(cmd) = v.decode(bytes)?.envelope.message else { return None };
                v.encode(1, Message::State(state(cmd.seq))).ok().map(<[u8]>::to_vec)
            },
            |bytes| ground.lock().is_ok_and(|mut g| g.decode(bytes).is_some()),
        ))
    };
    // A-B-A-B, reporting the second pair: the first warms the process.
    let (_, _) = (raw_case()?, protocol_case()?);
    let (raw, protocol) = (raw_case()?, protocol_case()?);
    let stats = |mut t: Vec<u32>| {
        t.sort_unstable();
        (percentile(&t, 0.5), percentile(&t, 0.99))
    };
    let ((raw50, raw99), (p50, p99)) = (stats(raw), stats(protocol));
    println!(
        "command-state round trip on loopback, {} samples each ({request_len} B out, {reply_len} B back)",
        args.samples
    );
    println!("{:<34} {:>9} {:>9}", "", "p50 (us)", "p99 (us)");
    println!("{:<34} {raw50:>9} {raw99:>9}", "raw zenoh echo (baseline)");
    println!("{:<34} {p50:>9} {p99:>9}", "teleop protocol, signed both ways");
    println!("{:<34} {:>9} {:>9}", "overhead (us)", p50 as i64 - raw50 as i64, p99 as i64 - raw99 as i64);
    println!(
        "{:<34} {:>9.2} {:>9.2}",
        "ratio",
        p50 as f64 / raw50.max(1) as f64,
        p99 as f64 / raw99.max(1) as f64
    );
    Ok(ExitCode::SUCCESS)
}
