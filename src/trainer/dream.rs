//! `emerald-wgpu dream`: what the world model sees and imagines. One episode played by the
//! agent: `context` real frames observed (top row) and reconstructed (bottom row),
//! then the world model's open-loop continuation for the next `horizon` frames under the
//! actions the agent actually took, decoded (bottom row, after the red line), beside the
//! real frames that followed (top row).

use super::config::TrainConfig;
use super::run::{FRAME, frames_tensor, make_envs, observe, policy_actions};
use crate::agent::Agent;
use crate::engine::{Tensor, ops, rng};
use crate::envs::EnvMaker;
use crate::error::{Error, Result};
use crate::model::Batch;
use crate::nn::Dropout;
use std::path::Path;

/// (N, 64, 64, 3) in [−0.5, 0.5] → N frames of bytes.
fn to_bytes(t: &Tensor) -> Result<Vec<u8>> {
    Ok(t.to_vec()?
        .iter()
        .map(|&v| ((v + 0.5) * 255.0).round().clamp(0.0, 255.0) as u8)
        .collect())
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
        let (_, _, memory, post) = wm.losses_full(&batch, None, seed, 0)?;
        let z = post.z.reshape(&[context, g2, c.groups, c.classes])?;
        let h = post.h.reshape(&[context, c.width])?;
        let recon = wm.decoder.forward(p, &z, &h)?;
        let mut z = ops::slice(&z, 0, context - 1, 1)?;
        let mut mem = memory;
        let mut out = Vec::new();
        let off = Dropout {
            p: 0.0,
            seed,
            stream: 0,
        };
        let no_flags = g.zeros(&[1, 1])?;
        for k in 0..dreamed {
            let mut a = vec![0.0f32; a_n];
            a[led[context + k]] = 1.0;
            let a = g.upload("action", &[1, 1, a_n], &a)?;
            let e = wm.proj.forward(p, &z)?.reshape(&[1, 1, c.width])?;
            let x = wm.mixer.forward(p, &e, &a)?;
            let (hn, m) = wm
                .transformer
                .forward(p, &x, &no_flags, Some(&mem), true, off)?;
            let hn = hn.reshape(&[1, c.width])?;
            let lat = wm.maskgit.latent(p, &hn)?;
            let (_, zn) = wm.maskgit.decode(
                p,
                &lat,
                cfg.agent.mask_steps,
                cfg.agent.unimix,
                seed,
                |s, kind| rng::stream_id(k as u64, 0x0D10 + 2 * s as u32 + kind),
            )?;
            out.push(wm.decoder.forward(p, &zn, &hn)?);
            (z, mem) = (zn, m);
        }
        Ok((recon, out))
    })?;
    let mut bottom = to_bytes(&recon)?;
    for t in &imagined {
        bottom.extend(to_bytes(t)?);
    }
    write_strip(out, &frames, &bottom, total, context)?;
    Ok((total, dreamed))
}

/// Two rows of `n` 64×64 frames, 2-pixel gaps, a red line before frame `split`.
fn write_strip(path: &Path, top: &[u8], bottom: &[u8], n: usize, split: usize) -> Result<()> {
    let gap = 2;
    let w = n * (64 + gap) + gap;
    let h = 2 * (64 + gap) + gap;
    let mut img = vec![40u8; w * h * 3];
    for (row, src) in [top, bottom].iter().enumerate() {
        for f in 0..n {
            for y in 0..64 {
                for x in 0..64 {
                    let (px, py) = (gap + f * (64 + gap) + x, gap + row * (64 + gap) + y);
                    let s = (f * 64 * 64 + y * 64 + x) * 3;
                    let d = (py * w + px) * 3;
                    img[d..d + 3].copy_from_slice(&src[s..s + 3]);
                }
            }
        }
    }
    let lx = split * (64 + gap);
    for y in 0..h {
        for x in lx..lx + gap {
            let d = (y * w + x) * 3;
            img[d..d + 3].copy_from_slice(&[220, 40, 40]);
        }
    }
    let file = std::fs::File::create(path)
        .map_err(|e| Error::Invalid(format!("--out {}: {e}", path.display())))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut wr = enc
        .write_header()
        .map_err(|e| Error::Invalid(format!("writing {}: {e}", path.display())))?;
    wr.write_image_data(&img)
        .map_err(|e| Error::Invalid(format!("writing {}: {e}", path.display())))
}
