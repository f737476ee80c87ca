//! `emerald-wgpu dream`: what the world model sees and imagines. One episode played by the
//! agent: `context` real frames observed and reconstructed, then the world model's
//! open-loop continuation for the next `horizon` frames under the actions the agent
//! actually took, decoded, beside the real frames that followed; drawn as a grid of 16
//! frames a row (real above, model below; the hand-over marked in red).

use super::acting::{FRAME, frames_tensor, make_envs, observe, policy_actions};
use super::config::TrainConfig;
use crate::agent::Agent;
use crate::engine::{Tensor, ops, rng};
use crate::envs::EnvMaker;
use crate::error::{Error, Result};
use crate::model::{Batch, Memory};
use crate::nn::Dropout;
use std::path::Path;

/// (N, 64, 64, 3) in [−0.5, 0.5] → N frames of bytes.
pub(crate) fn to_bytes(t: &Tensor) -> Result<Vec<u8>> {
    Ok(t.to_vec()?
        .iter()
        .map(|&v| ((v + 0.5) * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect())
}

/// `action` of `actions` as a one-hot (1, actions) on the device.
pub(crate) fn one_hot_action(
    g: &crate::engine::Gpu,
    actions: usize,
    action: usize,
) -> Result<Tensor> {
    let mut a = vec![0.0f32; actions];
    a[action] = 1.0;
    g.upload("action", &[1, actions], &a)
}

/// One open-loop step of the world model for one start (`dream`, `play --dream`): from the
/// latent `z` (1, g², G, K) on show and the transformer's `memory`, the one-hot `action`
/// (1, actions: `one_hot_action`) mixed in, one transformer step, MaskGIT's decode of the
/// next latent (random stream `stream(s, kind)` for its refinement step s), no dropout. No
/// tape: call it under `no_grad`. Returns (z′, h′ (1, W), the memory with this step).
pub(crate) fn open_loop_step(
    agent: &Agent,
    cfg: &TrainConfig,
    z: &Tensor,
    memory: &Memory,
    action: &Tensor,
    seed: u64,
    stream: impl Fn(usize, u32) -> u64,
) -> Result<(Tensor, Tensor, Memory)> {
    let wm = &agent.wm;
    let (p, c) = (&wm.params, &wm.cfg);
    let g = z.gpu();
    let x = wm
        .mixer
        .forward_latent(p, &wm.proj, z, &action.reshape(&[1, c.actions])?)?
        .reshape(&[1, 1, c.width])?;
    let off = Dropout {
        p: 0.0,
        seed,
        stream: 0,
    };
    let (hn, mem) = wm
        .transformer
        .forward(p, &x, &g.zeros(&[1, 1])?, Some(memory), true, off)?;
    let hn = hn.reshape(&[1, c.width])?;
    let lat = wm.maskgit.latent(p, &hn)?;
    let (_, zn) = wm.maskgit.decode(
        p,
        &lat,
        cfg.agent.mask_steps,
        cfg.agent.unimix,
        seed,
        stream,
    )?;
    Ok((zn, hn, mem))
}

/// Plays, observes, imagines and writes the picture; returns (real frames, dreamed frames).
pub fn dream(
    agent: &Agent,
    cfg: &TrainConfig,
    seed: u64,
    context: usize,
    horizon: usize,
    out: &Path,
    maker: &EnvMaker,
) -> Result<(usize, usize)> {
    let d = dream_frames(agent, cfg, seed, context, horizon, maker)?;
    write_grid(out, &d.real, &d.model, d.frames, d.context)?;
    Ok((d.frames, d.frames - d.context))
}

/// One dream's frames: real (the episode) and the model's (reconstructed for the first
/// `context`, imagined after), `frames` of each as 64×64 RGB bytes.
pub struct DreamFrames {
    pub real: Vec<u8>,
    pub model: Vec<u8>,
    pub frames: usize,
    pub context: usize,
}

impl DreamFrames {
    /// The dream as an animation, real (left) beside the model (right), 8 frames a second.
    pub fn save_gif(&self, path: &Path) -> Result<()> {
        use super::video::{FRAME_BYTES, Gif, dream_frame, dream_frame_size};
        let (w, h) = dream_frame_size();
        let mut g = Gif::create(path, w, h, 12)?;
        for t in 0..self.frames {
            let r = t * FRAME_BYTES..(t + 1) * FRAME_BYTES;
            g.push(&dream_frame(
                &self.real[r.clone()],
                &self.model[r],
                t,
                self.context,
            ))?;
        }
        g.finish().map(drop)
    }
}

/// Plays one episode with the agent, observes `context` frames and imagines the rest of
/// up to `horizon` under the actions taken.
pub fn dream_frames(
    agent: &Agent,
    cfg: &TrainConfig,
    seed: u64,
    context: usize,
    horizon: usize,
    maker: &EnvMaker,
) -> Result<DreamFrames> {
    if context == 0 || horizon == 0 {
        return Err(Error::Invalid(
            "dream: --context and --horizon must be at least 1".into(),
        ));
    }
    let wm = &agent.wm;
    let g = wm.params.group.params()[0].gpu().clone();
    let a_n = cfg.wm.actions;
    let mut env = make_envs(maker, cfg, seed, 1)?;
    env.reset()?;
    // Play: frames[i] and the action that led to it (0 for the first).
    let (mut frames, mut led) = (Vec::new(), Vec::new());
    let mut state = None;
    let mut prev = 0usize;
    for step in 0..context + horizon {
        frames.extend_from_slice(&env.obs);
        led.push(prev);
        let st = observe(
            agent,
            &env.obs,
            &[prev as u8],
            &[step == 0],
            state.as_ref(),
            seed,
            rng::stream_id(step as u64, 0x0D01),
        )?;
        prev = policy_actions(
            agent,
            &st,
            cfg.agent.unimix,
            seed,
            rng::stream_id(step as u64, 0x0D02),
        )?[0];
        state = Some(st);
        if env.step(&[prev])?[0].done {
            break;
        }
    }
    let total = frames.len() / FRAME;
    if total <= context {
        return Err(Error::Invalid(format!(
            "dream: the episode ended after {total} frames, not more than --context {context}; try another --seed"
        )));
    }
    let dreamed = total - context;
    let p = &wm.params;
    let c = &cfg.wm;
    let g2 = c.grid * c.grid;
    let (recon, imagined) = g.no_grad(|| -> Result<(Tensor, Vec<Tensor>)> {
        let mut hot = vec![0.0f32; context * a_n];
        for (i, &a) in led[..context].iter().enumerate() {
            hot[i * a_n + a] = 1.0;
        }
        let mut first = vec![0.0f32; context];
        first[0] = 1.0;
        let batch = Batch {
            obs: frames_tensor(&g, &frames[..context * FRAME], &[1, context])?,
            actions: g.upload("actions", &[1, context, a_n], &hot)?,
            rewards: g.zeros(&[1, context])?,
            continues: g.full(&[1, context], 1.0)?,
            is_first: g.upload("is_first", &[1, context], &first)?,
        };
        let f = wm.losses_full(&batch, None, seed, 0)?;
        let (memory, post) = (f.memory, f.posterior);
        let z = post.z.reshape(&[context, g2, c.groups, c.classes])?;
        let h = post.h.reshape(&[context, c.width])?;
        let recon = wm.decoder.forward(p, &z, &h)?;
        let mut z = ops::slice(&z, 0, context - 1, 1)?;
        let mut mem = memory;
        let mut out = Vec::new();
        for k in 0..dreamed {
            let a = one_hot_action(z.gpu(), c.actions, led[context + k])?;
            let (zn, hn, m) = open_loop_step(agent, cfg, &z, &mem, &a, seed, |s, kind| {
                rng::stream_id(k as u64, 0x0D10 + 2 * s as u32 + kind)
            })?;
            out.push(wm.decoder.forward(p, &zn, &hn)?);
            (z, mem) = (zn, m);
        }
        Ok((recon, out))
    })?;
    let mut bottom = to_bytes(&recon)?;
    for t in &imagined {
        bottom.extend(to_bytes(t)?);
    }
    frames.truncate(total * FRAME);
    Ok(DreamFrames {
        real: frames,
        model: bottom,
        frames: total,
        context,
    })
}

/// Frames per row of the grid, the gap between them and the label column's width.
const PER_ROW: usize = 16;
const GAP: usize = 2;
const LABELS: usize = 84;
const TITLE: usize = 22;
/// One block of the grid: frame numbers, the real row, the model's row, a gap.
const HEADER: usize = 13;
const BLOCK: usize = HEADER + 2 * (64 + GAP) + 8;

/// The grid's size in pixels for `n` frames: (1142, 22 + 155 per 16 frames).
pub fn grid_size(n: usize) -> (usize, usize) {
    (
        LABELS + PER_ROW * (64 + GAP) + GAP,
        TITLE + n.div_ceil(PER_ROW) * BLOCK,
    )
}

/// The picture: `n` frames, 16 a row; in each block the real frames (top) and the model's
/// (bottom: reconstructed before frame `split`, imagined from it), labelled, the hand-over
/// marked by a red line and the imagined frames by a red bar.
pub fn write_grid(path: &Path, real: &[u8], model: &[u8], n: usize, split: usize) -> Result<()> {
    use super::picture::{Anchor, Picture, TextSize};
    const RED: [u8; 3] = [210, 40, 40];
    const INK: [u8; 3] = [40, 40, 40];
    const GREY: [u8; 3] = [130, 130, 130];
    let (w, h) = grid_size(n);
    let mut pic = Picture::new(w, h, [255, 255, 255]);
    pic.text(
        8,
        5,
        &format!(
            "dream: {split} real frames observed, then {} imagined open-loop under the actions taken (red)",
            n - split
        ),
        INK,
        Anchor::Left,
        TextSize::Large,
    );
    let cell_x = |k: usize| (LABELS + GAP + k * (64 + GAP)) as i64;
    for b in 0..n.div_ceil(PER_ROW) {
        let top = (TITLE + b * BLOCK) as i64;
        let rows = [top + HEADER as i64, top + (HEADER + 64 + GAP) as i64];
        let first = b * PER_ROW;
        let last = (first + PER_ROW).min(n);
        let model_label = if last <= split {
            "reconstructed"
        } else if first >= split {
            "imagined"
        } else {
            "model"
        };
        pic.text(6, rows[0] + 27, "real", INK, Anchor::Left, TextSize::Small);
        pic.text(
            6,
            rows[1] + 27,
            model_label,
            INK,
            Anchor::Left,
            TextSize::Small,
        );
        for f in first..last {
            let k = f - first;
            // Frame numbers every 4 frames, the hand-over's in red (and room left for it).
            if f == split {
                let t = format!("t={f}: imagination ->");
                pic.text(cell_x(k), top + 1, &t, RED, Anchor::Left, TextSize::Small);
            } else if f % 4 == 0 && !(f > split && f - split < 2) {
                let t = format!("t={f}");
                pic.text(cell_x(k), top + 1, &t, GREY, Anchor::Left, TextSize::Small);
            }
            for (row, src) in [real, model].iter().enumerate() {
                let s = f * 64 * 64 * 3;
                pic.blit(
                    cell_x(k) as usize,
                    rows[row] as usize,
                    64,
                    64,
                    &src[s..s + 64 * 64 * 3],
                );
            }
            if f >= split {
                pic.rect(cell_x(k), rows[1] + 64, 64, GAP as u32, RED);
            }
            if f == split {
                let x = cell_x(k) - GAP as i64;
                pic.rect(x, rows[0] - 2, GAP as u32, (2 * (64 + GAP) + 2) as u32, RED);
            }
        }
    }
    pic.save_png(path)
}
