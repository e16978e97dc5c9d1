//! `teleop certs`: a private CA and one TLS certificate and key per node,
//! for mutual TLS on every zenoh session (`--tls-dir`; see
//! `teleop_live::tls`).

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Debug, Args)]
pub struct CertsArgs {
    /// Directory to write into (created if missing): ca.pem, ca.key and
    /// NAME.pem, NAME.key per node. An existing ca.key signs the new
    /// certificates, so nodes can be added later.
    #[arg(default_value = "teleop-certs")]
    pub dir: PathBuf,
    /// The nodes to certify; each name is its certificate's common name.
    /// The nodes present their role's name unless given --tls-name.
    #[arg(long = "node", value_name = "NAME", default_values = ["relay", "ground", "pilot", "vehicle"])]
    pub nodes: Vec<String>,
    /// Further host names or IP addresses every certificate answers to (the
    /// machines the nodes listen on; localhost and 127.0.0.1 always are).
    #[arg(long = "host", value_name = "NAME")]
    pub hosts: Vec<String>,
    /// Days the certificates stay valid.
    #[arg(long, default_value_t = 365, value_name = "DAYS")]
    pub days: u32,
    /// Overwrite existing certificate and key files.
    #[arg(long)]
    pub force: bool,
}

pub fn certs(args: CertsArgs) -> Result<ExitCode> {
    let now = teleop_live::tls::unix_now_s();
    let made = teleop_live::tls::make_certs(&args.dir, &args.nodes, &args.hosts, args.days, now, args.force)?;
    if made.new_ca {
        println!("made a new CA in {} (keep ca.key off the nodes)", args.dir.display());
    } else {
        println!("signed with the existing CA in {}", args.dir.display());
    }
    for path in &made.written {
        println!("wrote {}", path.display());
    }
    println!("give each node ca.pem with its NAME.pem and NAME.key, and start it with --tls-dir DIR");
    println!("(and --tls-name NAME where NAME is not its role's: relay, ground, vehicle)");
    Ok(ExitCode::SUCCESS)
}
