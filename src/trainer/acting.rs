//! The acting step every user of the agent shares (the training loop, `eval`, `dream`):
//! environments, frames as tensors, one observation through the world model and the
//! policy's action.

use super::config::TrainConfig;
use crate::agent::Agent;
use crate::engine::{Gpu, Tensor, ops};
use crate::envs::{EnvMaker, VecEnv};
use crate::error::{Error, Result};
use crate::model::ActState;

/// Bytes of one 64×64×3 frame.
pub const FRAME: usize = 64 * 64 * 3;

/// The run's environments: env i plays seed `seed + i`.
pub fn make_envs(maker: &EnvMaker, cfg: &TrainConfig, seed: u64, n: usize) -> Result<VecEnv> {
    if maker.spec.name() != cfg.env {
        return Err(Error::Invalid(format!(
            "the run's environment is {}, the env maker's {}",
            cfg.env,
            maker.spec.name()
        )));
    }
    let envs = maker.make(seed, n, cfg.episode_limit())?;
    if envs.num_actions() != cfg.wm.actions {
        return Err(Error::Invalid(format!(
            "{} has {} actions, the world model {}",
            cfg.env,
            envs.num_actions(),
            cfg.wm.actions
        )));
    }
    Ok(envs)
}

/// Frames (n × 64×64×3 bytes) → (n, 64, 64, 3) in [−0.5, 0.5] (spec §1).
pub fn frames_tensor(g: &Gpu, bytes: &[u8], lead: &[usize]) -> Result<Tensor> {
    let v: Vec<f32> = bytes.iter().map(|&b| b as f32 / 255.0 - 0.5).collect();
    let mut shape = lead.to_vec();
    shape.extend_from_slice(&[64, 64, 3]);
    g.upload("frames", &shape, &v)
}

pub(crate) fn one_hot_host(idx: &[u8], k: usize) -> Vec<f32> {
    let mut v = vec![0.0; idx.len() * k];
    for (i, &a) in idx.iter().enumerate() {
        v[i * k + a as usize] = 1.0;
    }
    v
}

/// One acting observation for N envs: the frames on show, the action that led to each and
/// whether each starts an episode, through `WorldModel::observe_step` (latent sampled from
/// stream `stream`).
pub(crate) fn observe(
    agent: &Agent,
    frames: &[u8],
    prev: &[u8],
    first: &[bool],
    state: Option<&ActState>,
    seed: u64,
    stream: u64,
) -> Result<ActState> {
    let g = agent.wm.params.group.params()[0].gpu().clone();
    let (n, a_n) = (prev.len(), agent.wm.cfg.actions);
    let obs = frames_tensor(&g, frames, &[n])?;
    let action = g.upload("prev action", &[n, a_n], &one_hot_host(prev, a_n))?;
    let fl: Vec<f32> = first.iter().map(|&f| f as u8 as f32).collect();
    let fl = g.upload("is_first", &[n], &fl)?;
    agent
        .wm
        .observe_step(&obs, state, &action, &fl, seed, stream)
}

/// The actor's sampled action (unimixed by `mix`, stream `stream`) for each env of `state`:
/// one readback of N values.
pub(crate) fn policy_actions(
    agent: &Agent,
    state: &ActState,
    mix: f32,
    seed: u64,
    stream: u64,
) -> Result<Vec<usize>> {
    let a = state.z.gpu().no_grad(|| -> Result<Tensor> {
        let logits = agent.ac.policy_logits(&state.z, &state.h)?;
        ops::argmax(&ops::categorical_sample(&logits, mix, seed, stream)?)
    })?;
    Ok(a.to_vec()?.iter().map(|&x| x as usize).collect())
}

/// The policy's most likely action per env.
pub(crate) fn mode_actions(agent: &Agent, state: &ActState) -> Result<Vec<usize>> {
    let a = state.z.gpu().no_grad(|| -> Result<Tensor> {
        ops::argmax(&agent.ac.policy_logits(&state.z, &state.h)?)
    })?;
    Ok(a.to_vec()?.iter().map(|&x| x as usize).collect())
}
