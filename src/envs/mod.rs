//! Environments for the trainer: the `Env` trait, a vectorised set stepped on worker
//! threads, the native Crafter, the small learning tasks (`tasks`), and stock Crafter and
//! Atari in Python worker processes;
//! `EnvSpec` names them (`--env`), `EnvMaker` builds them.

pub mod atari;
pub mod crafter;
pub mod make;
pub mod python;
pub mod spec;
pub mod tasks;
pub mod vec_env;

pub use make::EnvMaker;
pub use spec::EnvSpec;
pub use vec_env::VecEnv;

/// What a step reports beside the observation (Crafter's `info`).
#[derive(Debug, Clone, PartialEq)]
pub struct StepInfo {
    /// Unlock counts, in `crafter::data::ACHIEVEMENT_NAMES` order.
    pub achievements: [u32; 22],
    /// Counts, in `crafter::data::ITEM_NAMES` order.
    pub inventory: [i32; 16],
    pub player_pos: (i32, i32),
    /// 0 when the episode ended by death, else 1.
    pub discount: f32,
    /// The reward even when the env returns 0 (reward disabled).
    pub reward: f64,
    /// Lives left, for games that have them (Atari).
    pub lives: Option<i32>,
    /// The game's raw score of the episode so far, where the env reports one (Python envs).
    pub raw_score: Option<f64>,
}

pub struct Transition<'a> {
    /// (64, 64, 3) uint8, row = y.
    pub obs: &'a [u8],
    pub reward: f64,
    pub done: bool,
    pub info: StepInfo,
}

pub trait Env: Send {
    /// Starts an episode; `Some(seed)` re-seeds first (episode numbering restarts).
    fn reset(&mut self, seed: Option<u64>) -> &[u8];
    fn step(&mut self, action: usize) -> Transition<'_>;
    fn obs(&self) -> &[u8];
    fn obs_shape(&self) -> [usize; 3];
    fn num_actions(&self) -> usize;
    /// The semantic map (Crafter's `info["semantic"]`: material and object ids, [x][y]),
    /// for envs that have one.
    fn semantic(&self) -> Option<Vec<u8>> {
        None
    }
    /// Rebuilds the state after episode number `episode` (1 = the first after a fresh
    /// start) of the current seed and then `actions` from its start, for resuming a run;
    /// false if this env cannot.
    fn restore(&mut self, episode: u64, actions: &[usize]) -> bool {
        let _ = (episode, actions);
        false
    }
    /// A failure that made this env unusable (a Python worker that failed again after its
    /// restart), reported once after the `reset` or `step` it happened in; the transition
    /// that call returned is a placeholder (done). Native envs never fail.
    fn take_error(&mut self) -> Option<crate::error::Error> {
        None
    }
}
