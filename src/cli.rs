//! Command-line arguments (clap). Every flag's help says what it does and its
//! default; scenario fields are overridden with `--set path=value`.

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;
use teleop_live::sched::LoopPriority;

#[derive(Debug, Parser)]
#[command(
    name = "teleop",
    version,
    about = "Fly quadrotors over a delayed network: predictor-based ground station, vehicle and network emulator"
)]
pub struct Cli {
    /// More log output: -v info, -vv debug, -vvv trace (RUST_LOG overrides).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    /// Batch link traffic (commands, states, pings, pongs) with zenoh's
    /// adaptive batching instead of sending each sample at once, in this
    /// process and the ones it starts: less CPU per vehicle for a fleet
    /// (three processes keep 128 vehicles at 500 Hz instead of 32 on a 2-core
    /// machine), at some latency for a single vehicle
    /// (docs/performance.md). Give it to every node of a deployment.
    #[arg(long, global = true)]
    pub link_batching: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a scenario file and print its metrics table.
    Run(RunArgs),
    /// Run a scenario over a grid of overrides in parallel; write a CSV and a plot.
    Sweep(SweepArgs),
    /// Print the chapter-5 predictor's stability certificate for a scenario.
    Certify(CertifyArgs),
    /// Write a new random 32-byte key file for packet authentication.
    Keygen(KeygenArgs),
    /// Make a private CA and a TLS certificate and key for each node (mutual TLS).
    Certs(crate::commands::certs::CertsArgs),
    /// Print the zenoh access control a node started with --tls-dir applies, for the fleet in a certs directory.
    Acl(crate::commands::certs::AclArgs),
    /// List the vehicles, grounds and relays alive on a network (from liveliness).
    List(crate::commands::tools::ListArgs),
    /// Print every packet on a key expression, decoded (verified with --key).
    Echo(crate::commands::tools::EchoArgs),
    /// Run the thesis's simulations (chapters 3, 4, 6, 7) and write docs/reproduction.md with plots.
    Report(crate::commands::report::ReportArgs),
    /// Run the netsim relay between a ground-side and a vehicle-side zenoh network.
    Netsim(Box<crate::commands::netsim::NetsimArgs>),
    /// Run one simulated vehicle node (live, over zenoh) until Ctrl-C.
    Vehicle(Box<crate::commands::node::VehicleArgs>),
    /// Run the ground station node (live, over zenoh): discovers vehicles and flies them.
    Ground(Box<crate::commands::node::GroundArgs>),
    /// Run a zenoh router, for nodes in client mode across machines.
    Router(crate::commands::node::RouterArgs),
    /// Fly one vehicle by hand: keys move its setpoint; shows mode and link delay.
    Pilot(Box<crate::commands::pilot::PilotArgs>),
    /// Timing benchmarks of the live system on this machine.
    Bench(crate::commands::bench::BenchArgs),
    /// Run the PX4 emulator (simulated plant behind MAVLink) on a UDP port in real time.
    Px4Emu(crate::commands::px4_emu::Px4EmuArgs),
}

/// Scenario overrides shared by `run`, `sweep` and `certify`.
#[derive(Debug, Args)]
pub struct Overrides {
    /// Override a scenario field, e.g. `--set ground.predictor.kind=replay`
    /// or `--set netsim.forward.delay_s=0.3`; repeatable, applied in order,
    /// checked like the file itself.
    #[arg(long = "set", value_name = "PATH=VALUE")]
    pub set: Vec<String>,
}

#[derive(Debug, Args)]
pub struct RunArgs {
    /// Scenario TOML file (see scenarios/).
    pub scenario: PathBuf,
    /// Run in virtual time (deterministic, faster than real time) instead
    /// of live (every node in this process over zenoh on loopback, wall clock).
    #[arg(long)]
    pub lockstep: bool,
    /// Lockstep runs: threads a fleet flies on (0: one per core). A fleet
    /// of 16 or more is split into shards of at least 8 vehicles, one per
    /// thread, each with a ground station of its own; the outputs are the
    /// same for any number.
    #[arg(long, default_value_t = 0, requires = "lockstep")]
    pub threads: usize,
    /// Live runs: start every node as its own process (this executable as
    /// `teleop netsim`, `teleop vehicle` per fleet member, `teleop ground`)
    /// instead of all in this process; children's logs go to a temporary
    /// directory (kept if the run fails), or to this terminal with -v.
    #[arg(long, conflicts_with = "lockstep")]
    pub spawn: bool,
    /// Live runs: send unsigned packets (authentication is on by default,
    /// with a fresh key shared by the nodes of this process).
    #[arg(long)]
    pub insecure: bool,
    /// Live runs in this process: every session over QUIC with mutual TLS
    /// and the fleet's access control, as nodes started with --tls-dir
    /// are, from a CA and certificates made for this run (in a private
    /// temporary directory, removed after it). Default: plain TCP.
    #[arg(long, conflicts_with_all = ["lockstep", "spawn"])]
    pub tls: bool,
    /// Write the metrics JSON here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Write the CSV time series here (rate: metrics.trace_rate_hz).
    #[arg(long, value_name = "PATH")]
    pub trace: Option<PathBuf>,
    /// Run even if the predictor's gains break the exact delay bound.
    #[arg(long)]
    pub force: bool,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
    #[command(flatten)]
    pub rerun: RerunArgs,
    #[command(flatten)]
    pub overrides: Overrides,
    #[command(flatten)]
    pub scheduling: LoopArgs,
}

