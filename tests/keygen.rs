//! `teleop keygen` under the usual umask (issue 13): the key file is
//! private from creation, and an existing one is kept without `--force`.
#![cfg(unix)]

use std::os::unix::fs::PermissionsExt;
use std::path::Path;
use std::process::{Command, Output};

/// `teleop keygen ARGS` run by a shell that set `umask` first, in `dir`.
fn keygen_with_umask(dir: &Path, umask: &str, args: &[&str]) -> Output {
    Command::new("sh")
        .arg("-c")
        .arg(format!("umask {umask} && exec \"$0\" keygen \"$@\""))
        .arg(env!("CARGO_BIN_EXE_teleop"))
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap()
}

fn mode_of(path: &Path) -> u32 {
    std::fs::metadata(path).unwrap().permissions().mode() & 0o7777
}

#[test]
fn keygen_writes_mode_0600_under_umask_022_and_keeps_an_existing_key() {
    let dir = std::env::temp_dir().join(format!("teleop-keygen-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let key = dir.join("k.key");
    let out = keygen_with_umask(&dir, "022", &["k.key"]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(mode_of(&key), 0o600);
    let first = std::fs::read(&key).unwrap();
    let text = String::from_utf8_lossy(&first);
    let hex = text.lines().last().unwrap_or_default();
    assert!(hex.len() == 64 && hex.bytes().all(|b| b.is_ascii_hexdigit()), "{text:?}");
    // Again without --force: refused, the key unchanged.
    let out = keygen_with_umask(&dir, "022", &["k.key"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--force"), "{out:?}");
    assert_eq!(std::fs::read(&key).unwrap(), first);
    // With it, under an even looser umask: a new key, still 0600.
    let out = keygen_with_umask(&dir, "000", &["--force", "k.key"]);
    assert!(out.status.success(), "{out:?}");
    assert_eq!(mode_of(&key), 0o600);
    assert_ne!(std::fs::read(&key).unwrap(), first);
    std::fs::remove_dir_all(&dir).unwrap();
}
