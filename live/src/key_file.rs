//! Key files on disk (SPEC section 8): written so that nobody but their
//! owner can read them at any moment, never through a symbolic link and never
//! over an existing file unless asked; checked for loose permissions when read.

use crate::error::{Context, LiveError, Result};
use std::fs::{File, OpenOptions};
use std::io::{self, Read, Write};
use std::path::{Path, PathBuf};

/// Permission bits of a key file: read and write for its owner only.
#[cfg(unix)]
const KEY_FILE_MODE: u32 = 0o600;

/// Most temporary names tried beside the target before giving up.
const TEMP_NAME_ATTEMPTS: u32 = 100;

/// Writes `contents` as a new key file at `path`: into a temporary file in
/// the same directory, created exclusively with mode 0600 (set on the open
/// file afterwards too, so the umask cannot widen or narrow it), synced, then
/// put in place under its name in one step. With `overwrite` the rename
/// replaces an existing file; without, a hard link adds the name only if
/// nothing has it, so an existing file is never clobbered (a file created
/// between the check and the link is not either). A `path` that is a
/// symbolic link is refused, dangling or not, whatever `overwrite` says:
/// writing through it would put the key where the link points.
pub fn write_key_file(path: &Path, contents: &[u8], overwrite: bool) -> Result<()> {
    match std::fs::symlink_metadata(path) {
        Ok(meta) if meta.file_type().is_symlink() => return Err(LiveError::refused(format!(
            "{} is a symbolic link; refusing to write a key through it (remove the link or name the real file)",
            path.display()
        ))),
        Ok(_) if !overwrite => return Err(LiveError::refused(format!("{} exists; pass --force to overwrite it", path.display()))),
        Ok(_) => {}
        Err(e) if e.kind() == io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("cannot inspect {}", path.display())),
    }
    let Some(name) = path.file_name() else {
        return Err(LiveError::refused(format!("{} does not name a file", path.display())));
    };
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create directory {}", dir.display()))?;
    let (temp_path, mut temp) = create_temp_beside(dir, &name.to_string_lossy())?;
    let placed = write_synced(&mut temp, contents)
        .with_context(|| format!("cannot write {}", temp_path.display()))
        .and_then(|()| put_in_place(&temp_path, path, contents, overwrite));
    drop(temp);
    // After a rename the temporary name is gone already; after a link or a
    // failure it is removed here.
    if let Err(e) = std::fs::remove_file(&temp_path) {
        if e.kind() != io::ErrorKind::NotFound {
            tracing::warn!(path = %temp_path.display(), error = %e, "cannot remove a temporary key file");
        }
    }
    placed?;
    // The new name durable too (some filesystems cannot sync a directory).
    if let Err(e) = File::open(dir).and_then(|d| d.sync_all()) {
        tracing::debug!(dir = %dir.display(), error = %e, "cannot sync the key file's directory");
    }
    Ok(())
}

/// Reads a key file, warning (with the path and the mode) when group or
/// others have any permission on it: whoever can read the key can command
/// the vehicles. The mode is read from the file opened, not looked up again.
pub fn read_key_file(path: &Path) -> io::Result<String> {
    let mut file = File::open(path)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = file.metadata()?.permissions().mode();
        if grants_group_or_others(mode) {
            tracing::warn!(
                path = %path.display(),
                mode = %format!("{:04o}", mode & 0o7777),
                "the key file is accessible to group or others, who could then command the vehicles; \
                 restrict it with `chmod 600`"
            );
        }
    }
    let mut text = String::new();
    file.read_to_string(&mut text)?;
    Ok(text)
}

/// Whether permission bits `mode` give group or others anything (read,
/// write or execute) on a key file.
#[cfg(unix)]
pub fn grants_group_or_others(mode: u32) -> bool {
    mode & 0o077 != 0
}

/// A new file only its owner may read and write, created exclusively: an
/// existing file or symbolic link at `path` makes it fail (`O_EXCL` never
/// follows a link).
fn create_private(path: &Path) -> io::Result<File> {
    let mut options = OpenOptions::new();
    options.write(true).create_new(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
        options.mode(KEY_FILE_MODE);
        let file = options.open(path)?;
        // The umask may have taken bits from the mode asked for: set it on
        // the open file (no path, so nothing can be swapped in between).
        file.set_permissions(std::fs::Permissions::from_mode(KEY_FILE_MODE))?;
        Ok(file)
    }
    #[cfg(not(unix))]
    {
        options.open(path)
    }
}

/// A temporary file `.NAME.PID.N.tmp` in `dir` (the first `N` free).
fn create_temp_beside(dir: &Path, name: &str) -> Result<(PathBuf, File)> {
    for attempt in 0..TEMP_NAME_ATTEMPTS {
        let temp_path = dir.join(format!(".{name}.{}.{attempt}.tmp", std::process::id()));
        match create_private(&temp_path) {
            Ok(file) => return Ok((temp_path, file)),
            Err(e) if e.kind() == io::ErrorKind::AlreadyExists => continue,
            Err(e) => {
                return Err(e).with_context(|| format!("cannot create a temporary file in {}", dir.display()))
            }
        }
    }
    Err(LiveError::refused(format!("cannot find a free temporary file name in {}", dir.display())))
}

fn write_synced(file: &mut File, contents: &[u8]) -> io::Result<()> {
    file.write_all(contents)?;
    file.sync_all()
}

