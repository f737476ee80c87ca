//! Small learning tasks with known optimal and random returns (issue 24), drawn as 64×64×3
//! frames so that the agent learns them from pixels through the same encoder, replay,
//! trainer and binary as Crafter: `identity` (Stable-Baselines3's IdentityEnv), `catch`
//! (bsuite's Catch) and `memory` (bsuite's MemoryChain).
//!
//! Every episode is a pure function of (seed, episode number, actions): its random draws
//! are element i of the Threefry stream keyed by (seed, episode), so `restore` replays an
//! episode exactly and a run on these tasks resumes bit for bit as on Crafter.

pub mod canvas;
pub mod catch;
pub mod identity;
pub mod memory;

use super::{Env, StepInfo, Transition};
use crate::engine::rng;
use canvas::Canvas;

/// The tasks `--env` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    Identity,
    Catch,
    Memory,
}

impl Task {
    pub const ALL: [Task; 3] = [Task::Identity, Task::Catch, Task::Memory];

    pub fn name(self) -> &'static str {
        match self {
            Task::Identity => "identity",
            Task::Catch => "catch",
            Task::Memory => "memory",
        }
    }

    pub fn parse(s: &str) -> Option<Task> {
        Task::ALL.into_iter().find(|t| t.name() == s)
    }

    pub fn num_actions(self) -> usize {
        match self {
            Task::Identity => identity::SYMBOLS,
            Task::Catch => catch::ACTIONS,
            Task::Memory => memory::ACTIONS,
        }
    }

    /// Steps in every episode (each task's episodes have one fixed length).
    pub fn episode_length(self) -> usize {
        match self {
            Task::Identity => identity::LENGTH,
            Task::Catch => catch::ROWS - 1,
            Task::Memory => memory::BLANKS + 2,
        }
    }

    /// The best expected episode return.
    pub fn optimal_return(self) -> f64 {
        match self {
            Task::Identity => identity::LENGTH as f64,
            Task::Catch => 1.0,
            Task::Memory => 1.0,
        }
    }

    /// The uniform random policy's expected episode return, exactly.
    pub fn random_return(self) -> f64 {
        match self {
            Task::Identity => identity::LENGTH as f64 / identity::SYMBOLS as f64,
            Task::Catch => 2.0 * catch::random_catch_probability() - 1.0,
            Task::Memory => 0.0,
        }
    }

    /// The env of `seed`; its first episode starts at `reset`.
    pub fn make(self, seed: u64) -> Box<dyn Env> {
        match self {
            Task::Identity => Box::new(TaskEnv::<identity::Identity>::new(seed)),
            Task::Catch => Box::new(TaskEnv::<catch::Catch>::new(seed)),
            Task::Memory => Box::new(TaskEnv::<memory::Memory>::new(seed)),
        }
    }
}

/// The random draws of one episode: draw i of the stream keyed by (seed, episode).
pub struct Draws {
    key: [u32; 2],
    next: u64,
}

impl Draws {
    fn new(seed: u64, episode: u64) -> Draws {
        Draws {
            key: rng::stream_key(seed, episode ^ 0x7A5C_0000_0000_0000),
            next: 0,
        }
    }

    /// Uniform in 0..n.
    pub fn below(&mut self, n: usize) -> usize {
        let b = rng::bits(self.key, self.next);
        self.next += 1;
        // Multiply-shift: for n ≤ 16 the bias (< n/2^32) is far below anything a test sees.
        ((b as u64 * n as u64) >> 32) as usize
    }
}

/// What one step of a task gives.
pub struct Outcome {
    pub reward: f64,
    /// The episode ended.
    pub done: bool,
    /// It ended in a terminal state (the world model's continuation 0), not by a time limit.
    pub terminal: bool,
}

/// One task's rules: its state, a step and its picture.
pub trait Game: Send + Sized + 'static {
    const ACTIONS: usize;
    fn start(draws: &mut Draws) -> Self;
    /// `action` < ACTIONS.
    fn step(&mut self, action: usize, draws: &mut Draws) -> Outcome;
    fn draw(&self, canvas: &mut Canvas);
}

/// A `Game` behind the `Env` trait.
pub struct TaskEnv<G: Game> {
    seed: u64,
    episode: u64,
    draws: Draws,
    game: G,
    canvas: Canvas,
}

impl<G: Game> TaskEnv<G> {
    /// Before the first `reset` (which starts episode 1), episode 0's first frame is on show.
    pub fn new(seed: u64) -> TaskEnv<G> {
        let mut draws = Draws::new(seed, 0);
        let game = G::start(&mut draws);
        let mut canvas = Canvas::new();
        game.draw(&mut canvas);
        TaskEnv {
            seed,
            episode: 0,
            draws,
            game,
            canvas,
        }
    }

    fn start_episode(&mut self) {
        self.draws = Draws::new(self.seed, self.episode);
        self.game = G::start(&mut self.draws);
        self.game.draw(&mut self.canvas);
    }
}

impl<G: Game> Env for TaskEnv<G> {
    fn reset(&mut self, seed: Option<u64>) -> &[u8] {
        match seed {
            Some(s) => {
                self.seed = s;
                self.episode = 1;
            }
            None => self.episode += 1,
        }
        self.start_episode();
        self.canvas.pixels()
    }

