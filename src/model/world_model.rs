//! The world model and its loss (spec emerald.md §1–§6): one forward over a (B, T) batch,
//! the six loss terms, and one training step.

use super::cnn::{Decoder, Encoder};
use super::config::WmConfig;
use super::heads::{Head, Previous};
use super::maskgit::MaskGit;
use super::tssm::{ActionMixer, LatentProjection, Memory, TemporalTransformer};
use crate::engine::Gpu;
use crate::engine::ops::{self, KlGrad};
use crate::engine::optim::AdamConfig;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};
use crate::nn::{Dropout, ParamBuilder, Params};

/// Loss weights and constants of spec §6 (`paper()` values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LossConfig {
    pub rec_scale: f32,
    pub dyn_scale: f32,
    pub rep_scale: f32,
    pub mask_scale: f32,
    pub free_nats: f32,
    /// Tokens summed before the free-nats clip (spec §6 [?]): 1 token, G (a position) or the
    /// whole frame.
    pub tokens_per_clip: usize,
    pub unimix: f32,
}

impl LossConfig {
    pub fn paper(cfg: &WmConfig) -> LossConfig {
        LossConfig {
            rec_scale: cfg.rec_scale,
            dyn_scale: 0.5,
            rep_scale: 0.1,
            mask_scale: cfg.mask_scale,
            free_nats: 1.0,
            tokens_per_clip: match cfg.free_nats_tokens {
                0 => cfg.groups,
                k => k,
            },
            unimix: 0.01,
        }
    }
}

/// A training batch, every tensor (B, T, …): images in [−0.5, 0.5] (B, T, H, W, 3), one-hot
/// actions (the action that produced each state), rewards, continues (1 − done), is_first.
pub struct Batch {
    pub obs: Tensor,
    pub actions: Tensor,
    pub rewards: Tensor,
    pub continues: Tensor,
    pub is_first: Tensor,
}

/// What the actor-critic needs from a world-model step, detached: the posterior states and
/// the attention keys/values over the segment (with its memory) to build imagination caches.
pub struct Posterior {
    /// (B, T, grid², G, K) one-hot samples.
    pub z: Tensor,
    /// (B, T, W).
    pub h: Tensor,
    /// Keys/values (B, Th + T, W) per block and flags (B, Th + T).
    pub kv: Memory,
}

/// The model state of N acting environments after a step: the posterior latent z_t
/// (N, grid², G, K), h_t (N, W) and the attention memory (≤ context entries).
pub struct ActState {
    pub z: Tensor,
    pub h: Tensor,
    pub memory: Memory,
}

/// The scalar losses of one step (read back once).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Losses {
    pub total: f32,
    pub rec: f32,
    pub rew: f32,
    pub con: f32,
    pub dyn_: f32,
    pub rep: f32,
    pub mask: f32,
    /// Not a loss: the reward head's mean absolute error |E[r̂_t] − r_t| over the batch, in
    /// reward units (a diagnostic; the reward loss is a log-likelihood over 255 bins).
    pub rew_err: f32,
}

/// One forward pass of the world-model losses (`losses_full`).
pub struct WmForward {
    pub total: Tensor,
    /// rec, rew, con, dyn, rep, mask.
    pub parts: [Tensor; 6],
    /// The reward head's mean |E[r̂] − r| over the batch (1), detached.
    pub reward_error: Tensor,
    pub memory: Memory,
    pub posterior: Posterior,
}

pub struct WorldModel {
    pub cfg: WmConfig,
    pub loss: LossConfig,
    pub params: Params,
    pub(crate) encoder: Encoder,
    pub(crate) decoder: Decoder,
    pub(crate) proj: LatentProjection,
    pub(crate) mixer: ActionMixer,
    pub(crate) transformer: TemporalTransformer,
    pub(crate) maskgit: MaskGit,
    pub(crate) reward: Head,
    pub(crate) cont: Head,
    init_deter: String,
}

impl WorldModel {
    /// (dotted name, element count) of every parameter of `cfg`, without a device.
    pub fn listing(cfg: &WmConfig) -> Result<Vec<(String, usize)>> {
        cfg.validate().map_err(Error::Invalid)?;
        let mut pb = ParamBuilder::new(0);
        Self::declare(&mut pb, cfg);
        Ok(pb.listing())
    }

