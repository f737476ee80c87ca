//! `emerald-wgpu play`: what the window shows, without the window. A [`Session`] is a
//! person playing an environment, a run's agent playing it, or a person acting inside the
//! run's world model; each step gives the frame on show and what the side panel prints.
//! The window itself (`cli/play.rs`) only maps keys to actions and draws [`screen::draw`].

pub mod keys;
pub mod screen;

use crate::agent::Agent;
use crate::engine::{Tensor, ops, rng};
use crate::envs::crafter::data;
use crate::envs::{EnvMaker, StepInfo, VecEnv};
use crate::error::{Error, Result};
use crate::model::{ActState, Previous};
use crate::trainer::TrainConfig;
use crate::trainer::acting::{FRAME, make_envs, mode_actions, observe, policy_actions};
use crate::trainer::dream::{one_hot_action, open_loop_step, to_bytes};
use std::time::Instant;

/// Who acts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// A person, on the environment.
    Human,
    /// The run's agent, on the environment (its sampled action, or its mode with `greedy`).
    Agent { greedy: bool },
    /// A person, inside the run's world model: every action is imagined, not played.
    Dream,
}

/// What the panel shows beside the frame.
#[derive(Debug, Clone, Default)]
pub struct Shown {
    /// 64×64 RGB bytes: the environment's frame, or the world model's decoded one.
    pub frame: Vec<u8>,
    /// Steps in this episode (or dream) so far.
    pub step: u64,
    pub episode: u64,
    /// The reward of the step that led here, and the episode's (or dream's) sum.
    pub reward: f64,
    pub ret: f64,
    /// The last step ended the episode (the frame is the next episode's first).
    pub done: bool,
    /// The environment's counters after the last step (Crafter: inventory, achievements).
    pub info: Option<StepInfo>,
    /// The action that led here, by name.
    pub last_action: Option<String>,
    /// Agent: the policy's probabilities at this frame and the critic's value.
    pub policy: Option<Vec<f32>>,
    pub value: Option<f32>,
    /// Dream: the reward and continuation probability the model predicts for this frame.
    pub predicted: Option<(f32, f32)>,
    /// Wall time of the last step (env, model and readbacks), milliseconds.
    pub step_ms: f64,
}

/// The model's state while dreaming: the latent on show and the transformer's memory.
struct DreamState {
    state: ActState,
    /// Imagined steps since the last real frame.
    k: u64,
}

pub struct Session {
    pub mode: Mode,
    pub bindings: Vec<keys::Binding>,
    /// The action a step takes when no key is held.
    pub idle_action: usize,
    spec: crate::envs::EnvSpec,
    env: VecEnv,
    agent: Option<(Agent, TrainConfig)>,
    /// Agent: its state at the frame on show (observed, not yet acted on).
    state: Option<ActState>,
    dream: Option<DreamState>,
    prev: usize,
    first: bool,
    seed: u64,
    /// Steps since the session began (the agent's random streams).
    t: u64,
    shown: Shown,
}

