//! The actor and critic of spec §7.1 on sg([z, h]): each a latent projection of z, concat
//! h, an MLP and an output layer (policy: 17 xavier-initialised logits, unimix 1 %; critic:
//! 255 zero-initialised symlog-twohot bins), each with its own optimizer, plus the slow
//! critic (an EMA copy of the critic, a regression target only).

use crate::engine::Gpu;
use crate::engine::ops;
use crate::engine::tensor::Tensor;
use crate::error::Result;
use crate::model::WmConfig;
use crate::model::heads::Head;
use crate::nn::{ParamBuilder, Params};

pub struct ActorCritic {
    actor: Head,
    critic: Head,
    pub actor_params: Params,
    pub critic_params: Params,
    /// Same names and layout as the critic's (the EMA pairs them chunk by chunk).
    pub slow_params: Params,
    /// Return normalisation state [P_lo, P_hi, S, lo, hi] (see `ops::return_norm`).
    pub retnorm: Tensor,
}

impl ActorCritic {
    /// (dotted name, element count) of the actor's and the critic's parameters.
    pub fn listing(cfg: &WmConfig) -> Vec<(String, usize)> {
        let mut pb = ParamBuilder::new(0);
        Head::new(&mut pb, "actor", cfg, cfg.actions, false, false);
        Head::new(&mut pb, "critic", cfg, cfg.bins, true, false);
        pb.listing()
    }

    pub fn new(gpu: &Gpu, cfg: &WmConfig, seed: u64) -> Result<ActorCritic> {
        let mut pa = ParamBuilder::new(seed);
        let actor = Head::new(&mut pa, "actor", cfg, cfg.actions, false, false);
        let mut pc = ParamBuilder::new(seed);
        let critic = Head::new(&mut pc, "critic", cfg, cfg.bins, true, false);
        // The same declarations under the same seed: the slow critic starts as a copy.
        let mut ps = ParamBuilder::new(seed);
        Head::new(&mut ps, "critic", cfg, cfg.bins, true, false);
        Ok(ActorCritic {
            actor,
            critic,
            actor_params: pa.finish(gpu, "actor")?,
            critic_params: pc.finish(gpu, "critic")?,
            slow_params: ps.finish(gpu, "slow critic")?,
            retnorm: gpu.zeros(&[5])?,
        })
    }

    /// z (N, grid², G, K), h (N, W) → policy logits (N, actions).
    pub fn policy_logits(&self, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        self.actor.forward(&self.actor_params, z, h, None)
    }

    /// → value logits (N, 255) of the online critic.
    pub fn value_logits(&self, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        self.critic.forward(&self.critic_params, z, h, None)
    }

    /// → the slow critic's prediction symexp(E[bin]) (N), no gradient.
    pub fn slow_value(&self, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        z.gpu()
            .no_grad(|| ops::twohot_mean(&self.critic.forward(&self.slow_params, z, h, None)?))
    }

    /// v_slow ← v_slow + rate·(v − v_slow).
    pub fn update_slow(&self, rate: f32) -> Result<()> {
        self.slow_params
            .group
            .ema_from(&self.critic_params.group, rate)
    }
}
