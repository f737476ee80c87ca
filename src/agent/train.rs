//! The full agent training step (spec §7.3–§7.4): the world-model step, then imagination
//! from its posterior, the actor and critic losses and updates, then the slow critic's EMA.

use super::actor_critic::ActorCritic;
use super::config::AgentConfig;
use super::imagination::{Starts, imagine, start_chunks, starts};
use crate::engine::Gpu;
use crate::engine::ops::{self, ReturnConfig, TWOHOT_BINS};
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};
use crate::model::{Batch, Losses, Memory, Previous, WmConfig, WorldModel};

/// The actor-critic losses of one imagination, on the open tape, with their diagnostics.
pub struct ImaginedLosses {
    /// −mean w_k [ln π(a_k|s_k)·sg(adv_k) + η·H(π(s_k))] over starts and k < H.
    pub actor: Tensor,
    /// mean w_k [−ln p_v(R_k|s_k) − slow_reg·ln p_v(v_slow(s_k)|s_k)].
    pub critic: Tensor,
    /// Means over starts and k < H (detached): policy entropy, λ-return, imagined reward
    /// r_{k+1}; and the return scale S after this batch's update.
    pub entropy: Tensor,
    pub ret: Tensor,
    pub reward: Tensor,
    pub scale: Tensor,
    /// Diagnostics over starts and k < H (detached): the normalised advantage's mean and
    /// mean square, and the critic's mean |v(s_k) − R_k| against its λ-return targets.
    pub adv_mean: Tensor,
    pub adv_sq: Tensor,
    pub critic_error: Tensor,
}

/// What one agent step reports (one readback).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentReport {
    pub wm: Losses,
    pub actor: f32,
    pub critic: f32,
    pub entropy: f32,
    pub ret: f32,
    pub reward: f32,
    pub scale: f32,
    /// The normalised advantage (R − v)/S: mean and standard deviation over starts and k.
    pub adv_mean: f32,
    pub adv_sd: f32,
    /// The critic's mean |v(s_k) − R_k| against its λ-return targets (before its update).
    pub critic_error: f32,
    /// Global gradient norms (before clipping) of the world model, actor and critic; a
    /// non-finite one means Adam skipped that group's update.
    pub grad_norms: [f32; 3],
    /// False while the actor and critic wait for the world model (`actor_wait`): their
    /// figures above are then NaN, not measured.
    pub actor_trained: bool,
}

pub struct Agent {
    pub wm: WorldModel,
    pub ac: ActorCritic,
    pub cfg: AgentConfig,
}

/// Stacks per-step tensors (n, …) along a new axis 1 → (n, steps, …).
fn stack(xs: &[Tensor]) -> Result<Tensor> {
    let views = xs
        .iter()
        .map(|x| {
            let mut s = x.shape().to_vec();
            s.insert(1, 1);
            x.reshape(&s)
        })
        .collect::<Result<Vec<_>>>()?;
    let refs: Vec<&Tensor> = views.iter().collect();
    ops::concat(&refs, 1)
}

impl Agent {
    pub fn new(gpu: &Gpu, wm_cfg: WmConfig, cfg: AgentConfig, seed: u64) -> Result<Agent> {
        cfg.validate().map_err(Error::Invalid)?;
        let wm = WorldModel::new(gpu, wm_cfg, seed)?;
        let ac = ActorCritic::new(gpu, &wm.cfg, seed ^ 0xAC)?;
        Ok(Agent { wm, ac, cfg })
    }

