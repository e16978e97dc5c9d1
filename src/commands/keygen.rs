//! `teleop keygen`: a new random key file for packet authentication.

use crate::cli::KeygenArgs;
use anyhow::{Context, Result};
use rand::TryRngCore;
use std::process::ExitCode;
use teleop_protocol::{Key, KeyRing};

/// Mode 0600 from creation, never through a symbolic link, never over an
/// existing file without `--force` (see [`teleop_live::key_file::write_key_file`]).
pub fn keygen(args: KeygenArgs) -> Result<ExitCode> {
    if let Some(id) = args.vehicle {
        let fleet = teleop_live::auth::load_key(&args.fleet_key)?;
        let Some(key) = fleet.vehicle_key(id) else {
            anyhow::bail!(
                "{} holds a vehicle's key, not the fleet key: derive from the fleet key",
                args.fleet_key.display()
            )
        };
        let contents = KeyRing::Vehicle { id, key }.to_key_file_contents();
        teleop_live::key_file::write_key_file(&args.path, contents.as_bytes(), args.force)?;
        println!(
            "wrote vehicle {id}'s key to {} (give it to vehicle {id} only; the ground keeps the fleet key)",
            args.path.display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng.try_fill_bytes(&mut bytes).context("the operating system's random source failed")?;
    let contents = Key::from_bytes(bytes).to_key_file_contents();
    teleop_live::key_file::write_key_file(&args.path, contents.as_bytes(), args.force)?;
    println!("wrote a new key to {} (share it with the ground and every vehicle)", args.path.display());
    Ok(ExitCode::SUCCESS)
}
