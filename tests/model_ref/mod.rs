//! The CPU restatement of the model's modules (`model/*.rs`) in f64 from `src/cpu/` ops,
//! shared by the world-model and agent reference tests. Parameters are read by their dotted
//! names; each function mirrors one module's forward.
#![allow(dead_code)]

use emerald_wgpu::Gpu;
use emerald_wgpu::cpu::{self, CpuTensor};
use emerald_wgpu::engine::ops::{self, BinaryOp, UnaryOp};
use emerald_wgpu::model::{Batch, WmConfig};
use std::collections::HashMap;

pub fn gpu() -> Option<Gpu> {
    match Gpu::from_arg(None) {
        Ok(g) => Some(g),
        Err(e) if std::env::var("CI").is_ok_and(|v| v == "true") => panic!("CI=true: {e}"),
        Err(e) => {
            eprintln!("SKIPPED: no GPU adapter ({e})");
            None
        }
    }
}

pub type P = HashMap<String, CpuTensor>;

pub fn add(a: &CpuTensor, b: &CpuTensor) -> CpuTensor {
    cpu::binary(a, b, BinaryOp::Add)
}
pub fn silu(x: &CpuTensor) -> CpuTensor {
    cpu::unary(x, UnaryOp::Silu)
}
pub fn reshape(x: &CpuTensor, s: &[usize]) -> CpuTensor {
    CpuTensor::new(s, x.data.clone())
}
pub fn linear(p: &P, name: &str, x: &CpuTensor) -> CpuTensor {
    let w = &p[&format!("{name}.weight")];
    let lead: Vec<usize> = x.shape[..x.shape.len() - 1].to_vec();
    let rows: usize = lead.iter().product();
    let y = cpu::matmul(&reshape(x, &[rows, w.shape[0]]), w, false, false);
    let y = match p.get(&format!("{name}.bias")) {
        Some(b) => add(&y, b),
        None => y,
    };
    let mut s = lead;
    s.push(w.shape[1]);
    reshape(&y, &s)
}
pub fn ln(p: &P, name: &str, x: &CpuTensor, eps: f64) -> CpuTensor {
    cpu::layer_norm(
        x,
        &p[&format!("{name}.weight")],
        &p[&format!("{name}.bias")],
        eps,
    )
}
pub fn conv(p: &P, name: &str, x: &CpuTensor, k: usize, s: usize, pad: usize) -> CpuTensor {
    cpu::conv2d(
        x,
        &p[&format!("{name}.weight")],
        p.get(&format!("{name}.bias")),
        k,
        s,
        [pad; 4],
    )
}
pub fn res(p: &P, name: &str, x: &CpuTensor) -> CpuTensor {
    let h = conv(
        p,
        &format!("{name}.conv1"),
        &silu(&ln(p, &format!("{name}.norm1"), x, 1e-3)),
        3,
        1,
        1,
    );
    let h = conv(
        p,
        &format!("{name}.conv2"),
        &silu(&ln(p, &format!("{name}.norm2"), &h, 1e-3)),
        3,
        1,
        1,
    );
    add(x, &h)
}
pub fn unimix(l: &CpuTensor) -> CpuTensor {
    let s = cpu::softmax(l, false);
    let k = *l.shape.last().unwrap() as f64;
    CpuTensor::new(
        &l.shape,
        s.data.iter().map(|v| 0.99 * v + 0.01 / k).collect(),
    )
}
pub fn proj(p: &P, name: &str, cfg: &WmConfig, z: &CpuTensor) -> CpuTensor {
    let n = z.shape[0];
    let zz = reshape(z, &[n, cfg.grid, cfg.grid, cfg.latent_channels()]);
    let h = silu(&ln(
        p,
        &format!("{name}.norm"),
        &conv(p, &format!("{name}.conv"), &zz, 1, 1, 0),
        1e-3,
    ));
    linear(
        p,
        &format!("{name}.linear"),
        &reshape(&h, &[n, cfg.grid * cfg.grid * cfg.proj_channels]),
    )
}
pub fn kl_loss(
    post: &CpuTensor,
    prior: &CpuTensor,
    mask: Option<&CpuTensor>,
    per: usize,
    free: f64,
) -> f64 {
    let kl = cpu::categorical_kl(post, prior, mask, 0.01);
    let sums: Vec<f64> = kl
        .data
        .chunks(per)
        .map(|c| c.iter().sum::<f64>().max(free))
        .collect();
    sums.iter().sum::<f64>() / sums.len() as f64
}
pub fn head(p: &P, name: &str, cfg: &WmConfig, z: &CpuTensor, h: &CpuTensor) -> CpuTensor {
    let e = proj(p, &format!("{name}.proj"), cfg, z);
    let mut x = cpu::concat(&[&e, h], 1);
    for i in 0..cfg.head_layers {
        x = silu(&ln(
            p,
            &format!("{name}.mlp.{i}.norm"),
            &linear(p, &format!("{name}.mlp.{i}.linear"), &x),
            1e-3,
        ));
    }
    linear(p, &format!("{name}.out"), &x)
}

