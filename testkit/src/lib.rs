//! Test support shared by the workspace's test suites.
//!
//! The interop tests check teleop against implementations nobody here wrote
//! (the `rerun` CLI of rerun-sdk, pymavlink). Those are Python packages; they
//! come from a project-local virtual environment with pinned versions
//! (`tests/python-requirements.txt`), created on first use under
//! `target/pyenv-<hash>` (a changed requirements file gets a new one). Nothing
//! is installed system-wide. Creation is serialised across threads and test
//! processes by a lock file, so parallel tests and test binaries share one.

use std::fs::{self, File};
use std::hash::{DefaultHasher, Hash, Hasher};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The pinned requirements, part of the build: a change rebuilds the tests and
/// selects a new environment.
const REQUIREMENTS: &str = include_str!("../../tests/python-requirements.txt");

/// The workspace root (this crate sits one level below it).
fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().expect("testkit is inside the workspace").to_path_buf()
}

/// The cargo target directory the tests are built in.
fn target_dir() -> PathBuf {
    match std::env::var_os("CARGO_TARGET_DIR") {
        Some(dir) => {
            let dir = PathBuf::from(dir);
            if dir.is_absolute() {
                dir
            } else {
                workspace_root().join(dir)
            }
        }
        None => workspace_root().join("target"),
    }
}

/// Where the environment for the current requirements lives.
pub fn venv_dir() -> PathBuf {
    let mut hasher = DefaultHasher::new();
    REQUIREMENTS.hash(&mut hasher);
    target_dir().join(format!("pyenv-{:016x}", hasher.finish()))
}

/// The command that sets the environment up by hand (shown in errors).
fn manual_setup(venv: &Path) -> String {
    format!(
        "python3 -m venv {v} && {v}/bin/python -m pip install -r {r}",
        v = venv.display(),
        r = workspace_root().join("tests/python-requirements.txt").display()
    )
}

fn describe(output: &Output) -> String {
    let mut text = String::from_utf8_lossy(&output.stderr).into_owned();
    text.push_str(&String::from_utf8_lossy(&output.stdout));
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(15)..].join("\n")
}

/// Create the environment and install the requirements, or say why not.
fn create(venv: &Path) -> Result<(), String> {
    let done = venv.join(".teleop-ready");
    if done.exists() {
        return Ok(());
    }
    fs::create_dir_all(target_dir()).map_err(|e| format!("cannot create {}: {e}", target_dir().display()))?;
    let lock_path = target_dir().join("pyenv.lock");
    let lock = File::create(&lock_path).map_err(|e| format!("cannot open {}: {e}", lock_path.display()))?;
    lock.lock().map_err(|e| format!("cannot lock {}: {e}", lock_path.display()))?;
    // Another process may have finished while this one waited.
    if done.exists() {
        return Ok(());
    }
    if venv.exists() {
        // A half-made environment from an interrupted run.
        fs::remove_dir_all(venv).map_err(|e| format!("cannot remove {}: {e}", venv.display()))?;
    }
    eprintln!("teleop-testkit: creating the interop tests' Python environment in {}", venv.display());
    let python = std::env::var("TELEOP_TEST_PYTHON").unwrap_or_else(|_| "python3".into());
    let made = Command::new(&python).args(["-m", "venv"]).arg(venv).output().map_err(|e| {
        format!("cannot run `{python}` ({e}): the interop tests need Python 3 (3.9 or newer) on the PATH")
    })?;
    if !made.status.success() {
        return Err(format!(
            "`{python} -m venv` failed (on Debian/Ubuntu install python3-venv):\n{}",
            describe(&made)
        ));
    }
    let requirements = venv.join("requirements.txt");
    fs::write(&requirements, REQUIREMENTS)
        .map_err(|e| format!("cannot write {}: {e}", requirements.display()))?;
    let installed = Command::new(venv.join("bin/python"))
        .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check", "--no-input", "-r"])
        .arg(&requirements)
        .output()
        .map_err(|e| format!("cannot run the environment's pip: {e}"))?;
    if !installed.status.success() {
        return Err(format!(
            "installing the interop tests' Python packages from the package registry failed (is PyPI \
             reachable? a mirror can be set with PIP_INDEX_URL):\n{}",
            describe(&installed)
        ));
    }
    fs::write(&done, REQUIREMENTS).map_err(|e| format!("cannot write {}: {e}", done.display()))?;
    Ok(())
}

/// The environment's Python interpreter, created on first use. Panics (this is
/// test support) with the cause and the command that fixes it by hand.
pub fn python() -> PathBuf {
    static READY: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let ready = READY.get_or_init(|| {
        let venv = venv_dir();
        create(&venv).map(|()| venv.join("bin/python")).map_err(|cause| {
            format!(
                "{cause}\nthe interop tests' Python environment is missing; to make it by hand: {}",
                manual_setup(&venv)
            )
        })
    });
    match ready {
        Ok(python) => python.clone(),
        Err(message) => panic!("{message}"),
    }
}

/// A command running `python -m <module>` in the environment, with Rerun's
/// usage analytics off (the CLI would otherwise try to phone home).
pub fn python_module(module: &str) -> Command {
    let mut command = Command::new(python());
    command.args(["-m", module]).env("RERUN_ANALYTICS", "0");
    command
}

/// A command running a Python script in the environment.
pub fn python_script(script: impl AsRef<Path>) -> Command {
    let mut command = Command::new(python());
    command.arg(script.as_ref()).env("RERUN_ANALYTICS", "0");
    command
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_environment_follows_the_requirements_and_lives_under_target() {
        let venv = venv_dir();
        assert!(venv.starts_with(target_dir()), "{} is not under {}", venv.display(), target_dir().display());
        let name = venv.file_name().unwrap().to_string_lossy().into_owned();
        assert!(name.starts_with("pyenv-") && name.len() == "pyenv-".len() + 16, "{name}");
        assert!(REQUIREMENTS.lines().any(|l| l.starts_with("rerun-sdk==")), "rerun-sdk is pinned");
        assert!(REQUIREMENTS.lines().any(|l| l.starts_with("pymavlink==")), "pymavlink is pinned");
    }

    #[test]
    fn the_environment_provides_the_pinned_packages() {
        let out = python_module("pip").args(["freeze"]).output().expect("pip runs");
        let frozen = String::from_utf8_lossy(&out.stdout);
        for line in REQUIREMENTS.lines().filter(|l| l.contains("==")) {
            let line = line.trim().to_lowercase();
            assert!(
                frozen.to_lowercase().lines().any(|f| f.trim() == line),
                "{line} not installed: {frozen}"
            );
        }
    }
}
