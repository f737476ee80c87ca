//! Environments that live in Python (stock Crafter, Atari through ALE), one worker process
//! per environment speaking the pipe protocol of `tools/env_worker.py`.
//!
//! Failure handling: a worker that exits, hangs past the timeout or sends a malformed
//! reply is killed and reported (with the tail of its stderr) and restarted once; the
//! episode it was in ends as cut (done, not terminal) and the next starts in the new worker,
//! seeded `seed + 1 000 003 · restarts` so it does not replay the first episode. A second
//! failure leaves the env unusable: `Env::take_error` reports it and the trainer stops after
//! a checkpoint.

pub mod process;
pub mod protocol;
pub mod venv;

use super::atari::AtariGame;
use super::crafter::data;
use super::{Env, StepInfo, Transition};
use crate::error::{Error, Result};
use process::Process;
pub use process::WorkerCommand;
use protocol::{Hello, Info, Reply};
use std::path::PathBuf;
use std::time::Duration;

/// Default reply timeout: stock Crafter's world generation takes ~1 s without numba and a
/// worker's first import several, on a loaded 2-core machine more.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(60);

/// Restarts allowed before a failure is final.
pub const MAX_RESTARTS: u32 = 1;

/// Starts workers from the venv (made on first use: `venv::ensure`).
#[derive(Debug, Clone)]
pub struct Launcher {
    pub python: PathBuf,
    pub script: PathBuf,
}

impl Launcher {
    /// From the venv of `venv::venv_dir` (`$EMERALD_VENV`, else the user's cache).
    pub fn new() -> Result<Launcher> {
        let (python, script) = venv::ensure()?;
        Ok(Launcher { python, script })
    }

    /// From the venv in `dir`.
    pub fn at(dir: &std::path::Path) -> Result<Launcher> {
        let (python, script) = venv::ensure_at(dir)?;
        Ok(Launcher { python, script })
    }

    /// The worker command of stock Crafter (`game` None; episodes of at most `length`
    /// steps) or of an Atari game, for `seed`.
    pub fn command(
        &self,
        game: Option<&AtariGame>,
        seed: u64,
        length: Option<u64>,
    ) -> WorkerCommand {
        let mut args = vec!["-u".to_string(), self.script.display().to_string()];
        match game {
            None => args.extend([
                "crafter".into(),
                "--length".into(),
                length.unwrap_or(0).to_string(),
            ]),
            Some(g) => args.extend(["atari".into(), "--game".into(), g.rom.into()]),
        }
        args.extend(["--seed".into(), seed.to_string()]);
        let label = match game {
            None => format!("crafter-py seed {seed}"),
            Some(g) => format!("atari:{} seed {seed}", g.name),
        };
        WorkerCommand {
            program: self.python.clone(),
            args,
            label,
        }
    }
}

pub struct PythonEnv {
    cmd: WorkerCommand,
    seed: u64,
    proc: Process,
    hello: Hello,
    timeout: Duration,
    restarts: u32,
    /// For each of `data::ACHIEVEMENT_NAMES` / `ITEM_NAMES`, its index in the worker's list.
    ach_map: Vec<Option<usize>>,
    inv_map: Vec<Option<usize>>,
    obs: Vec<u8>,
    /// The failure that made this env unusable, until taken.
    error: Option<Error>,
    dead: bool,
}

fn seed_arg(cmd: &WorkerCommand) -> u64 {
    cmd.args
        .windows(2)
        .find(|w| w[0] == "--seed")
        .and_then(|w| w[1].parse().ok())
        .unwrap_or(0)
}

impl PythonEnv {
    /// Starts the worker and waits for its hello (within `timeout`).
    pub fn start(cmd: WorkerCommand, timeout: Duration) -> Result<PythonEnv> {
        let seed = seed_arg(&cmd);
        let (proc, hello) = Self::spawn(&cmd, timeout)?;
        let map = |want: &[&str], have: &[String]| -> Vec<Option<usize>> {
            want.iter()
                .map(|w| have.iter().position(|h| h == w))
                .collect()
        };
        Ok(PythonEnv {
            ach_map: map(&data::ACHIEVEMENT_NAMES, &hello.achievements),
            inv_map: map(&data::ITEM_NAMES, &hello.inventory),
            obs: vec![0; hello.obs_len()],
            cmd,
            seed,
            proc,
            hello,
            timeout,
            restarts: 0,
            error: None,
            dead: false,
        })
    }

    fn spawn(cmd: &WorkerCommand, timeout: Duration) -> Result<(Process, Hello)> {
        let mut proc = Process::spawn(cmd)
            .map_err(|e| Error::Invalid(format!("env worker `{}`: {e}", cmd.label)))?;
        let hello = proc.recv(timeout).and_then(|b| protocol::decode_hello(&b));
        match hello {
            Ok(h) => Ok((proc, h)),
            Err(e) => {
                let tail = proc.stderr_tail();
                proc.kill();
                Err(Error::Invalid(format!(
                    "env worker `{}` did not start: {e}; its stderr ended with:\n{tail}",
                    cmd.label
                )))
            }
        }
    }

    pub fn hello(&self) -> &Hello {
        &self.hello
    }
    /// Restarts so far.
    pub fn restarts(&self) -> u32 {
        self.restarts
    }
    /// The current worker's process id.
    pub fn worker_pid(&self) -> u32 {
        self.proc.pid()
    }