/// The MaskGIT latent decoder: h (N, W) → c (N, grid², Wm).
pub fn latent(p: &P, cfg: &WmConfig, hh: &CpuTensor) -> CpuTensor {
    let m = hh.shape[0];
    let x = silu(&ln(
        p,
        "tssm.maskgit.latent.norm",
        &linear(p, "tssm.maskgit.latent.linear", hh),
        1e-3,
    ));
    linear(
        p,
        "tssm.maskgit.latent.conv",
        &reshape(&x, &[m, cfg.grid * cfg.grid, cfg.proj_channels]),
    )
}

/// The MaskGIT predictor: tokens (N, grid², G) of classes or MASK, c (N, grid², Wm) →
/// logits (N, grid², G·K), no dropout.
pub fn maskgit_predict(p: &P, cfg: &WmConfig, tok: &CpuTensor, c: &CpuTensor) -> CpuTensor {
    let (n, g2) = (tok.shape[0], cfg.grid * cfg.grid);
    let emb = cpu::embedding(&p["tssm.maskgit.tokens.weight"], tok);
    let emb = reshape(&emb, &[n, g2, cfg.groups * cfg.token_embed]);
    let mut xm = add(
        &linear(p, "tssm.maskgit.input", &cpu::concat(&[&emb, c], 2)),
        &p["tssm.maskgit.positions"],
    );
    for i in 0..cfg.mask_blocks {
        let nm = |s: &str| format!("tssm.maskgit.block{i}.{s}");
        let q = linear(p, &nm("attn.query"), &xm);
        let kk = linear(p, &nm("attn.key"), &xm);
        let vv = linear(p, &nm("attn.value"), &xm);
        let o = linear(
            p,
            &nm("attn.output"),
            &cpu::multi_head_attention(&q, &kk, &vv, cfg.mask_heads),
        );
        let yy = ln(p, &nm("norm1"), &add(&xm, &o), 1e-6);
        let f = linear(
            p,
            &nm("ffn.1"),
            &cpu::unary(&linear(p, &nm("ffn.0"), &yy), UnaryOp::Relu),
        );
        xm = ln(p, &nm("norm2"), &add(&yy, &f), 1e-6);
    }
    linear(p, "tssm.maskgit.output", &xm)
}

/// The action mixer: e (…, W), a (…, A) → (…, W).
pub fn mixer(p: &P, e: &CpuTensor, a: &CpuTensor) -> CpuTensor {
    let axis = e.shape.len() - 1;
    let mx = cpu::concat(&[e, a], axis);
    let mx = silu(&ln(
        p,
        "tssm.mixer.norm1",
        &linear(p, "tssm.mixer.linear1", &mx),
        1e-3,
    ));
    ln(
        p,
        "tssm.mixer.norm2",
        &linear(p, "tssm.mixer.linear2", &mx),
        1e-3,
    )
}

/// Per block keys and values (B, Th, W) of a memory.
pub type CpuMemory = Vec<(CpuTensor, CpuTensor)>;

/// The temporal transformer over x (B, T, W) with an optional memory (its keys/values per
/// block and the flags (B, Th + T) of memory and segment), no dropout → (out, every block's
/// keys/values over memory and segment).
pub fn transformer(
    p: &P,
    cfg: &WmConfig,
    x: &CpuTensor,
    memory: Option<&CpuMemory>,
    flags: &CpuTensor,
    shifted: bool,
) -> (CpuTensor, CpuMemory) {
    let s = flags.shape[1];
    let table = CpuTensor::from_f32(&[s, cfg.width], &ops::sinusoid_table(s, cfg.width));
    let mut x2 = x.clone();
    let mut full = Vec::new();
    for i in 0..cfg.blocks {
        let nm = |s: &str| format!("tssm.transformer.block{i}.{s}");
        let q = linear(p, &nm("attn.query"), &x2);
        let mut kk = linear(p, &nm("attn.key"), &x2);
        let mut vv = linear(p, &nm("attn.value"), &x2);
        if let Some(m) = memory {
            kk = cpu::concat(&[&m[i].0, &kk], 1);
            vv = cpu::concat(&[&m[i].1, &vv], 1);
        }
        let pos = linear(p, &nm("attn.pos"), &table);
        let (att, _) = cpu::rel_pos_attention(
            &q,
            &kk,
            &vv,
            &pos,
            &p[&nm("attn.u")],
            &p[&nm("attn.v")],
            flags,
            cfg.heads,
            cfg.context,
            shifted,
            0.0,
            [0, 0],
        );
        let o = linear(p, &nm("attn.output"), &att);
        let y = ln(p, &nm("norm1"), &add(&x2, &o), 1e-6);
        let f = linear(
            p,
            &nm("ffn.1"),
            &cpu::unary(&linear(p, &nm("ffn.0"), &y), UnaryOp::Relu),
        );
        x2 = ln(p, &nm("norm2"), &add(&y, &f), 1e-6);
        full.push((kk, vv));
    }
    (x2, full)
}

