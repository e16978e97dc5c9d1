//! One module per subcommand; each returns the process exit code or an error
//! that `main` reports once.

pub mod bench;
mod certify;
pub mod certs;
mod keygen;
pub mod netsim;
pub mod node;
pub mod pilot;
pub mod px4_emu;
pub mod report;
mod run;
mod sweep;
pub mod tools;

use crate::cli::Command;
use anyhow::{Context, Result};
use std::path::Path;
use std::process::ExitCode;
use teleop_scenarios::Override;

pub fn dispatch(command: Command) -> Result<ExitCode> {
    match command {
        Command::Run(args) => run::run(args),
        Command::Sweep(args) => sweep::sweep(args),
        Command::Certify(args) => certify::certify(args),
        Command::Keygen(args) => keygen::keygen(args),
        Command::Certs(args) => certs::certs(args),
        Command::Acl(args) => certs::acl(args),
        Command::List(args) => tools::list(args),
        Command::Echo(args) => tools::echo(args),
        Command::Report(args) => report::report(args),
        Command::Netsim(args) => netsim::netsim(*args),
        Command::Vehicle(args) => node::vehicle(*args),
        Command::Ground(args) => node::ground(*args),
        Command::Router(args) => node::router(args),
        Command::Pilot(args) => pilot::pilot(*args),
        Command::Bench(args) => bench::bench(args),
        Command::Px4Emu(args) => px4_emu::px4_emu(args),
    }
}

/// Parses `--set` texts.
pub fn parse_overrides(texts: &[String]) -> Result<Vec<Override>> {
    texts.iter().map(|t| t.parse::<Override>().map_err(anyhow::Error::from)).collect()
}

/// Writes `contents` to `path`, creating its directory.
pub fn write_file(path: &Path, contents: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
    }
    std::fs::write(path, contents).with_context(|| format!("cannot write {}", path.display()))
}