/// How a live node's control loop is scheduled (`run`, `ground`, `vehicle`).
#[derive(Debug, Clone, Copy, Args)]
pub struct LoopArgs {
    /// Live runs: real-time (FIFO) priority of the control loop's thread,
    /// 1 to 99, so that a flood of network work cannot delay its ticks; 0
    /// for normal scheduling. Needs CAP_SYS_NICE (root has it) or an rtprio
    /// limit; refused, the loop runs at normal priority and logs a warning.
    #[arg(long, value_name = "LEVEL", default_value_t = LoopPriority::DEFAULT_LEVEL,
          value_parser = clap::value_parser!(u8).range(0..=99))]
    pub loop_priority: u8,
}

impl LoopArgs {
    pub fn priority(self) -> LoopPriority {
        LoopPriority::from_level(self.loop_priority)
    }
}

/// Rerun logging flags shared by `run` and `ground`.
#[derive(Debug, Clone, Args)]
pub struct RerunArgs {
    /// Rerun log: `spawn` (start a viewer: `rerun` on PATH, from
    /// `pip install rerun-sdk==0.36.3`), `save=PATH` (.rrd file),
    /// `connect=URL` (a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy)
    /// or `off`. Default: `teleop run` saves out/<scenario>.rrd; `teleop
    /// ground` logs nothing.
    #[arg(long, value_name = "TARGET")]
    pub rerun: Option<crate::viz::RerunTarget>,
    /// Rows logged to Rerun per second of run time (poses and plots; the
    /// trails and link statistics have their own, lower rates).
    #[arg(long, value_name = "HZ", default_value_t = crate::viz::DEFAULT_RERUN_RATE_HZ)]
    pub rerun_rate: f64,
}

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Scenario TOML file.
    pub scenario: PathBuf,
    /// A swept field: `PATH=START:STOP:STEP` (inclusive range) or
    /// `PATH=A,B,C` (list); a plain `PATH=VALUE` is a fixed override.
    /// The grid is the product of all swept fields.
    #[arg(long = "set", value_name = "PATH=VALUES")]
    pub set: Vec<String>,
    /// Output CSV (one row per grid point). Default: out/<scenario>-sweep.csv.
    #[arg(long, value_name = "PATH")]
    pub csv: Option<PathBuf>,
    /// Output plot. Default: the CSV path with a .png extension.
    #[arg(long, value_name = "PATH")]
    pub plot: Option<PathBuf>,
    /// Parallel runs. Default: the number of cores.
    #[arg(long, short)]
    pub jobs: Option<usize>,
    /// Run grid points whose predictor gains break the exact delay bound
    /// (to show where they diverge) instead of recording them as refused.
    #[arg(long)]
    pub force: bool,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

#[derive(Debug, Args)]
pub struct CertifyArgs {
    /// Scenario TOML file.
    pub scenario: PathBuf,
    #[command(flatten)]
    pub overrides: Overrides,
}

#[derive(Debug, Args)]
pub struct KeygenArgs {
    /// Where to write the key (refuses to overwrite unless --force).
    #[arg(default_value = "teleop.key")]
    pub path: PathBuf,
    /// Overwrite an existing file.
    #[arg(long)]
    pub force: bool,
    /// Write vehicle N's own key, derived from the fleet key (HKDF-SHA256),
    /// instead of a new fleet key: it signs and reads for vehicle N only.
    #[arg(long, value_name = "N")]
    pub vehicle: Option<u32>,
    /// The fleet key to derive from, with `--vehicle`.
    #[arg(long, value_name = "PATH", default_value = "teleop.key")]
    pub fleet_key: PathBuf,
}

/// `tracing` to stderr: `RUST_LOG` if set, else warn/info/debug/trace by -v.
pub fn init_logging(verbose: u8) {
    use tracing_subscriber::EnvFilter;
    let default = match verbose {
        0 => "warn",
        1 => "info",
        2 => "debug",
        _ => "trace",
    };
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new(default));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).init();
}