    /// Imagines from `starts` and builds both losses on the open tape (spec §7.3). Updates
    /// the return-normalisation state (once per call).
    pub fn imagined_losses(&self, starts: &Starts, seed: u64, step: u64) -> Result<ImaginedLosses> {
        let cfg = &self.cfg;
        let (wm, ac) = (&self.wm, &self.ac);
        let gpu = starts.z.gpu().clone();
        let h_len = cfg.horizon;
        let rc = ReturnConfig {
            gamma: cfg.gamma,
            lambda: cfg.lambda,
        };
        struct Part {
            ret: Tensor,
            weight: Tensor,
            val: Tensor,
            rew: Tensor,
            slow: Tensor,
            value_logits: Tensor,
            policy_logits: Tensor,
            actions: Tensor,
        }
        let mut parts = Vec::new();
        for (ci, (s0, len)) in start_chunks(wm, starts.len()).into_iter().enumerate() {
            let st = starts.slice(s0, len)?;
            let tr = imagine(wm, ac, &st, cfg, seed, step, ci)?;
            // Every head once over the whole trajectory, its H + 1 states as rows
            // (start-major: row i·(H + 1) + k), instead of once per imagined step: each
            // row's values are the per-step heads', in a ninth of the dispatches, and the
            // critic's backward is one pass instead of H (issue 33).
            let rows = len * (h_len + 1);
            let a_n = wm.cfg.actions;
            let flat = |xs: &[Tensor]| -> Result<Tensor> {
                let t = stack(xs)?;
                let mut s = vec![rows];
                s.extend_from_slice(&t.shape()[2..]);
                t.reshape(&s)
            };
            let (z, h) = (flat(&tr.z)?, flat(&tr.h)?);
            let per_step = |t: Tensor| t.reshape(&[len, h_len + 1]);
            let logits = ac.value_logits(&z, &h)?; // (n·(H + 1), 255)
            let (rew, con, val) = gpu.no_grad(|| -> Result<_> {
                // The step before each state for a reward head that reads it: (z_{k−1},
                // a_{k−1}), zero before the start (whose reward no return uses).
                let prev = if wm.cfg.reward_prev {
                    let zero_z = gpu.zeros(tr.z[0].shape())?;
                    let zero_a = gpu.zeros(&[len, a_n])?;
                    let mut zs = vec![zero_z];
                    zs.extend(tr.z[..h_len].iter().cloned());
                    let mut acts = vec![zero_a];
                    acts.extend(tr.actions.iter().cloned());
                    Some((flat(&zs)?, flat(&acts)?))
                } else {
                    None
                };
                let previous = prev.as_ref().map(|(z, action)| Previous { z, action });
                Ok((
                    per_step(wm.predicted_reward(&z, &h, previous)?)?,
                    per_step(wm.continue_logit(&z, &h)?)?,
                    per_step(ops::twohot_mean(&logits.detach())?)?,
                ))
            })?; // (n, H + 1)
            let first_h = |t: Tensor| ops::slice(&t, 1, 0, h_len);
            // The actor's logits on the tape, every state at once (the rollout sampled
            // from the same logits off the tape), less the last state's.
            let policy_logits =
                first_h(ac.policy_logits(&z, &h)?.reshape(&[len, h_len + 1, a_n])?)?; // (n, H, A)
            let slow = first_h(per_step(ac.slow_value(&z, &h)?)?)?; // (n, H)
            let value_logits = first_h(logits.reshape(&[len, h_len + 1, TWOHOT_BINS])?)?; // (n, H, 255)
            let (ret, weight) = ops::lambda_returns(&rew, &con, &st.cont0, &val, rc)?; // (n, H)
            parts.push(Part {
                ret,
                weight,
                val,
                rew,
                slow,
                value_logits,
                policy_logits,
                actions: stack(&tr.actions)?,
            });
        }
        let all_ret = {
            let r: Vec<&Tensor> = parts.iter().map(|p| &p.ret).collect();
            ops::concat(&r, 0)?
        };
        ops::return_norm(
            &all_ret,
            &ac.retnorm,
            cfg.retnorm_quantiles,
            cfg.retnorm_rate,
            cfg.retnorm_limit,
        )?;
        let scale = ops::slice(&ac.retnorm, 0, 2, 1)?;
        let count = (starts.len() * h_len) as f32;
        let (mut actor, mut critic, mut ent, mut rsum) = (None, None, None, None);
        let (mut asum, mut asq, mut cerr) = (None, None, None);
        let add = |acc: Option<Tensor>, x: Tensor| -> Result<Option<Tensor>> {
            Ok(Some(match acc {
                None => x,
                Some(a) => a.add(&x)?,
            }))
        };
        for p in &parts {
            let n = p.ret.shape()[0];
            let v = ops::slice(&p.val, 1, 0, h_len)?;
            // R − v once: the advantage (over S) and the critic's error both use it.
            let (adv, a1, a2, ce) = gpu.no_grad(|| -> Result<_> {
                let d = p.ret.sub(&v)?;
                let adv = d.div(&scale)?;
                let (a1, a2) = (ops::sum_all(&adv)?, ops::sum_all(&adv.square()?)?);
                Ok((adv, a1, a2, ops::sum_all(&d.abs()?)?))
            })?;
            asum = add(asum, a1)?;
            asq = add(asq, a2)?;
            cerr = add(cerr, ce)?;
            let logp = ops::categorical_log_prob(&p.policy_logits, &p.actions, cfg.unimix)?;
            let entropy = ops::categorical_entropy(&p.policy_logits, cfg.unimix)?; // (n, H)
            let obj = logp.mul(&adv)?.add(&entropy.mul_scalar(cfg.entropy)?)?;
            actor = add(actor, ops::sum_all(&obj.mul(&p.weight)?)?)?;
            let fit = ops::symlog_twohot_loss(&p.value_logits, &p.ret)?.add(
                &ops::symlog_twohot_loss(&p.value_logits, &p.slow)?.mul_scalar(cfg.slow_reg)?,
            )?;
            critic = add(critic, ops::sum_all(&fit.mul(&p.weight)?)?)?;
            ent = add(ent, ops::sum_all(&entropy.detach())?)?;
            rsum = add(rsum, ops::sum_all(&p.ret)?)?;
            debug_assert_eq!(p.weight.shape(), [n, h_len]);
        }
        let missing = || Error::Invalid("imagination: no starts".into());
        let rew_all = {
            let r: Vec<Tensor> = parts
                .iter()
                .map(|p| ops::slice(&p.rew, 1, 1, h_len))
                .collect::<Result<_>>()?;
            let refs: Vec<&Tensor> = r.iter().collect();
            ops::mean_all(&ops::concat(&refs, 0)?)?
        };
        Ok(ImaginedLosses {
            actor: actor.ok_or_else(missing)?.mul_scalar(-1.0 / count)?,
            critic: critic.ok_or_else(missing)?.mul_scalar(1.0 / count)?,
            entropy: ent.ok_or_else(missing)?.mul_scalar(1.0 / count)?,
            ret: rsum.ok_or_else(missing)?.mul_scalar(1.0 / count)?,
            reward: rew_all,
            scale,
            adv_mean: asum.ok_or_else(missing)?.mul_scalar(1.0 / count)?,
            adv_sq: asq.ok_or_else(missing)?.mul_scalar(1.0 / count)?,
            critic_error: cerr.ok_or_else(missing)?.mul_scalar(1.0 / count)?,
        })
    }

