//! The Python environment the workers run in: a venv holding the packages of
//! `tools/python-requirements.txt` (stock crafter, ale-py with its ROMs, numba for
//! crafter's fast world generation), made the first time a Python env is used.
//!
//! Where: `$EMERALD_VENV` if set (the tests point it at the project's `.venv`), else
//! `$XDG_CACHE_HOME/emerald-wgpu/venv`, else `~/.cache/emerald-wgpu/venv`. The base
//! interpreter for creating it: `$EMERALD_PYTHON`, else `python3` on the PATH.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The worker program, embedded so the binary needs no source tree.
pub const WORKER_SCRIPT: &str = include_str!("../../../tools/env_worker.py");
const REQUIREMENTS: &str = include_str!("../../../tools/python-requirements.txt");
/// Modules whose import proves the venv complete.
const IMPORT_CHECK: &str = "import crafter, ale_py, numba, numpy";

/// The venv directory this process uses.
pub fn venv_dir() -> PathBuf {
    if let Some(v) = std::env::var_os("EMERALD_VENV").filter(|v| !v.is_empty()) {
        return PathBuf::from(v);
    }
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(|| PathBuf::from(".cache"));
    cache.join("emerald-wgpu").join("venv")
}

fn requirements() -> Vec<&'static str> {
    REQUIREMENTS
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with('#'))
        .collect()
}

fn interpreter(venv: &Path) -> PathBuf {
    if cfg!(windows) {
        venv.join("Scripts").join("python.exe")
    } else {
        venv.join("bin").join("python")
    }
}

fn complete(py: &Path) -> bool {
    Command::new(py)
        .args(["-c", IMPORT_CHECK])
        .output()
        .map(|o| o.status.success())
        .unwrap_or(false)
}

fn run(cmd: &mut Command, what: &str) -> Result<()> {
    let out = cmd
        .output()
        .map_err(|e| Error::Invalid(format!("{what}: cannot run {cmd:?}: {e}")))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let tail: Vec<&str> = err.lines().rev().take(12).collect();
        return Err(Error::Invalid(format!(
            "{what} failed ({}):\n{}",
            out.status,
            tail.into_iter().rev().collect::<Vec<_>>().join("\n")
        )));
    }
    Ok(())
}

/// The venv's interpreter and the worker script in it, creating or completing the venv
/// first when needed (once; a message says so).
pub fn ensure() -> Result<(PathBuf, PathBuf)> {
    ensure_at(&venv_dir())
}

/// `ensure` for the venv in `dir`.
pub fn ensure_at(dir: &Path) -> Result<(PathBuf, PathBuf)> {
    let dir = dir.to_path_buf();
    let py = interpreter(&dir);
    if !complete(&py) {
        let base = std::env::var("EMERALD_PYTHON").unwrap_or_else(|_| "python3".into());
        let ok = Command::new(&base)
            .arg("--version")
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if !ok {
            return Err(Error::Invalid(format!(
                "Python environments need Python 3 (3.9 or newer): `{base}` was not found. Install it (Debian: apt-get install python3 python3-venv) or set EMERALD_PYTHON to an interpreter."
            )));
        }
        let reqs = requirements();
        eprintln!(
            "python envs: setting up {} with {} (once; a few hundred MB)…",
            dir.display(),
            reqs.join(", ")
        );
        if !py.exists() {
            run(
                Command::new(&base).args(["-m", "venv"]).arg(&dir),
                &format!("creating the venv {}", dir.display()),
            )
            .map_err(|e| {
                Error::Invalid(format!(
                    "{e}\n(Debian's Python needs the python3-venv package for this)"
                ))
            })?;
        }
        run(
            Command::new(&py)
                .args([
                    "-m",
                    "pip",
                    "install",
                    "--quiet",
                    "--disable-pip-version-check",
                ])
                .args(&reqs),
            "installing the Python packages",
        )?;
        if !complete(&py) {
            return Err(Error::Invalid(format!(
                "{} still cannot `{IMPORT_CHECK}` after the install; remove the folder and retry, or point EMERALD_VENV at a working venv",
                dir.display()
            )));
        }
        eprintln!("python envs: {} is ready.", dir.display());
    }
    let script = dir.join("emerald_env_worker.py");
    if std::fs::read_to_string(&script).ok().as_deref() != Some(WORKER_SCRIPT) {
        crate::files::write_atomic(&script, WORKER_SCRIPT.as_bytes()).map_err(|e| {
            Error::Invalid(format!(
                "cannot write the worker script {}: {e}",
                script.display()
            ))
        })?;
    }
    Ok((py, script))
}