    #[allow(clippy::type_complexity)]
    fn declare(
        pb: &mut ParamBuilder,
        cfg: &WmConfig,
    ) -> (
        Encoder,
        Decoder,
        LatentProjection,
        ActionMixer,
        TemporalTransformer,
        MaskGit,
        String,
        Head,
        Head,
    ) {
        let encoder = Encoder::new(pb, cfg);
        let decoder = Decoder::new(pb, cfg);
        let proj = pb.scope("tssm", |pb| LatentProjection::new(pb, "proj", cfg));
        let mixer = pb.scope("tssm", |pb| ActionMixer::new(pb, cfg));
        let transformer = pb.scope("tssm", |pb| TemporalTransformer::new(pb, cfg));
        let maskgit = pb.scope("tssm", |pb| MaskGit::new(pb, cfg));
        let init_deter = pb.declare("tssm.initial", &[cfg.width], crate::nn::Init::Zeros);
        let reward = Head::new(pb, "reward", cfg, cfg.bins, true, cfg.reward_prev);
        let cont = Head::new(pb, "continue", cfg, 1, false, false);
        (
            encoder,
            decoder,
            proj,
            mixer,
            transformer,
            maskgit,
            init_deter,
            reward,
            cont,
        )
    }

    pub fn new(gpu: &Gpu, cfg: WmConfig, seed: u64) -> Result<WorldModel> {
        cfg.validate().map_err(Error::Invalid)?;
        let mut pb = ParamBuilder::new(seed);
        let (encoder, decoder, proj, mixer, transformer, maskgit, init_deter, reward, cont) =
            Self::declare(&mut pb, &cfg);
        let params = pb.finish(gpu, "world model")?;
        Ok(WorldModel {
            loss: LossConfig::paper(&cfg),
            cfg,
            params,
            encoder,
            decoder,
            proj,
            mixer,
            transformer,
            maskgit,
            reward,
            cont,
            init_deter,
        })
    }

    /// Starts the reward and continue heads at the marginals of `rewards` and `continues`
    /// (the replay after the prefill; `head_init = "prefill"`): the reward head's output bias
    /// becomes the log of the rewards' twohot histogram over the 255 bins (mixed with 1 %
    /// uniform so no bin is impossible), the continue head's the logit of the mean continue.
    /// With the paper's zero-initialised 255-bin output a head must first move its logits
    /// ~6 nats to express that marginal; the fastest way Adam finds is to make the head's
    /// input (h, shared with the whole model) the same for every sample, which erases the
    /// action from h (BENCHMARKS.md, learning tasks, second session).
    pub fn init_head_biases(&self, rewards: &[f32], continues: &[f32]) -> Result<()> {
        if rewards.is_empty() || continues.is_empty() {
            return Err(Error::Invalid(
                "head initialisation from the prefill: the replay holds no steps yet".into(),
            ));
        }
        let bins = self.cfg.bins;
        let mut hist = vec![0f64; bins];
        for &r in rewards {
            for (h, t) in hist.iter_mut().zip(crate::cpu::twohot(r as f64)) {
                *h += t;
            }
        }
        let n = rewards.len() as f64;
        let logp: Vec<f32> = hist
            .iter()
            .map(|&c| (0.99 * c / n + 0.01 / bins as f64).ln() as f32)
            .collect();
        self.reward.set_output_bias(&self.params, &logp)?;
        let mean = continues.iter().map(|&c| c as f64).sum::<f64>() / continues.len() as f64;
        let mean = mean.clamp(1e-3, 1.0 - 1e-3);
        self.cont
            .set_output_bias(&self.params, &[(mean / (1.0 - mean)).ln() as f32])
    }

    /// The learned initial latent: mode(dynamics(latent(w))), (1, grid², G, K), detached.
    fn initial_stoch(&self) -> Result<Tensor> {
        let p = &self.params;
        let w = p.get(&self.init_deter)?.reshape(&[1, self.cfg.width])?;
        let logits = self.maskgit.dynamics(p, &self.maskgit.latent(p, &w)?)?;
        Ok(ops::categorical_mode(&logits)?.detach())
    }

    /// The reward head's expected reward E[r̂] at states z (N, grid², G, K), h (N, W) → (N);
    /// `prev`, the step before each state, is read with `reward_prev` (and needed then).
    pub fn predicted_reward(
        &self,
        z: &Tensor,
        h: &Tensor,
        prev: Option<Previous<'_>>,
    ) -> Result<Tensor> {
        ops::twohot_mean(&self.reward.forward(&self.params, z, h, prev)?)
    }

