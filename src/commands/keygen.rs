//! `teleop keygen`: a new random key file for packet authentication.

use crate::cli::KeygenArgs;
use anyhow::{bail, Context, Result};
use rand::TryRngCore;
use std::process::ExitCode;
use teleop_protocol::Key;

pub fn keygen(args: KeygenArgs) -> Result<ExitCode> {
    if args.path.exists() && !args.force {
        bail!("{} exists; pass --force to overwrite it", args.path.display());
    }
    let mut bytes = [0u8; 32];
    rand::rngs::OsRng.try_fill_bytes(&mut bytes).context("the operating system's random source failed")?;
    let contents = Key::from_bytes(bytes).to_key_file_contents();
    super::write_file(&args.path, contents.as_bytes())?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&args.path, std::fs::Permissions::from_mode(0o600))
            .with_context(|| format!("cannot restrict permissions of {}", args.path.display()))?;
    }
    println!("wrote a new key to {} (share it with the ground and every vehicle)", args.path.display());
    Ok(ExitCode::SUCCESS)
}
