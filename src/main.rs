//! `teleop`: the one command-line entry point. Kept thin: argument parsing
//! lives in `cli.rs`, each subcommand in `commands/`.

mod cli;
mod commands;
mod viz;

use clap::Parser;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    cli::init_logging(cli.verbose);
    teleop_live::relay::set_link_batching(cli.link_batching);
    match commands::dispatch(cli.command) {
        Ok(code) => code,
        Err(error) => {
            // The one place errors are reported: with their whole cause chain.
            eprintln!("error: {error:#}");
            ExitCode::FAILURE
        }
    }
}