    /// One agent training step: world model (forward, backward, Adam), then imagination
    /// from its detached posterior with the updated world model, the actor and critic
    /// updates, and the slow critic's EMA. One readback of the reported scalars.
    pub fn train_step(
        &mut self,
        batch: &Batch,
        memory: Option<&Memory>,
        seed: u64,
        step: u64,
    ) -> Result<(AgentReport, Memory)> {
        let cfg = self.cfg;
        let (wm_losses, memory, post) =
            self.wm
                .train_step_full(batch, memory, &cfg.wm_adam, seed, step)?;
        if step < cfg.actor_wait {
            let wm_norm = self.wm.params.group.grad_norm().to_vec()?[0];
            return Ok((AgentReport::world_model_only(wm_losses, wm_norm), memory));
        }
        let st = starts(&post, &batch.continues, self.wm.cfg.context, cfg.img_stride)?;
        drop(post);
        let report = self.actor_critic_step(&st, wm_losses, seed, step)?;
        Ok((report, memory))
    }

    /// The actor-critic half of `train_step` (spec §7.3): imagination from `starts` in the
    /// world model as it is (nothing flows into it), the actor and critic losses, their
    /// Adam steps and the slow critic's EMA; `wm` is the world-model step's report, passed
    /// through. The learning tests train an actor on a frozen model with it (issue 34).
    pub fn actor_critic_step(
        &mut self,
        starts: &Starts,
        wm: Losses,
        seed: u64,
        step: u64,
    ) -> Result<AgentReport> {
        let cfg = self.cfg;
        let gpu = starts.z.gpu().clone();
        let tape = gpu.tape()?;
        let l = self.imagined_losses(starts, seed, step)?;
        let actor_params = self.ac.actor_params.group.params().to_vec();
        let critic_params = self.ac.critic_params.group.params().to_vec();
        tape.backward_groups(&[
            (&l.actor, Some(&actor_params)),
            (&l.critic, Some(&critic_params)),
        ])?;
        // Gradients the imagination left in the world model (none flow there) stay zero.
        self.ac.actor_params.group.adam_step(&cfg.actor_adam)?;
        self.ac.critic_params.group.adam_step(&cfg.critic_adam)?;
        self.ac.update_slow(cfg.slow_rate)?;
        let all = ops::concat(
            &[
                &l.actor.detach(),
                &l.critic.detach(),
                &l.entropy.detach(),
                &l.ret.detach(),
                &l.reward.detach(),
                &l.scale,
                &l.adv_mean,
                &l.adv_sq,
                &l.critic_error,
                self.wm.params.group.grad_norm(),
                self.ac.actor_params.group.grad_norm(),
                self.ac.critic_params.group.grad_norm(),
            ],
            0,
        )?;
        let v = all.to_vec()?;
        Ok(AgentReport {
            wm,
            actor: v[0],
            critic: v[1],
            entropy: v[2],
            ret: v[3],
            reward: v[4],
            scale: v[5],
            adv_mean: v[6],
            adv_sd: (v[7] - v[6] * v[6]).max(0.0).sqrt(),
            critic_error: v[8],
            grad_norms: [v[9], v[10], v[11]],
            actor_trained: true,
        })
    }
}

impl AgentReport {
    /// An update that trained the world model alone (`actor_wait`).
    fn world_model_only(wm: Losses, wm_grad_norm: f32) -> AgentReport {
        let none = f32::NAN;
        AgentReport {
            wm,
            actor: none,
            critic: none,
            entropy: none,
            ret: none,
            reward: none,
            scale: none,
            adv_mean: none,
            adv_sd: none,
            critic_error: none,
            grad_norms: [wm_grad_norm, none, none],
            actor_trained: false,
        }
    }
}