fn ms_since(t0: Instant) -> f64 {
    t0.elapsed().as_secs_f64() * 1e3
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

impl Session {
    /// A person on the environment `maker` makes (episodes of up to `length` steps).
    pub fn human(maker: &EnvMaker, seed: u64, length: Option<u64>) -> Result<Session> {
        let env = maker.make(seed, 1, length)?;
        Session::new(Mode::Human, maker, env, None, seed)
    }

    /// A run's agent on its environment, or a person inside its world model (`Mode::Dream`).
    pub fn with_agent(
        mode: Mode,
        agent: Agent,
        cfg: TrainConfig,
        maker: &EnvMaker,
        seed: u64,
    ) -> Result<Session> {
        if mode == Mode::Human {
            return Err(Error::Invalid(
                "play: a person on the environment needs no agent (Session::human)".into(),
            ));
        }
        let env = make_envs(maker, &cfg, seed, 1)?;
        Session::new(mode, maker, env, Some((agent, cfg)), seed)
    }

    fn new(
        mode: Mode,
        maker: &EnvMaker,
        env: VecEnv,
        agent: Option<(Agent, TrainConfig)>,
        seed: u64,
    ) -> Result<Session> {
        let (bindings, idle_action) = keys::bindings(&maker.spec, env.num_actions());
        let mut s = Session {
            mode,
            bindings,
            idle_action,
            spec: maker.spec,
            env,
            agent,
            state: None,
            dream: None,
            prev: 0,
            first: true,
            seed,
            t: 0,
            shown: Shown::default(),
        };
        s.env.reset()?;
        s.shown.episode = 0;
        s.start_episode()?;
        Ok(s)
    }

    pub fn shown(&self) -> &Shown {
        &self.shown
    }

    pub fn num_actions(&self) -> usize {
        self.env.num_actions()
    }

    pub fn env_name(&self) -> String {
        self.spec.name()
    }

    pub fn action_name(&self, a: usize) -> String {
        keys::action_name(&self.spec, &self.bindings, a)
    }

    /// The frame on show begins an episode: counters to zero, the agent's view of it.
    fn start_episode(&mut self) -> Result<()> {
        let t0 = Instant::now();
        self.prev = 0;
        self.first = true;
        self.state = None;
        self.dream = None;
        self.shown.frame = self.env.obs[..FRAME].to_vec();
        self.shown.step = 0;
        self.shown.reward = 0.0;
        self.shown.ret = 0.0;
        self.shown.info = None;
        self.shown.last_action = None;
        self.shown.predicted = None;
        match self.mode {
            Mode::Human => {}
            Mode::Agent { .. } => self.look()?,
            Mode::Dream => {
                let st = self.observe_real()?;
                self.dream = Some(DreamState { state: st, k: 0 });
            }
        }
        self.shown.step_ms = ms_since(t0);
        Ok(())
    }

    /// The world model's posterior at the real frame on show.
    fn observe_real(&mut self) -> Result<ActState> {
        let Some((agent, _)) = &self.agent else {
            return Err(Error::Invalid("play: this mode needs a run's agent".into()));
        };
        observe(
            agent,
            &self.env.obs[..FRAME],
            &[self.prev as u8],
            &[self.first],
            self.state.as_ref(),
            self.seed,
            rng::stream_id(self.t, 0x9A01),
        )
    }

    /// Agent mode: observes the frame on show and reads the policy and value there.
    fn look(&mut self) -> Result<()> {
        let st = self.observe_real()?;
        let Some((agent, _)) = &self.agent else {
            return Ok(());
        };
        let g = st.z.gpu().clone();
        let (probs, value) = g.no_grad(|| -> Result<(Tensor, Tensor)> {
            let logits = agent.ac.policy_logits(&st.z, &st.h)?;
            let value = ops::twohot_mean(&agent.ac.value_logits(&st.z, &st.h)?)?;
            Ok((ops::softmax(&logits)?, value))
        })?;
        self.shown.policy = Some(probs.to_vec()?);
        self.shown.value = value.to_vec()?.first().copied();
        self.state = Some(st);
        Ok(())
    }

    /// One step: `action` for a person (the idle action when `None`); the agent ignores it.
    pub fn step(&mut self, action: Option<usize>) -> Result<()> {
        let t0 = Instant::now();
        let a_n = self.env.num_actions();
        let action = match (self.mode, &self.agent, &self.state) {
            (Mode::Agent { greedy }, Some((agent, cfg)), Some(st)) => {
                let a = if greedy {
                    mode_actions(agent, st)?
                } else {
                    policy_actions(
                        agent,
                        st,
                        cfg.agent.unimix,
                        self.seed,
                        rng::stream_id(self.t, 0x9A02),
                    )?
                };
                a[0]
            }
            _ => action.unwrap_or(self.idle_action),
        };
        if action >= a_n {
            return Err(Error::Invalid(format!(
                "play: action {action} is not one of {}'s {a_n}",
                self.spec.name()
            )));
        }
        self.t += 1;
        if self.mode == Mode::Dream {
            self.imagine(action)?;
        } else {
            let s = self.env.step(&[action])?.remove(0);
            self.prev = action;
            self.first = false;
            if s.done {
                self.shown.episode += 1;
                let (ret, info) = (self.shown.ret + s.reward, s.info.clone());
                self.start_episode()?;
                // The panel keeps the ended episode's totals until the next step.
                self.shown.done = true;
                self.shown.ret = ret;
                self.shown.reward = s.reward;
                self.shown.info = Some(info);
            } else {
                self.shown.done = false;
                self.shown.frame = self.env.obs[..FRAME].to_vec();
                self.shown.step += 1;
                self.shown.reward = s.reward;
                self.shown.ret += s.reward;
                self.shown.info = Some(s.info);
                if matches!(self.mode, Mode::Agent { .. }) {
                    self.look()?;
                }
            }
        }
        self.shown.last_action = Some(self.action_name(action));
        self.shown.step_ms = ms_since(t0);
        Ok(())
    }

    /// Dream mode: one imagined step under `action` from the latent on show (the
    /// open-loop step of `dream`: transformer over the memory, MaskGIT's decode, the
    /// decoder; the reward and continuation heads on the new state).
    fn imagine(&mut self, action: usize) -> Result<()> {
        let (Some((agent, cfg)), Some(d)) = (&self.agent, &mut self.dream) else {
            return Err(Error::Invalid("play --dream needs a run's agent".into()));
        };
        let wm = &agent.wm;
        let p = &wm.params;
        let g = d.state.z.gpu().clone();
        let (state, frame, reward, cont) = g.no_grad(|| -> Result<_> {
            // The action once: mixed into the step and read by a reward head that reads
            // the previous step.
            let hot = one_hot_action(&g, wm.cfg.actions, action)?;
            let (zn, hn, memory) = open_loop_step(
                agent,
                cfg,
                &d.state.z,
                &d.state.memory,
                &hot,
                self.seed,
                |s, kind| rng::stream_id(d.k, 0x9A10 + 2 * s as u32 + kind),
            )?;
            let frame = wm.decoder.forward(p, &zn, &hn)?;
            let previous = Previous {
                z: &d.state.z,
                action: &hot,
            };
            let reward = wm.predicted_reward(&zn, &hn, Some(previous))?;
            let cont = wm.continue_logit(&zn, &hn)?;
            Ok((
                ActState {
                    z: zn,
                    h: hn,
                    memory,
                },
                frame,
                reward,
                cont,
            ))
        })?;
        let reward = reward.to_vec()?.first().copied().unwrap_or(0.0);
        let cont = sigmoid(cont.to_vec()?.first().copied().unwrap_or(0.0));
        d.state = state;
        d.k += 1;
        self.shown.frame = to_bytes(&frame)?;
        self.shown.step += 1;
        self.shown.reward = reward as f64;
        self.shown.ret += reward as f64;
        self.shown.predicted = Some((reward, cont));
        self.shown.done = false;
        Ok(())
    }

    /// A new episode on the environment; in a dream, back to a real frame (a fresh one).
    pub fn reset(&mut self) -> Result<()> {
        self.env.reset()?;
        self.shown.episode += 1;
        self.start_episode()
    }

    /// Crafter's inventory lines ("wood 3", …; zeros left out) and achievements unlocked.
    pub fn crafter_lines(info: &StepInfo) -> (Vec<String>, Vec<&'static str>) {
        let inv = data::ITEM_NAMES
            .iter()
            .zip(info.inventory)
            .filter(|(_, n)| *n > 0)
            .map(|(name, n)| format!("{name} {n}"))
            .collect();
        let ach = data::ACHIEVEMENT_NAMES
            .iter()
            .zip(info.achievements)
            .filter(|(_, n)| *n > 0)
            .map(|(name, _)| *name)
            .collect();
        (inv, ach)
    }

    pub fn is_crafter(&self) -> bool {
        self.spec.is_crafter()
    }

    /// A learning task (turn-based: one step per key press).
    pub fn is_task(&self) -> bool {
        self.spec.task().is_some()
    }
}