    fn step(&mut self, action: usize) -> Transition<'_> {
        // Out-of-range actions are refused by `VecEnv::step`; here they act as action 0.
        let action = if action < G::ACTIONS { action } else { 0 };
        let o = self.game.step(action, &mut self.draws);
        self.game.draw(&mut self.canvas);
        Transition {
            obs: self.canvas.pixels(),
            reward: o.reward,
            done: o.done,
            info: StepInfo {
                achievements: [0; 22],
                inventory: [0; 16],
                player_pos: (0, 0),
                discount: if o.terminal { 0.0 } else { 1.0 },
                reward: o.reward,
                lives: None,
                raw_score: None,
            },
        }
    }

    fn obs(&self) -> &[u8] {
        self.canvas.pixels()
    }

    fn obs_shape(&self) -> [usize; 3] {
        [canvas::SIZE, canvas::SIZE, 3]
    }

    fn num_actions(&self) -> usize {
        G::ACTIONS
    }

    fn restore(&mut self, episode: u64, actions: &[usize]) -> bool {
        self.episode = episode.max(1);
        self.start_episode();
        for &a in actions {
            self.step(a);
        }
        true
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    use super::*;

    /// The symbol a frame shows (identity's symbol, memory's cue), read back from the
    /// colour at its centre; None for a frame without one.
    pub fn symbol_shown(obs: &[u8]) -> Option<usize> {
        let i = (32 * canvas::SIZE + 32) * 3;
        canvas::PALETTE.iter().position(|c| c[..] == obs[i..i + 3])
    }

    /// The lengths of `episodes` episodes of `task` under action 0.
    pub fn lengths(task: Task, seed: u64, episodes: usize) -> Vec<usize> {
        let mut env = task.make(seed);
        env.reset(Some(seed));
        let mut out = Vec::new();
        let mut t = 0;
        while out.len() < episodes {
            t += 1;
            if env.step(0).done {
                out.push(t);
                t = 0;
                env.reset(None);
            }
        }
        out
    }

    /// Plays `episodes` episodes of `task` with `policy(obs, step) → action`; the returns.
    pub fn play(
        task: Task,
        seed: u64,
        episodes: usize,
        mut policy: impl FnMut(&[u8], usize) -> usize,
    ) -> Vec<f64> {
        let mut env = task.make(seed);
        let mut out = Vec::new();
        let mut obs = env.reset(Some(seed)).to_vec();
        let (mut ret, mut t) = (0.0, 0);
        while out.len() < episodes {
            let s = env.step(policy(&obs, t));
            ret += s.reward;
            t += 1;
            let done = s.done;
            obs = s.obs.to_vec();
            if done {
                out.push(ret);
                ret = 0.0;
                t = 0;
                obs = env.reset(None).to_vec();
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for t in Task::ALL {
            let lengths = test_util::lengths(t, 3, 5);
            assert!(
                lengths.iter().all(|&l| l == t.episode_length()),
                "{lengths:?}"
            );
            assert_eq!(Task::parse(t.name()), Some(t));
            assert_eq!(t.make(0).num_actions(), t.num_actions());
        }
        assert_eq!(Task::parse("Catch"), None);
    }

    #[test]
    fn episodes_are_functions_of_seed_episode_and_actions() {
        for task in Task::ALL {
            let mut a = task.make(5);
            a.reset(Some(5));
            let mut frames = Vec::new();
            let mut actions = Vec::new();
            // Into the third episode, then compare a restore against the live env.
            let mut episode = 1;
            for i in 0..40usize {
                let act = (i * 7 + 3) % task.num_actions();
                let s = a.step(act);
                actions.push(act);
                let done = s.done;
                if done {
                    a.reset(None);
                    episode += 1;
                    actions.clear();
                }
                frames.push(a.obs().to_vec());
            }
            let mut b = task.make(99);
            b.reset(Some(5));
            assert!(b.restore(episode, &actions));
            assert_eq!(b.obs(), a.obs(), "{}: restore", task.name());
            // Same seed, same actions → same frames; another seed → other frames.
            let mut c = task.make(5);
            let mut d = task.make(6);
            c.reset(Some(5));
            d.reset(Some(6));
            let (mut same, mut differ) = (true, false);
            for (i, frame) in frames.iter().enumerate() {
                let act = (i * 7 + 3) % task.num_actions();
                if c.step(act).done {
                    c.reset(None);
                }
                if d.step(act).done {
                    d.reset(None);
                }
                differ |= c.obs() != d.obs();
                same &= c.obs() == frame.as_slice();
            }
            assert!(same, "{}: not deterministic", task.name());
            assert!(
                differ,
                "{}: seeds 5 and 6 gave the same frames",
                task.name()
            );
        }
    }

    #[test]
    fn random_returns_match_their_exact_values() {
        // 20 000 episodes of the uniform random policy: the mean return within 4 standard
        // errors of the exact value (returns lie in [−1, 1] or [0, 16]).
        for task in Task::ALL {
            let key = rng::stream_key(42, 7);
            let mut i = 0u64;
            let n = 20_000;
            let rets = test_util::play(task, 1_000, n, |_, _| {
                i += 1;
                (rng::bits(key, i) as usize) % task.num_actions()
            });
            let m = rets.iter().sum::<f64>() / n as f64;
            let sd = (rets.iter().map(|r| (r - m).powi(2)).sum::<f64>() / n as f64).sqrt();
            let se = sd / (n as f64).sqrt();
            assert!(
                (m - task.random_return()).abs() < 4.0 * se,
                "{}: random {m} vs exact {} (se {se})",
                task.name(),
                task.random_return()
            );
        }
    }
}