    /// One request and its reply; any failure comes back with the worker's stderr tail.
    fn call(&mut self, body: &[u8], expect_step: bool) -> std::result::Result<Reply, String> {
        self.proc.send(body)?;
        let b = self.proc.recv(self.timeout)?;
        protocol::decode_reply(&b, &self.hello, expect_step)
    }

    /// Handles a failed request: kill, report, restart once. Returns true when a new worker
    /// runs.
    fn fail(&mut self, what: &str, err: String) -> bool {
        let tail = self.proc.stderr_tail();
        let status = self.proc.exit_status();
        self.proc.kill();
        let msg = format!(
            "env worker `{}` (pid {}) failed on {what}: {err}{}; its stderr ended with:\n{tail}",
            self.cmd.label,
            self.proc.pid(),
            status
                .map(|s| format!(" (it exited: {s})"))
                .unwrap_or_default(),
        );
        if self.restarts >= MAX_RESTARTS {
            self.error = Some(Error::Invalid(format!(
                "{msg}\nIt had been restarted {} time(s) already; giving up.",
                self.restarts
            )));
            self.dead = true;
            return false;
        }
        self.restarts += 1;
        eprintln!(
            "\n{msg}\nrestarting it ({} of {MAX_RESTARTS}).",
            self.restarts
        );
        let mut cmd = self.cmd.clone();
        let new_seed = self.seed.wrapping_add(1_000_003 * self.restarts as u64);
        if let Some(w) = cmd.args.iter().position(|a| a == "--seed") {
            cmd.args[w + 1] = new_seed.to_string();
        }
        match Self::spawn(&cmd, self.timeout) {
            Ok((p, h)) if h == self.hello => {
                self.proc = p;
                true
            }
            Ok(_) => {
                self.error = Some(Error::Invalid(format!(
                    "{msg}\nThe restarted worker serves another environment than before."
                )));
                self.dead = true;
                false
            }
            Err(e) => {
                self.error = Some(Error::Invalid(format!("{msg}\nRestarting it failed: {e}")));
                self.dead = true;
                false
            }
        }
    }

    fn step_info(&self, info: &Info, reward: f64, terminal: bool) -> StepInfo {
        let mut achievements = [0u32; 22];
        for (k, m) in self.ach_map.iter().enumerate() {
            if let Some(i) = m {
                achievements[k] = info.achievements[*i];
            }
        }
        let mut inventory = [0i32; 16];
        for (k, m) in self.inv_map.iter().enumerate() {
            if let Some(i) = m {
                inventory[k] = info.inventory[*i];
            }
        }
        StepInfo {
            achievements,
            inventory,
            player_pos: info.pos,
            discount: if terminal { 0.0 } else { 1.0 },
            reward,
            lives: (info.lives >= 0).then_some(info.lives),
            raw_score: Some(info.score),
        }
    }

    fn cut(&self) -> StepInfo {
        StepInfo {
            achievements: [0; 22],
            inventory: [0; 16],
            player_pos: (0, 0),
            discount: 1.0,
            reward: 0.0,
            lives: None,
            raw_score: None,
        }
    }
}

impl Env for PythonEnv {
    fn reset(&mut self, seed: Option<u64>) -> &[u8] {
        if let Some(s) = seed {
            self.seed = s;
        }
        // A failed reset is retried once in the restarted worker.
        for _ in 0..=MAX_RESTARTS {
            if self.dead {
                break;
            }
            match self.call(&protocol::reset_request(seed), false) {
                Ok(Reply::Reset { obs, .. }) => {
                    self.obs = obs;
                    break;
                }
                Ok(Reply::Error(m)) => {
                    self.error = Some(Error::Invalid(format!(
                        "env worker `{}` refused a reset: {m}",
                        self.cmd.label
                    )));
                    break;
                }
                Ok(other) => {
                    self.error = Some(Error::Invalid(format!(
                        "env worker `{}` answered a reset with {other:?}",
                        self.cmd.label
                    )));
                    break;
                }
                Err(e) => {
                    if !self.fail("a reset", e) {
                        break;
                    }
                }
            }
        }
        &self.obs
    }

    fn step(&mut self, action: usize) -> Transition<'_> {
        if self.dead {
            return Transition {
                obs: &self.obs,
                reward: 0.0,
                done: true,
                info: self.cut(),
            };
        }
        match self.call(&protocol::step_request(action as u32), true) {
            Ok(Reply::Step {
                reward,
                done,
                terminal,
                obs,
                info,
            }) => {
                let info = self.step_info(&info, reward, terminal);
                self.obs = obs;
                Transition {
                    obs: &self.obs,
                    reward,
                    done,
                    info,
                }
            }
            Ok(other) => {
                self.error = Some(Error::Invalid(format!(
                    "env worker `{}` refused action {action}: {}",
                    self.cmd.label,
                    match other {
                        Reply::Error(m) => m,
                        r => format!("{r:?}"),
                    }
                )));
                Transition {
                    obs: &self.obs,
                    reward: 0.0,
                    done: true,
                    info: self.cut(),
                }
            }
            Err(e) => {
                // The episode is cut: done, not terminal; the caller's reset starts the next
                // in the restarted worker.
                self.fail(&format!("a step (action {action})"), e);
                Transition {
                    obs: &self.obs,
                    reward: 0.0,
                    done: true,
                    info: self.cut(),
                }
            }
        }
    }

    fn obs(&self) -> &[u8] {
        &self.obs
    }
    fn obs_shape(&self) -> [usize; 3] {
        self.hello.shape
    }
    fn num_actions(&self) -> usize {
        self.hello.actions.len()
    }
    fn take_error(&mut self) -> Option<Error> {
        self.error.take()
    }
}
