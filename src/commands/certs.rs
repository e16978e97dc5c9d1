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
    /// The nodes to certify; each name is its certificate's common name,
    /// and the name is the node's identity in the fleet's access control
    /// (`teleop acl`): relay, ground, pilot, observer (each also as
    /// NAME-anything) and vehicle-ID. Nodes present their role's name
    /// (vehicle ID: vehicle-ID) unless given --tls-name.
    #[arg(
        long = "node",
        value_name = "NAME",
        default_values = ["relay", "ground", "pilot", "observer", "vehicle-1"]
    )]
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
    let fleet = teleop_live::acl::Fleet::in_dir(&args.dir)?;
    if !fleet.unknown.is_empty() {
        println!(
            "no rights in the fleet's access control for: {} (names are relay, ground, pilot, observer, vehicle-ID)",
            fleet.unknown.iter().cloned().collect::<Vec<_>>().join(", ")
        );
    }
    println!("give each node ca.pem with its NAME.pem and NAME.key, and start it with --tls-dir DIR");
    println!(
        "(and --tls-name NAME where NAME is not its role's: relay, ground, pilot, observer, vehicle-ID)"
    );
    Ok(ExitCode::SUCCESS)
}

/// Which node's rules `teleop acl` prints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum AclRole {
    /// The relay's ground-side session.
    RelayGroundSide,
    /// The relay's vehicle-side session.
    RelayVehicleSide,
    Ground,
    Pilot,
    Observer,
    /// A vehicle (with --id).
    Vehicle,
}

#[derive(Debug, Args)]
pub struct AclArgs {
    /// A `teleop certs` directory: its NAME.pem files are the fleet.
    #[arg(default_value = "teleop-certs")]
    pub dir: PathBuf,
    /// The node whose rules to print.
    #[arg(long, value_enum)]
    pub role: AclRole,
    /// The vehicle's id (with --role vehicle).
    #[arg(long, default_value_t = 1)]
    pub id: u32,
}

/// `teleop acl`: the zenoh `access_control` section a node started with
/// `--tls-dir DIR` applies (the same function builds both), as JSON.
pub fn acl(args: AclArgs) -> Result<ExitCode> {
    use teleop_live::session::NodeRole;
    let role = match args.role {
        AclRole::RelayGroundSide => NodeRole::NetsimGroundSide,
        AclRole::RelayVehicleSide => NodeRole::NetsimVehicleSide,
        AclRole::Ground => NodeRole::Ground,
        AclRole::Pilot => NodeRole::Pilot,
        AclRole::Observer => NodeRole::Observer,
        AclRole::Vehicle => NodeRole::Vehicle(args.id),
    };
    let fleet = teleop_live::acl::Fleet::in_dir(&args.dir)?;
    let acl = teleop_live::acl::access_control(role, &role.tls_name(), &fleet)?;
    println!("{}", serde_json::to_string_pretty(&serde_json::json!({ "access_control": acl }))?);
    Ok(ExitCode::SUCCESS)
}
