//! N environments stepped in parallel on worker threads, with automatic reset: when an
//! episode ends, the returned observation is the first of the next episode and the
//! transition's `done` says so (the final observation of the ended episode is kept in
//! `last_obs`).

use super::{Env, StepInfo};
use crate::error::{Error, Result};
use std::sync::mpsc::{Receiver, Sender, channel};
use std::thread::JoinHandle;

/// One env's result of a vectorised step.
#[derive(Debug, Clone)]
pub struct EnvStep {
    pub reward: f64,
    pub done: bool,
    pub info: StepInfo,
}

enum Cmd {
    Reset,
    Step(Vec<usize>),
    Restore(Vec<(u64, Vec<usize>)>),
    Quit,
}

struct Reply {
    obs: Vec<u8>,
    last_obs: Vec<u8>,
    steps: Vec<EnvStep>,
    /// An env's `take_error` after the command.
    error: Option<Error>,
}

struct Worker {
    tx: Sender<Cmd>,
    rx: Receiver<Reply>,
    handle: Option<JoinHandle<()>>,
    count: usize,
}

pub struct VecEnv {
    workers: Vec<Worker>,
    n: usize,
    obs_len: usize,
    num_actions: usize,
    /// (N, 64, 64, 3): the current observation of every env.
    pub obs: Vec<u8>,
    /// (N, 64, 64, 3): the observation the last step produced before any automatic reset.
    pub last_obs: Vec<u8>,
}

fn run(mut envs: Vec<Box<dyn Env>>, rx: Receiver<Cmd>, tx: Sender<Reply>) {
    let obs_len: usize = envs
        .first()
        .map(|e| e.obs_shape().iter().product())
        .unwrap_or(0);
    while let Ok(cmd) = rx.recv() {
        let mut reply = Reply {
            obs: Vec::with_capacity(obs_len * envs.len()),
            last_obs: Vec::with_capacity(obs_len * envs.len()),
            steps: Vec::new(),
            error: None,
        };
        match cmd {
            Cmd::Quit => return,
            Cmd::Reset => {
                for e in envs.iter_mut() {
                    let o = e.reset(None);
                    reply.obs.extend_from_slice(o);
                    reply.last_obs.extend_from_slice(o);
                }
            }
            Cmd::Restore(states) => {
                for (e, (episode, actions)) in envs.iter_mut().zip(states) {
                    if !e.restore(episode, &actions) {
                        reply.steps.clear();
                        reply.obs.clear();
                        break;
                    }
                    reply.obs.extend_from_slice(e.obs());
                    reply.last_obs.extend_from_slice(e.obs());
                }
            }
            Cmd::Step(actions) => {
                for (e, a) in envs.iter_mut().zip(actions) {
                    let t = e.step(a);
                    reply.last_obs.extend_from_slice(t.obs);
                    let s = EnvStep {
                        reward: t.reward,
                        done: t.done,
                        info: t.info,
                    };
                    if s.done {
                        reply.obs.extend_from_slice(e.reset(None));
                    } else {
                        reply.obs.extend_from_slice(e.obs());
                    }
                    reply.steps.push(s);
                }
            }
        }
        reply.error = envs.iter_mut().find_map(|e| e.take_error());
        if tx.send(reply).is_err() {
            return;
        }
    }
}

impl VecEnv {
    /// Spreads `envs` over `threads` workers (at least 1, at most one per env).
    pub fn new(envs: Vec<Box<dyn Env>>, threads: usize) -> Result<VecEnv> {
        let n = envs.len();
        let first = envs
            .first()
            .ok_or_else(|| Error::Invalid("VecEnv needs at least one env".into()))?;
        let obs_len: usize = first.obs_shape().iter().product();
        let num_actions = first.num_actions();
        let threads = threads.clamp(1, n);
        let mut workers = Vec::with_capacity(threads);
        let mut rest = envs.into_iter();
        for w in 0..threads {
            let count = n / threads + usize::from(w < n % threads);
            let part: Vec<Box<dyn Env>> = rest.by_ref().take(count).collect();
            let (ctx, crx) = channel();
            let (rtx, rrx) = channel();
            let handle = std::thread::Builder::new()
                .name(format!("env-worker-{w}"))
                .spawn(move || run(part, crx, rtx))
                .map_err(|e| Error::Invalid(format!("starting an env worker thread: {e}")))?;
            workers.push(Worker {
                tx: ctx,
                rx: rrx,
                handle: Some(handle),
                count,
            });
        }
        Ok(VecEnv {
            workers,
            n,
            obs_len,
            num_actions,
            obs: vec![0; n * obs_len],
            last_obs: vec![0; n * obs_len],
        })
    }

