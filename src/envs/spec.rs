//! `--env` values: the native Crafter, stock Crafter through Python, an Atari game.

use super::atari::{self, AtariGame};
use crate::error::{Error, Result};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EnvSpec {
    /// The native Rust port (`crafter`).
    Crafter,
    /// Stock `crafter` 1.8.3 in Python workers (`crafter-py`).
    CrafterPy,
    /// An Atari 100k game through ALE in Python workers (`atari:GAME`).
    Atari(&'static AtariGame),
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
        if let Some(game) = s.strip_prefix("atari:") {
            return atari::find(game).map(EnvSpec::Atari).ok_or_else(|| {
                Error::Invalid(format!(
                    "--env {s}: `{game}` is not one of the 26 Atari 100k games: {}",
                    atari::names()
                ))
            });
        }
        Err(Error::Invalid(format!(
            "--env {s}: unknown environment; use crafter (the native port), crafter-py (stock Crafter through Python) or atari:GAME (e.g. atari:Breakout)"
        )))
    }

    /// The canonical `--env` string (what config.toml stores).
    pub fn name(&self) -> String {
        match self {
            EnvSpec::Crafter => "crafter".into(),
            EnvSpec::CrafterPy => "crafter-py".into(),
            EnvSpec::Atari(g) => format!("atari:{}", g.name),
        }
    }

    pub fn is_crafter(&self) -> bool {
        matches!(self, EnvSpec::Crafter | EnvSpec::CrafterPy)
    }

    pub fn is_python(&self) -> bool {
        !matches!(self, EnvSpec::Crafter)
    }
}
