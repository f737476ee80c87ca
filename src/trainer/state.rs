//! The trainer's state: what a run holds between steps and what a checkpoint saves of it.
//! The loop that drives it is `run.rs`; `checkpoint.rs` writes and reads it.

use super::config::TrainConfig;
use crate::agent::{Agent, AgentReport};
use crate::engine::Gpu;
use crate::envs::{EnvMaker, VecEnv};
use crate::model::{ActState, Memory};
use crate::replay::Replay;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One environment's episode so far and the step it is showing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvTrack {
    /// Crafter's episode number (1 = the first of its seed).
    pub episode: u64,
    /// Actions since the episode began (to rebuild it on resume).
    pub actions: Vec<u8>,
    /// The replay fields of the frame on show: the action that led to it, the reward and
    /// continue that came with it, whether it starts an episode.
    pub action: u8,
    pub reward: f32,
    pub cont: bool,
    pub first: bool,
    pub ret: f64,
    pub len: u64,
}

/// Counters and small state a checkpoint carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    pub env_frames: u64,
    pub updates: u64,
    pub episodes: u64,
    pub frames_since_update: u64,
    pub bad_streak: u32,
    /// Returns of the last 20 episodes.
    pub recent_returns: Vec<f64>,
}

/// A run: its configuration, agent, replay, environments and counters.
pub struct Trainer {
    pub cfg: TrainConfig,
    pub gpu: Gpu,
    pub agent: Agent,
    pub(crate) replay: Replay,
    pub(crate) envs: VecEnv,
    pub(crate) maker: EnvMaker,
    pub(crate) tracks: Vec<EnvTrack>,
    pub(crate) act: Option<ActState>,
    pub(crate) memory: Option<Memory>,
    pub counters: Counters,
    pub run_dir: PathBuf,
    /// The last update's report (for the progress line and `metrics.jsonl`).
    pub(crate) last: Option<AgentReport>,
    /// The logs whose failed write was already reported.
    pub(crate) log_warned: std::cell::RefCell<Vec<String>>,
    /// The run directory's lock, held while this trainer lives.
    pub(crate) _lock: crate::files::DirLock,
}