/// The last `keep` entries along axis 1.
pub fn last(x: &CpuTensor, keep: usize) -> CpuTensor {
    let len = x.shape[1];
    if len <= keep {
        return x.clone();
    }
    cpu::slice(x, 1, len - keep, keep)
}

/// MaskGIT decoding of spec §5 from c (N, grid², Wm) with `steps` passes (0: the dynamics
/// head), samples unimixed 1 %, `stream(s, kind)` as `MaskGit::decode` → one-hot (N, L, K).
pub fn maskgit_decode(
    p: &P,
    cfg: &WmConfig,
    c: &CpuTensor,
    steps: usize,
    seed: u64,
    stream: impl Fn(usize, u32) -> u64,
) -> CpuTensor {
    let n = c.shape[0];
    let (g2, k) = (cfg.grid * cfg.grid, cfg.classes);
    let l = g2 * cfg.groups;
    if steps == 0 {
        let logits = reshape(&linear(p, "tssm.maskgit.dynamics", c), &[n, l, k]);
        return cpu::categorical_sample(&logits, 0.01, seed, stream(0, 0));
    }
    let all = CpuTensor::new(&[n, g2, cfg.groups], vec![k as f64; n * l]);
    let mut logits = reshape(&maskgit_predict(p, cfg, &all, c), &[n, l, k]);
    let mut stoch = cpu::categorical_sample(&logits, 0.01, seed, stream(0, 0));
    let mut prev: Option<CpuTensor> = None;
    for (s, &count) in ops::maskgit_schedule(steps, l).iter().enumerate().skip(1) {
        let conf = cpu::maskgit_confidence(&logits, &stoch, prev.as_ref(), seed, stream(s, 1));
        let mask = cpu::maskgit_select(&conf, &vec![count; n]);
        let classes = cpu::argmax(&stoch);
        let tok = CpuTensor::new(
            &[n, g2, cfg.groups],
            classes
                .data
                .iter()
                .zip(&mask.data)
                .map(|(c, m)| if *m != 0.0 { k as f64 } else { *c })
                .collect(),
        );
        let pred = reshape(&maskgit_predict(p, cfg, &tok, c), &[n, l, k]);
        let fresh = cpu::categorical_sample(&pred, 0.01, seed, stream(s, 0));
        for t in 0..n * l {
            if mask.data[t] != 0.0 {
                logits.data[t * k..(t + 1) * k].copy_from_slice(&pred.data[t * k..(t + 1) * k]);
                stoch.data[t * k..(t + 1) * k].copy_from_slice(&fresh.data[t * k..(t + 1) * k]);
            }
        }
        prev = Some(mask);
    }
    stoch
}

/// Every parameter of a group, read back by name.
pub fn read_params(group: &emerald_wgpu::engine::optim::ParamGroup) -> P {
    group
        .params()
        .iter()
        .map(|t| {
            (
                t.name().to_string(),
                CpuTensor::from_f32(t.shape(), &t.to_vec().expect("read")),
            )
        })
        .collect()
}

/// A (B, T) batch with structured frames, actions cycling through the action set, a reward
/// every 5th step, a termination every `period`-th (continue 0) and episode starts at each
/// sequence's start and every `period`-th step.
pub fn batch(g: &Gpu, cfg: &WmConfig, b: usize, t: usize, period: usize) -> Batch {
    let side = cfg.image;
    let n = b * t;
    let ov: Vec<f32> = (0..n * side * side * 3)
        .map(|i| ((i * 7919 % 255) as f32) / 255.0 - 0.5)
        .collect();
    let av: Vec<f32> = (0..n).map(|i| (i * 7 % cfg.actions) as f32).collect();
    let rv: Vec<f32> = (0..n).map(|i| if i % 5 == 2 { 1.0 } else { 0.0 }).collect();
    let cv: Vec<f32> = (0..n)
        .map(|i| if i % period == period - 1 { 0.0 } else { 1.0 })
        .collect();
    let fv: Vec<f32> = (0..n)
        .map(|i| {
            if i % t == 0 || i % period == 0 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    Batch {
        obs: g.upload("obs", &[b, t, side, side, 3], &ov).expect("obs"),
        actions: ops::one_hot(&g.upload("a", &[b, t], &av).expect("a"), cfg.actions)
            .expect("actions"),
        rewards: g.upload("r", &[b, t], &rv).expect("r"),
        continues: g.upload("c", &[b, t], &cv).expect("c"),
        is_first: g.upload("f", &[b, t], &fv).expect("f"),
    }
}