    /// The decoder's frame at states z (N, grid², G, K), h (N, W) → (N, 64, 64, 3) in
    /// [−0.5, 0.5] (what `dream` draws).
    pub fn reconstruct(&self, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        self.decoder.forward(&self.params, z, h)
    }

    /// The continue head's logit at states z, h → (N, 1) (continue ⇔ logit > 0).
    pub fn continue_logit(&self, z: &Tensor, h: &Tensor) -> Result<Tensor> {
        self.cont.forward(&self.params, z, h, None)
    }

    /// The losses of a batch on the open tape; `step` keys every random draw.
    pub fn losses(
        &self,
        batch: &Batch,
        memory: Option<&Memory>,
        seed: u64,
        step: u64,
    ) -> Result<(Tensor, [Tensor; 6], Memory)> {
        let f = self.losses_full(batch, memory, seed, step)?;
        Ok((f.total, f.parts, f.memory))
    }

    /// As `losses`, also returning the detached posterior for the actor-critic and the
    /// reward head's error.
    pub fn losses_full(
        &self,
        batch: &Batch,
        memory: Option<&Memory>,
        seed: u64,
        step: u64,
    ) -> Result<WmForward> {
        let cfg = &self.cfg;
        let p = &self.params;
        let s = batch.obs.shape();
        if s.len() != 5 || s[2] != cfg.image || s[3] != cfg.image || s[4] != 3 {
            return Err(Error::Shape(format!(
                "world model: observations {s:?} must be (B, T, {0}, {0}, 3)",
                cfg.image
            )));
        }
        let (b, t) = (s[0], s[1]);
        let n = b * t;
        let g2 = cfg.grid * cfg.grid;
        let drop = Dropout {
            p: cfg.dropout,
            seed,
            stream: step.wrapping_mul(1024),
        };
        let stream = |tag: u64| crate::engine::rng::stream_id(step, tag as u32);
        // Posterior z_t from the encoder.
        let obs = batch.obs.reshape(&[n, cfg.image, cfg.image, 3])?;
        let post_logits = self.encoder.forward(p, &obs)?; // (N, g², G, K)
        let z = ops::categorical_sample(&post_logits, self.loss.unimix, seed, stream(1))?;
        // Inputs z_{t−1}, a (reset to the initial latent and 0 at is_first).
        let z5 = z.reshape(&[b, t, g2, cfg.groups, cfg.classes])?;
        let init = self
            .initial_stoch()?
            .reshape(&[1, 1, g2, cfg.groups, cfg.classes])?;
        // Position 0's input: the previous segment's last latent when a memory hands one
        // over (TBTT), else the initial latent.
        let first_prev = match memory.and_then(|m| m.last_z.as_ref()) {
            Some(lz) => lz.reshape(&[b, 1, g2, cfg.groups, cfg.classes])?,
            None => ops::broadcast_to(&init, &[b, 1, g2, cfg.groups, cfg.classes])?,
        };
        let prev = if t > 1 {
            ops::concat(&[&first_prev, &ops::slice(&z5, 1, 0, t - 1)?], 1)?
        } else {
            first_prev
        };
        let first = batch.is_first.reshape(&[b, t, 1, 1, 1])?;
        let prev = ops::where_select(&first, &ops::broadcast_to(&init, prev.shape())?, &prev)?;
        let keep = batch.is_first.affine(-1.0, 1.0)?.reshape(&[b, t, 1])?;
        let actions = batch.actions.mul(&keep)?;
        let e = self
            .proj
            .forward(p, &prev.reshape(&[n, g2, cfg.groups, cfg.classes])?)?
            .reshape(&[b, t, cfg.width])?;
        let x = self.mixer.forward(p, &e, &actions)?;
        let (h, mut new_memory, full_kv) =
            self.transformer
                .forward_full(p, &x, &batch.is_first, memory, false, drop)?;
        new_memory.last_z = Some(
            ops::slice(&z5, 1, t - 1, 1)?
                .reshape(&[b, g2, cfg.groups, cfg.classes])?
                .detach(),
        );
        let posterior = Posterior {
            z: z5.detach(),
            h: h.detach(),
            kv: full_kv,
        };
        let h = h.reshape(&[n, cfg.width])?;
        // Heads.
        let rec = self.decoder.forward(p, &z, &h)?;
        let l_rec = ops::squared_error(&rec, &obs, 1.0 / n as f32)?;
        // The previous step as the transformer took it in (z_{t−1} and a_{t−1}, reset at
        // is_first), for a reward head that reads it.
        let prev_z = prev.reshape(&[n, g2, cfg.groups, cfg.classes])?;
        let prev_a = actions.reshape(&[n, cfg.actions])?;
        let previous = Previous {
            z: &prev_z,
            action: &prev_a,
        };
        let rew = self.reward.forward(p, &z, &h, Some(previous))?;
        let rewards = batch.rewards.reshape(&[n])?;
        let l_rew = ops::mean_all(&ops::symlog_twohot_loss(&rew, &rewards)?)?;
        let reward_error = z.gpu().no_grad(|| {
            let e = ops::twohot_mean(&rew.detach())?.sub(&rewards)?;
            ops::mean_all(&e.abs()?)
        })?;
        let con = self.cont.forward(p, &z, &h, None)?;
        let l_con = ops::mean_all(&ops::bernoulli_nll(
            &con,
            &batch.continues.reshape(&[n, 1])?,
        )?)?;
        // Prior (direct head) for L_dyn and L_rep.
        let c = self.maskgit.latent(p, &h)?;
        let prior = self.maskgit.dynamics(p, &c)?;
        let (post, tok) = (
            post_logits.reshape(&[n, g2 * cfg.groups, cfg.classes])?,
            self.loss.tokens_per_clip,
        );
        let prior_t = prior.reshape(&[n, g2 * cfg.groups, cfg.classes])?;
        let l_dyn = ops::kl_loss(
            &post,
            &prior_t,
            None,
            self.loss.unimix,
            KlGrad::B,
            self.loss.free_nats,
            tok,
        )?;
        let l_rep = ops::kl_loss(
            &post,
            &prior_t,
            None,
            self.loss.unimix,
            KlGrad::A,
            self.loss.free_nats,
            tok,
        )?;
        // MaskGIT: mask tokens of the sampled classes, predict them.
        let tokens_n = cfg.tokens();
        let mask = ops::maskgit_train_mask(z.gpu(), n, tokens_n, seed, stream(2))?; // (N, tokens)
        let classes = ops::argmax(&z.detach())?.reshape(&[n, tokens_n])?;
        let mask_tok = z.gpu().full(&[1, 1], self.maskgit.mask_token() as f32)?;
        let tokens =
            ops::where_select(&mask, &mask_tok, &classes)?.reshape(&[n, g2, cfg.groups])?;
        let pred =
            self.maskgit
                .predict(p, &tokens, &c, drop)?
                .reshape(&[n, tokens_n, cfg.classes])?;
        let l_mask = ops::kl_loss(
            &post,
            &pred,
            Some(&mask),
            self.loss.unimix,
            KlGrad::B,
            self.loss.free_nats,
            tokens_n,
        )?;
        // The paper's weight 1 costs no dispatch.
        let rec_term = if self.loss.rec_scale == 1.0 {
            l_rec.clone()
        } else {
            l_rec.mul_scalar(self.loss.rec_scale)?
        };
        let total = rec_term
            .add(&l_rew)?
            .add(&l_con)?
            .add(&l_dyn.mul_scalar(self.loss.dyn_scale)?)?
            .add(&l_rep.mul_scalar(self.loss.rep_scale)?)?
            .add(&l_mask.mul_scalar(self.loss.mask_scale)?)?;
        Ok(WmForward {
            total,
            parts: [l_rec, l_rew, l_con, l_dyn, l_rep, l_mask],
            reward_error,
            memory: new_memory,
            posterior,
        })
    }

