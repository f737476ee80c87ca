//! Imagination (spec §7.2): from posterior states of a world-model batch, roll the world
//! model forward H steps in latent space under the actor, every start with its own attention
//! cache built from the observe pass's keys and values. Recorded on the GPU with no readback
//! and no per-start host work; starts are processed in chunks whose caches fit one binding.

use super::actor_critic::ActorCritic;
use super::config::AgentConfig;
use crate::engine::ops;
use crate::engine::rng;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};
use crate::model::{Memory, Posterior, WorldModel};
use crate::nn::BlockKv;

/// Imagination starts: latent, deterministic state, true continue and cache of each.
#[derive(Clone)]
pub struct Starts {
    /// (N, grid², G, K) one-hot.
    pub z: Tensor,
    /// (N, W).
    pub h: Tensor,
    /// (N): 1 − done of the start's real step (c_0 of the weights).
    pub cont0: Tensor,
    /// Per block keys/values (N, C, W) of the C positions up to the start, and their flags
    /// (N, C); windows reaching before the first key are zero-padded, a flag on the last pad
    /// hiding the padding.
    pub memory: Memory,
}

impl Starts {
    pub fn len(&self) -> usize {
        self.z.shape()[0]
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Starts `start..start + len` (views, no copy).
    pub fn slice(&self, start: usize, len: usize) -> Result<Starts> {
        let s = |t: &Tensor| ops::slice(t, 0, start, len);
        Ok(Starts {
            z: s(&self.z)?,
            h: s(&self.h)?,
            cont0: s(&self.cont0)?,
            memory: Memory {
                blocks: self
                    .memory
                    .blocks
                    .iter()
                    .map(|b| {
                        Ok(BlockKv {
                            k: s(&b.k)?,
                            v: s(&b.v)?,
                        })
                    })
                    .collect::<Result<_>>()?,
                flags: s(&self.memory.flags)?,
                last_z: None,
            },
        })
    }
}

/// The starts of a batch: every `stride`-th position t = 0, stride, … of each sequence.
/// `continues` (B, T) are the batch's 1 − done. Position t's cache holds the keys of the
/// memory-and-segment positions Th + t − C + 1 … Th + t (spec §7.2, as TWISTER's
/// `WorldModel.forward`), with the flags of those positions read under the attention's
/// `shifted` rule (a flag at p hides keys ≤ p), which is TWISTER's one-position shift.
pub fn starts(
    post: &Posterior,
    continues: &Tensor,
    context: usize,
    stride: usize,
) -> Result<Starts> {
    starts_from(post, continues, context, 0, stride)
}

/// The starts at positions t = `first`, `first` + stride, … < T of each sequence (`starts`
/// is `first` = 0), sequence-major. The learning tests start open-loop imagination at one
/// position of every held-out episode with it (`first` = that position, stride ≥ T − first).
pub fn starts_from(
    post: &Posterior,
    continues: &Tensor,
    context: usize,
    first: usize,
    stride: usize,
) -> Result<Starts> {
    let zs = post.z.shape().to_vec(); // (B, T, g², G, K)
    let (b, t) = (zs[0], zs[1]);
    if stride == 0 || continues.shape() != [b, t] || context == 0 || first >= t {
        return Err(Error::Shape(format!(
            "imagination starts: continues {:?} must be ({b}, {t}), stride and context ≥ 1, \
             the first start {first} < {t}",
            continues.shape()
        )));
    }
    let nt = (t - first).div_ceil(stride);
    let n = b * nt;
    let every = |x: &Tensor, row: usize| -> Result<Tensor> {
        // (B, T, row…) → (B·nt, row…) at t = first, first + stride, …
        ops::as_strided(x, &[b, nt, row], &[t * row, stride * row, 1], first * row)
    };
    let zrow: usize = zs[2..].iter().product();
    let mut zshape = vec![n];
    zshape.extend_from_slice(&zs[2..]);
    let z = every(&post.z, zrow)?.reshape(&zshape)?;
    let w = post.h.shape()[2];
    let h = every(&post.h, w)?.reshape(&[n, w])?;
    let cont0 = every(continues, 1)?.reshape(&[n])?;
    // Windows over [C − 1 zero rows, memory, segment]: padded row Th + t + i, i < C.
    let s = post.kv.flags.shape()[1];
    let th = s - t;
    let pad = context - 1;
    let gpu = z.gpu();
    let windows = |x: &Tensor| -> Result<Tensor> {
        let padded = if pad > 0 {
            ops::concat(&[&gpu.zeros(&[b, pad, w])?, x], 1)?
        } else {
            x.clone()
        };
        let rows = s + pad;
        ops::as_strided(
            &padded,
            &[b, nt, context, w],
            &[rows * w, stride * w, w, 1],
            (th + first) * w,
        )?
        .reshape(&[n, context, w])
    };
    let blocks = post
        .kv
        .blocks
        .iter()
        .map(|kv| {
            Ok(BlockKv {
                k: windows(&kv.k)?,
                v: windows(&kv.v)?,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let flags = if pad > 0 {
        let mut marks = vec![0f32; b * pad];
        for bi in 0..b {
            marks[bi * pad + pad - 1] = 1.0;
        }
        let marks = gpu.upload("pad flags", &[b, pad], &marks)?;
        ops::concat(&[&marks, &post.kv.flags], 1)?
    } else {
        post.kv.flags.clone()
    };
    let flags = ops::as_strided(&flags, &[b, nt, context], &[s + pad, stride, 1], th + first)?
        .reshape(&[n, context])?;
    Ok(Starts {
        z,
        h,
        cont0,
        memory: Memory {
            blocks,
            flags,
            last_z: None,
        },
    })
}

/// Start ranges whose largest per-start tensor (the C + 1 keys of one block, a one-hot
/// latent, the MaskGIT token embeddings) keeps every tensor within one binding.
pub fn start_chunks(wm: &WorldModel, starts: usize) -> Vec<(usize, usize)> {
    let cfg = &wm.cfg;
    let per = ((cfg.context + 1) * cfg.width)
        .max(cfg.grid * cfg.grid * cfg.groups * cfg.classes)
        .max(cfg.grid * cfg.grid * cfg.groups * cfg.token_embed)
        * 4;
    let limit = wm.params.group.params()[0].gpu().max_tensor_bytes().0 as usize;
    let most = (limit / per).max(1);
    let chunks = starts.div_ceil(most).max(1);
    let size = starts.div_ceil(chunks).max(1);
    (0..starts)
        .step_by(size)
        .map(|s| (s, size.min(starts - s)))
        .collect()
}

/// An imagined trajectory of n starts: H + 1 states and H actions.
pub struct Trajectory {
    /// z_k (n, grid², G, K) and h_k (n, W), k = 0..H (k = 0: the start).
    pub z: Vec<Tensor>,
    pub h: Vec<Tensor>,
    /// a_k (n, actions) one-hot, k = 0..H − 1, sampled from `policy_logits[k]`.
    pub actions: Vec<Tensor>,
    /// The actor's logits at s_k, k = 0..H − 1, off the tape (the actor's loss takes them
    /// again, on the tape, for the whole trajectory at once).
    pub policy_logits: Vec<Tensor>,
}

/// The random stream of imagination step k, chunk `chunk`, draw `purpose` (0: the action,
/// 1 + 2s: MaskGIT pass s's sample, 2 + 2s: its confidences).
pub fn imagine_stream(step: u64, chunk: usize, k: usize, purpose: u32) -> u64 {
    rng::stream_id(step, 0x8000 | ((k as u32 & 0x3ff) << 5) | (purpose & 0x1f))
        ^ ((chunk as u64) << 48)
}

/// One imagined step k: the action a_k from the actor's logits at s_k, and s_{k+1}.
pub struct ImaginedStep {
    pub k: usize,
    /// (n, actions), off the tape.
    pub policy_logits: Tensor,
    /// (n, actions) one-hot.
    pub action: Tensor,
    /// z_{k+1} (n, grid², G, K), h_{k+1} (n, W).
    pub z: Tensor,
    pub h: Tensor,
}

/// Rolls `starts` forward H steps (spec §7.2) and collects the trajectory.
pub fn imagine(
    wm: &WorldModel,
    ac: &ActorCritic,
    starts: &Starts,
    cfg: &AgentConfig,
    seed: u64,
    step: u64,
    chunk: usize,
) -> Result<Trajectory> {
    imagine_actions(wm, ac, starts, Actions::Sampled, cfg, seed, step, chunk)
}

/// Rolls `starts` forward H steps (spec §7.2), handing each step to `on_step`: a_k ~
/// π(sg(s_k)), e = mix(proj(z_k), a_k), one query step of the temporal transformer over the
/// cache (no dropout, the shifted flags), z_{k+1} = MaskGIT decoding of h_{k+1} with S passes,
/// the cache slid to its C entries. Only the actor's forward may be recorded (when a tape is
/// open); the world model runs without one. `chunk` keys the random streams of this group
/// of starts. The rollout is a half-precision scope (engine/half.rs): with the `tiled_f16`
/// matmul (GPUs with SHADER_F16) its unrecorded products take f16 operands, each weight
/// converted once per rollout; every other variant computes exactly as without it.
#[allow(clippy::too_many_arguments)]
pub fn imagine_with(
    wm: &WorldModel,
    ac: &ActorCritic,
    starts: &Starts,
    cfg: &AgentConfig,
    seed: u64,
    step: u64,
    chunk: usize,
    on_step: impl FnMut(ImaginedStep) -> Result<()>,
) -> Result<()> {
    rollout(
        wm,
        ac,
        starts,
        Actions::Sampled,
        cfg,
        seed,
        step,
        chunk,
        on_step,
    )
}

/// Where a rollout's actions come from.
#[derive(Clone, Copy)]
pub enum Actions<'a> {
    /// Drawn from the actor's policy (with unimix), as in training: `cfg.horizon` steps.
    Sampled,
    /// The actor's most likely action at each state, for `steps` steps.
    Greedy(usize),
    /// These one-hot actions, (n, actions) each, one per step: open loop, the world model's
    /// prediction of where a real action sequence leads.
    Given(&'a [Tensor]),
}

impl Actions<'_> {
    /// Steps a rollout takes: the horizon when sampled, else as many as asked or given.
    fn steps(&self, horizon: usize) -> usize {
        match self {
            Actions::Sampled => horizon,
            Actions::Greedy(n) => *n,
            Actions::Given(a) => a.len(),
        }
    }
}

/// `imagine` with the actions of `actions`. The learning tests hold a trained world model to
/// the real outcomes of real action sequences (`Given`) and measure what an actor does in
/// it (`Greedy`) with it; the trajectory's `policy_logits` are the actor's at each state.
#[allow(clippy::too_many_arguments)]
pub fn imagine_actions(
    wm: &WorldModel,
    ac: &ActorCritic,
    starts: &Starts,
    actions: Actions<'_>,
    cfg: &AgentConfig,
    seed: u64,
    step: u64,
    chunk: usize,
) -> Result<Trajectory> {
    let steps = actions.steps(cfg.horizon);
    let mut out = Trajectory {
        z: vec![starts.z.clone()],
        h: vec![starts.h.clone()],
        actions: Vec::with_capacity(steps),
        policy_logits: Vec::with_capacity(steps),
    };
    rollout(wm, ac, starts, actions, cfg, seed, step, chunk, |s| {
        out.policy_logits.push(s.policy_logits);
        out.actions.push(s.action);
        out.z.push(s.z);
        out.h.push(s.h);
        Ok(())
    })?;
    Ok(out)
}

/// `imagine_with`, the actions from `actions`.
#[allow(clippy::too_many_arguments)]
fn rollout(
    wm: &WorldModel,
    ac: &ActorCritic,
    starts: &Starts,
    actions: Actions<'_>,
    cfg: &AgentConfig,
    seed: u64,
    step: u64,
    chunk: usize,
    mut on_step: impl FnMut(ImaginedStep) -> Result<()>,
) -> Result<()> {
    let gpu = starts.z.gpu().clone();
    let n = starts.len();
    let a_n = wm.cfg.actions;
    if let Actions::Given(given) = actions
        && let Some(bad) = given.iter().find(|a| a.shape() != [n, a_n])
    {
        return Err(Error::Shape(format!(
            "open-loop imagination: an action tensor {:?} must be ({n}, {a_n}), one-hot",
            bad.shape()
        )));
    }
    let steps = actions.steps(cfg.horizon);
    gpu.clone().half_precision(|| -> Result<()> {
        let w = wm.cfg.width;
        let p = &wm.params;
        let no_flags = gpu.zeros(&[n, 1])?;
        // The cache as a ring: each step overwrites one row per block instead of
        // re-concatenating (n, C + 1, W) keys and values (BENCHMARKS.md, issue 14).
        let mut ring = gpu.no_grad(|| wm.transformer.ring_from(&starts.memory))?;
        let (mut z, mut h) = (starts.z.clone(), starts.h.clone());
        for k in 0..steps {
            let stream = |purpose: u32| imagine_stream(step, chunk, k, purpose);
            let (logits, nz, nh, action) = gpu.no_grad(|| -> Result<_> {
                // Off the tape too: the actor's loss recomputes its logits over the whole
                // trajectory at once (`Agent::imagined_losses`), one forward and one
                // backward instead of H. On CPU adapters the same values; under a GPU's
                // f16 products these sampling logits are the f16 ones.
                let logits = ac.policy_logits(&z, &h)?;
                let action = match actions {
                    Actions::Sampled => {
                        ops::categorical_sample(&logits, cfg.unimix, seed, stream(0))?
                    }
                    Actions::Greedy(_) => ops::categorical_mode(&logits)?,
                    Actions::Given(g) => g[k].clone(),
                };
                let x = wm
                    .mixer
                    .forward_latent(p, &wm.proj, &z, &action)?
                    .reshape(&[n, 1, w])?;
                let hn = wm
                    .transformer
                    .step_ring(p, &x, &no_flags, &mut ring, true)?;
                let hn = hn.reshape(&[n, w])?;
                let c = wm.maskgit.latent(p, &hn)?;
                let (_, zn) =
                    wm.maskgit
                        .decode(p, &c, cfg.mask_steps, cfg.unimix, seed, |s, kind| {
                            stream(1 + 2 * s as u32 + kind)
                        })?;
                Ok((logits, zn, hn, action))
            })?;
            on_step(ImaginedStep {
                k,
                policy_logits: logits,
                action,
                z: nz.clone(),
                h: nh.clone(),
            })?;
            (z, h) = (nz, nh);
        }
        Ok(())
    })
}