/// Gives the written temporary file the name `path` (see [`write_key_file`]).
fn put_in_place(temp_path: &Path, path: &Path, contents: &[u8], overwrite: bool) -> Result<()> {
    if overwrite {
        // A rename replaces the name itself, never what a link there points at.
        return std::fs::rename(temp_path, path).with_context(|| format!("cannot write {}", path.display()));
    }
    match std::fs::hard_link(temp_path, path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
            Err(LiveError::refused(format!("{} exists; pass --force to overwrite it", path.display())))
        }
        Err(link_error) => {
            // A filesystem without hard links (FAT, some network mounts):
            // create the name exclusively and write it in place instead.
            tracing::debug!(path = %path.display(), error = %link_error, "no hard link: writing in place");
            let mut file = match create_private(path) {
                Ok(file) => file,
                Err(e) if e.kind() == io::ErrorKind::AlreadyExists => {
                    return Err(LiveError::refused(format!(
                        "{} exists; pass --force to overwrite it",
                        path.display()
                    )))
                }
                Err(e) => return Err(e).with_context(|| format!("cannot create {}", path.display())),
            };
            write_synced(&mut file, contents).map_err(|e| {
                let _ = std::fs::remove_file(path);
                LiveError::Failed { what: format!("cannot write {}", path.display()), source: e.into() }
            })
        }
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use std::os::unix::fs::{symlink, PermissionsExt};

    /// A fresh empty directory for one test.
    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("teleop-key-file-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn mode_of(path: &Path) -> u32 {
        std::fs::metadata(path).unwrap().permissions().mode() & 0o7777
    }

    fn names_in(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn a_new_key_file_is_private_complete_and_alone() {
        let dir = scratch("new");
        let path = dir.join("sub").join("k.key");
        write_key_file(&path, b"secret\n", false).unwrap();
        assert_eq!(mode_of(&path), 0o600);
        assert_eq!(std::fs::read(&path).unwrap(), b"secret\n");
        assert_eq!(names_in(&dir.join("sub")), ["k.key"], "no temporary file left");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_existing_file_is_kept_without_overwrite_and_replaced_private_with_it() {
        let dir = scratch("existing");
        let path = dir.join("k.key");
        std::fs::write(&path, b"old").unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        let err = write_key_file(&path, b"new", false).unwrap_err();
        assert!(format!("{err:#}").contains("exists; pass --force"), "{err:#}");
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(names_in(&dir), ["k.key"]);
        write_key_file(&path, b"new", true).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"new");
        assert_eq!(mode_of(&path), 0o600, "a new file, not the old one's mode");
        assert_eq!(names_in(&dir), ["k.key"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_hard_link_step_refuses_a_name_taken_after_the_check() {
        let dir = scratch("race");
        let temp = dir.join("temp");
        std::fs::write(&temp, b"new").unwrap();
        let path = dir.join("k.key");
        std::fs::write(&path, b"someone else's").unwrap();
        let err = put_in_place(&temp, &path, b"new", false).unwrap_err();
        assert!(format!("{err:#}").contains("exists"), "{err:#}");
        assert_eq!(std::fs::read(&path).unwrap(), b"someone else's");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_symbolic_link_is_refused_and_its_destination_left_alone() {
        let dir = scratch("symlink");
        let destination = dir.join("precious");
        std::fs::write(&destination, b"precious").unwrap();
        std::fs::set_permissions(&destination, std::fs::Permissions::from_mode(0o644)).unwrap();
        let link = dir.join("k.key");
        symlink(&destination, &link).unwrap();
        for overwrite in [false, true] {
            let err = write_key_file(&link, b"secret", overwrite).unwrap_err();
            assert!(format!("{err:#}").contains("is a symbolic link"), "{err:#}");
        }
        assert_eq!(std::fs::read(&destination).unwrap(), b"precious");
        assert_eq!(mode_of(&destination), 0o644);
        assert!(std::fs::symlink_metadata(&link).unwrap().file_type().is_symlink());
        // A dangling link: its destination is not created either.
        let missing = dir.join("missing");
        let dangling = dir.join("dangling.key");
        symlink(&missing, &dangling).unwrap();
        assert!(write_key_file(&dangling, b"secret", true).is_err());
        assert!(!missing.exists());
        assert_eq!(names_in(&dir), ["dangling.key", "k.key", "precious"], "no temporary file left");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn loose_permissions_are_any_bit_for_group_or_others() {
        for private in [0o100600, 0o100400, 0o100700, 0o600] {
            assert!(!grants_group_or_others(private), "{private:o}");
        }
        for loose in [0o100644, 0o100640, 0o100604, 0o100620, 0o100602, 0o100610, 0o100601, 0o100666] {
            assert!(grants_group_or_others(loose), "{loose:o}");
        }
    }

    #[test]
    fn a_key_file_reads_back_whatever_its_mode() {
        let dir = scratch("read");
        let path = dir.join("k.key");
        write_key_file(&path, b"abc\n", false).unwrap();
        assert_eq!(read_key_file(&path).unwrap(), "abc\n");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o644)).unwrap();
        assert_eq!(read_key_file(&path).unwrap(), "abc\n", "loose permissions warn, not refuse");
        assert!(read_key_file(&dir.join("absent")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