    /// One acting step for N environments (spec §4.4, TWISTER's `env_step`): obs (N, H, W, 3)
    /// in [−0.5, 0.5]; `prev` the previous step's state (None at the first call); `action`
    /// (N, actions) the action that led to `obs`; `first` (N) 1 where an episode starts.
    /// Input mix(z_{t−1}, a_{t−1}) (the initial latent and 0 at `first`), one step of the
    /// temporal transformer over the memory (flags hide the previous episode; dropout off),
    /// the posterior z_t sampled from the encoder. No tape.
    pub fn observe_step(
        &self,
        obs: &Tensor,
        prev: Option<&ActState>,
        action: &Tensor,
        first: &Tensor,
        seed: u64,
        stream: u64,
    ) -> Result<ActState> {
        let cfg = &self.cfg;
        let p = &self.params;
        let n = obs.shape()[0];
        let g2 = cfg.grid * cfg.grid;
        let gpu = obs.gpu().clone();
        gpu.no_grad(|| {
            let init = self.initial_stoch()?; // (1, g², G, K)
            let f4 = first.reshape(&[n, 1, 1, 1])?;
            let prev_z = match prev {
                Some(s) => ops::where_select(&f4, &init, &s.z)?,
                None => ops::broadcast_to(&init, &[n, g2, cfg.groups, cfg.classes])?,
            };
            let keep = first.affine(-1.0, 1.0)?.reshape(&[n, 1])?;
            let a = action.mul(&keep)?;
            let x = self
                .mixer
                .forward_latent(p, &self.proj, &prev_z, &a)?
                .reshape(&[n, 1, cfg.width])?;
            let (h, memory) = self.transformer.forward(
                p,
                &x,
                &first.reshape(&[n, 1])?,
                prev.map(|s| &s.memory),
                false,
                Dropout::OFF,
            )?;
            let logits = self.encoder.forward(p, obs)?;
            let z = ops::categorical_sample(&logits, self.loss.unimix, seed, stream)?;
            Ok(ActState {
                z,
                h: h.reshape(&[n, cfg.width])?,
                memory,
            })
        })
    }