    pub fn len(&self) -> usize {
        self.n
    }
    pub fn is_empty(&self) -> bool {
        self.n == 0
    }
    pub fn num_actions(&self) -> usize {
        self.num_actions
    }

    /// Sends each worker the command `make` builds for its envs' range (start, count).
    fn send(&self, make: impl Fn(usize, usize) -> Cmd) -> Result<()> {
        let mut start = 0;
        for w in &self.workers {
            w.tx.send(make(start, w.count))
                .map_err(|_| Error::Invalid("an env worker thread died".into()))?;
            start += w.count;
        }
        Ok(())
    }

    /// Collects every worker's reply; a reply without its observations (an env that could
    /// not carry out the command) is the error `short`.
    fn gather(&mut self, short: &str) -> Result<Vec<EnvStep>> {
        let mut steps = Vec::with_capacity(self.n);
        let mut off = 0;
        let mut failure = None;
        for w in &self.workers {
            let r = w
                .rx
                .recv()
                .map_err(|_| Error::Invalid("an env worker thread died (it panicked)".into()))?;
            let len = w.count * self.obs_len;
            if let Some(e) = r.error {
                failure.get_or_insert(e);
                off += len;
                continue;
            }
            if r.obs.len() != len {
                return Err(Error::Invalid(short.into()));
            }
            self.obs[off..off + len].copy_from_slice(&r.obs);
            self.last_obs[off..off + len].copy_from_slice(&r.last_obs);
            off += len;
            steps.extend(r.steps);
        }
        match failure {
            Some(e) => Err(e),
            None => Ok(steps),
        }
    }

    /// Resets every env (next episode of its seed); observations land in `self.obs`.
    pub fn reset(&mut self) -> Result<()> {
        self.send(|_, _| Cmd::Reset)?;
        self.gather("an env returned no observation on reset")
            .map(|_| ())
    }

    /// Puts every env back into episode `episode` after `actions` from its start (see
    /// `Env::restore`), one entry per env in env order.
    pub fn restore(&mut self, states: &[(u64, Vec<usize>)]) -> Result<()> {
        if states.len() != self.n {
            return Err(Error::Invalid(format!(
                "VecEnv::restore: {} states for {} envs",
                states.len(),
                self.n
            )));
        }
        self.send(|start, count| Cmd::Restore(states[start..start + count].to_vec()))?;
        self.gather("this environment cannot be restored from a checkpoint")
            .map(|_| ())
    }

    /// One action per env, in env order.
    pub fn step(&mut self, actions: &[usize]) -> Result<Vec<EnvStep>> {
        if actions.len() != self.n {
            return Err(Error::Invalid(format!(
                "VecEnv::step: {} actions for {} envs",
                actions.len(),
                self.n
            )));
        }
        if let Some(a) = actions.iter().find(|&&a| a >= self.num_actions) {
            return Err(Error::Invalid(format!(
                "VecEnv::step: action {a} is outside 0..{}",
                self.num_actions
            )));
        }
        self.send(|start, count| Cmd::Step(actions[start..start + count].to_vec()))?;
        self.gather("an env returned no observation on a step")
    }
}

impl Drop for VecEnv {
    fn drop(&mut self) {
        for w in &mut self.workers {
            let _ = w.tx.send(Cmd::Quit);
            if let Some(h) = w.handle.take() {
                let _ = h.join();
            }
        }
    }
}
