//! `--env` values: the native Crafter, stock Crafter through Python, an Atari game, or one
//! of the small learning tasks.

use super::atari::{self, AtariGame};
use super::tasks::Task;
use crate::error::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EnvSpec {
    /// The native Rust port (`crafter`).
    Crafter,
    /// Stock `crafter` 1.8.3 in Python workers (`crafter-py`).
    CrafterPy,
    /// An Atari 100k game through ALE in Python workers (`atari:GAME`).
    Atari(&'static AtariGame),
    /// A small native task with a known optimum (`identity`, `catch`, `memory`).
    Task(Task),
}

impl EnvSpec {
    pub fn parse(s: &str) -> Result<EnvSpec> {
        let s = s.trim();
        if s == "crafter" {
            return Ok(EnvSpec::Crafter);
        }
        if s == "crafter-py" {
            return Ok(EnvSpec::CrafterPy);
        }
        if let Some(t) = Task::parse(s) {
            return Ok(EnvSpec::Task(t));
        }
        if let Some(game) = s.strip_prefix("atari:") {
            return atari::find(game).map(EnvSpec::Atari).ok_or_else(|| {
                Error::Invalid(format!(
                    "--env {s}: `{game}` is not one of the 26 Atari 100k games: {}",
                    atari::names()
                ))
            });
        }
        Err(Error::Invalid(format!(
            "--env {s}: unknown environment; use crafter (the native port), crafter-py (stock Crafter through Python), atari:GAME (e.g. atari:Breakout) or a learning task: identity, catch, memory"
        )))
    }

    /// The canonical `--env` string (what config.toml stores).
    pub fn name(&self) -> String {
        match self {
            EnvSpec::Crafter => "crafter".into(),
            EnvSpec::CrafterPy => "crafter-py".into(),
            EnvSpec::Atari(g) => format!("atari:{}", g.name),
            EnvSpec::Task(t) => t.name().into(),
        }
    }

    pub fn is_crafter(&self) -> bool {
        matches!(self, EnvSpec::Crafter | EnvSpec::CrafterPy)
    }

    pub fn is_python(&self) -> bool {
        matches!(self, EnvSpec::CrafterPy | EnvSpec::Atari(_))
    }

    /// The learning task, for `identity`, `catch` and `memory`.
    pub fn task(&self) -> Option<Task> {
        match self {
            EnvSpec::Task(t) => Some(*t),
            _ => None,
        }
    }
}