    /// One training step: forward, backward, Adam. Returns the losses (one readback) and the
    /// memory for the next segment.
    pub fn train_step(
        &mut self,
        batch: &Batch,
        memory: Option<&Memory>,
        adam: &AdamConfig,
        seed: u64,
        step: u64,
    ) -> Result<(Losses, Memory)> {
        let (l, m, _) = self.train_step_full(batch, memory, adam, seed, step)?;
        Ok((l, m))
    }

    /// As `train_step`, also returning the detached posterior for the actor-critic.
    pub fn train_step_full(
        &mut self,
        batch: &Batch,
        memory: Option<&Memory>,
        adam: &AdamConfig,
        seed: u64,
        step: u64,
    ) -> Result<(Losses, Memory, Posterior)> {
        let gpu = batch.obs.gpu().clone();
        let tape = gpu.tape()?;
        let WmForward {
            total,
            parts,
            reward_error,
            memory,
            posterior,
        } = self.losses_full(batch, memory, seed, step)?;
        tape.backward(&total)?;
        self.params.group.adam_step(adam)?;
        let all = ops::concat(
            &[
                &total.detach(),
                &parts[0].detach(),
                &parts[1].detach(),
                &parts[2].detach(),
                &parts[3].detach(),
                &parts[4].detach(),
                &parts[5].detach(),
                &reward_error,
            ],
            0,
        )?;
        let v = all.to_vec()?;
        Ok((
            Losses {
                total: v[0],
                rec: v[1],
                rew: v[2],
                con: v[3],
                dyn_: v[4],
                rep: v[5],
                mask: v[6],
                rew_err: v[7],
            },
            memory,
            posterior,
        ))
    }

    /// The world model's listing plus the actor (17-way policy) and critic (255-bin value)
    /// of spec §7.1, declared with the same head layout: the paper's 30 M counts the agent.
    pub fn agent_listing(cfg: &WmConfig) -> Result<Vec<(String, usize)>> {
        let mut pb = ParamBuilder::new(0);
        Self::declare(&mut pb, cfg);
        Head::new(&mut pb, "actor", cfg, cfg.actions, false, false);
        Head::new(&mut pb, "critic", cfg, cfg.bins, true, false);
        Ok(pb.listing())
    }

    /// Parameter counts by component: the first part of the dotted name (two parts under
    /// `tssm.`), in declaration order, and the total.
    pub fn component_counts(listing: &[(String, usize)]) -> (Vec<(String, usize)>, usize) {
        let mut out: Vec<(String, usize)> = Vec::new();
        for (name, n) in listing {
            let parts: Vec<&str> = name.split('.').collect();
            let comp = if parts[0] == "tssm" && parts.len() > 2 {
                format!("{}.{}", parts[0], parts[1])
            } else {
                parts[0].to_string()
            };
            match out.iter_mut().find(|(c, _)| *c == comp) {
                Some(e) => e.1 += n,
                None => out.push((comp, *n)),
            }
        }
        let total = out.iter().map(|(_, n)| n).sum();
        (out, total)
    }

    /// (dotted name, element count) of every parameter.
    pub fn parameter_counts(&self) -> Vec<(String, usize)> {
        self.params
            .group
            .params()
            .iter()
            .map(|t| (t.name().to_string(), t.numel()))
            .collect()
    }
}
