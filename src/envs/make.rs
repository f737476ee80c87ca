//! Builds the vectorised environments of an `EnvSpec`: native Crafter envs on worker threads,
//! or one Python worker process per env (one thread each: they mostly wait on pipes).

use super::crafter::{Crafter, CrafterConfig, assets::Textures};
use super::python::{DEFAULT_TIMEOUT, Launcher, PythonEnv};
use super::{Env, EnvSpec, VecEnv};
use crate::error::{Error, Result};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

/// `n` native Crafter envs, env i seeded `seed + i`, reward on.
pub fn native_crafters(
    tex: &Arc<Textures>,
    seed: u64,
    n: usize,
    length: Option<u64>,
) -> Vec<Box<dyn Env>> {
    (0..n as u64)
        .map(|i| {
            let c = CrafterConfig {
                seed: seed + i,
                length,
                reward: true,
            };
            Box::new(Crafter::new(c, tex.clone())) as Box<dyn Env>
        })
        .collect()
}

pub struct EnvMaker {
    pub spec: EnvSpec,
    textures: Option<Arc<Textures>>,
    launcher: Option<Launcher>,
    /// Reply timeout of Python workers.
    pub timeout: Duration,
}

impl EnvMaker {
    /// Checks what the envs need before any work: Crafter's textures for the native port
    /// (`crafter_assets` or the venv's crafter package), the Python venv (made on first use)
    /// for Python envs.
    pub fn new(spec: EnvSpec, crafter_assets: Option<&Path>) -> Result<EnvMaker> {
        let (textures, launcher) = match spec {
            EnvSpec::Crafter => (
                Some(Arc::new(
                    Textures::find(crafter_assets).map_err(Error::Invalid)?,
                )),
                None,
            ),
            EnvSpec::Task(_) => (None, None),
            _ => (None, Some(Launcher::new()?)),
        };
        let timeout = match std::env::var("EMERALD_WORKER_TIMEOUT_S") {
            Ok(v) => Duration::from_secs_f64(v.parse::<f64>().map_err(|_| {
                Error::Invalid(format!(
                    "EMERALD_WORKER_TIMEOUT_S={v}: not a number of seconds"
                ))
            })?),
            Err(_) => DEFAULT_TIMEOUT,
        };
        Ok(EnvMaker {
            spec,
            textures,
            launcher,
            timeout,
        })
    }

    /// A Python env (`crafter-py`, `atari:GAME`) started by `launcher`.
    pub fn python(spec: EnvSpec, launcher: Launcher) -> Result<EnvMaker> {
        if !spec.is_python() {
            return Err(Error::Invalid(format!(
                "{} is not a Python environment",
                spec.name()
            )));
        }
        Ok(EnvMaker {
            spec,
            textures: None,
            launcher: Some(launcher),
            timeout: DEFAULT_TIMEOUT,
        })
    }

    /// `n` envs, env i seeded `seed + i`; Crafter episodes last at most `length` steps (the
    /// learning tasks have their own fixed lengths).
    pub fn make(&self, seed: u64, n: usize, length: Option<u64>) -> Result<VecEnv> {
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        if let (EnvSpec::Crafter, Some(tex)) = (self.spec, &self.textures) {
            let list = native_crafters(tex, seed, n, length);
            return VecEnv::new(list, threads);
        }
        if let EnvSpec::Task(task) = self.spec {
            // Microseconds a step: one thread, no hand-offs between workers.
            let list = (0..n as u64).map(|i| task.make(seed + i)).collect();
            return VecEnv::new(list, 1);
        }
        let game = match self.spec {
            EnvSpec::Atari(g) => Some(g),
            _ => None,
        };
        let launcher = self
            .launcher
            .as_ref()
            .ok_or_else(|| Error::Invalid(format!("{}: no Python launcher", self.spec.name())))?;
        let cmds: Vec<_> = (0..n as u64)
            .map(|i| launcher.command(game, seed + i, length))
            .collect();
        // Workers start in parallel: each imports its packages for a second or more.
        let started: Vec<Result<PythonEnv>> = std::thread::scope(|s| {
            let hs: Vec<_> = cmds
                .into_iter()
                .map(|c| s.spawn(move || PythonEnv::start(c, self.timeout)))
                .collect();
            hs.into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(Error::Invalid("starting an env worker panicked".into()))
                    })
                })
                .collect()
        });
        let list = started
            .into_iter()
            .map(|r| r.map(|e| Box::new(e) as Box<dyn Env>))
            .collect::<Result<Vec<_>>>()?;
        VecEnv::new(list, n)
    }
}
