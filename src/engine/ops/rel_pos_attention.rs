//! Relative-position multi-head attention with a left context window, `is_first` masking and
//! a key/value cache (`shaders/rel_pos_attention.wgsl`; spec emerald.md §4.2–4.4), fused
//! forward and backward. The projections (W_q, W_k, W_v, W_o, and W_pos over the sinusoid
//! table) are ordinary matmuls around it.
//!
//! Two uses, one kernel: training over a (B, T) segment whose keys are the cached memory
//! (B, Th) followed by the segment (S = Th + T), gradient through the segment's inputs; and one
//! imagination query step for N caches at once (B = N, T = 1), no tape.

use super::same_gpu;
use crate::engine::gpu::groups_split;
use crate::engine::params::Params;
use crate::engine::rng;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// What the attention sees and how.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelAttention {
    pub heads: usize,
    /// Left context C: a query sees itself and the C keys before it (64 in the model).
    pub context: usize,
    /// Imagination's variant of the flags (spec §7.2): a flag at key f hides keys ≤ f
    /// (the query itself always stays visible); otherwise keys < f.
    pub shifted: bool,
    /// Dropout on the attention probabilities (0.1 in training, 0 when acting/imagining).
    pub dropout: f32,
    pub seed: u64,
    pub stream: u64,
}

/// Sinusoidal table of spec §4.2: row d (distance 0..n) holds sin/cos(d / 10000^(2m/dim)).
pub fn sinusoid_table(n: usize, dim: usize) -> Vec<f32> {
    let mut t = vec![0f32; n * dim];
    for d in 0..n {
        for m in 0..dim / 2 {
            let f = (d as f64) / 10000f64.powf(2.0 * m as f64 / dim as f64);
            t[d * dim + 2 * m] = f.sin() as f32;
            t[d * dim + 2 * m + 1] = f.cos() as f32;
        }
    }
    t
}

/// The uniform block of every attention kernel: dims (B, T, S, H, D, C), offsets of
/// q, k, v, pos, u, vb, then of the bounds, the output and the upstream gradient.
fn attn_params(
    dims: [usize; 6],
    ins: [usize; 6],
    offs: [usize; 3],
    key: [u32; 2],
    drop: f32,
    ring: usize,
) -> Params {
    let mut p = Params::new();
    for x in dims.into_iter().chain(ins).chain(offs) {
        p = p.u(x);
    }
    p.u(key[0] as usize)
        .u(key[1] as usize)
        .f(1.0 / (dims[4] as f32).sqrt())
        .f(drop)
        .u(ring)
}

/// Softmax attention of q (B, T, H·D) over k, v (B, S, H·D) with relative positions `pos`
/// (S, H·D, row d = distance d), biases u, vb (H·D), and key flags (B, S) (1 where an episode
/// starts). Returns (B, T, H·D). Scale 1/√D.
#[allow(clippy::too_many_arguments)]
pub fn rel_pos_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    pos: &Tensor,
    u: &Tensor,
    vb: &Tensor,
    flags: &Tensor,
    cfg: &RelAttention,
) -> Result<Tensor> {
    let variant = q.gpu().variant("attention", "all")?;
    rel_pos_attention_variant(q, k, v, pos, u, vb, flags, cfg, variant, 0)
}

/// `rel_pos_attention` over keys, values and flags kept as a ring: logical key j (in time
/// order, the last the newest) is row (j + ring) mod S of k, v and flags. For imagination's
/// cache, which overwrites one row per step instead of re-concatenating; no gradient.
#[allow(clippy::too_many_arguments)]
pub fn rel_pos_attention_ring(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    pos: &Tensor,
    u: &Tensor,
    vb: &Tensor,
    flags: &Tensor,
    cfg: &RelAttention,
    ring: usize,
) -> Result<Tensor> {
    let gpu = q.gpu();
    if gpu.wants_grad(&[q, k, v, pos, u, vb]) {
        return Err(Error::Invalid(
            "rel_pos_attention_ring has no backward: record it under no_grad (imagination), \
             or pass the keys in order to rel_pos_attention"
                .into(),
        ));
    }
    if ring >= k.shape().get(1).copied().unwrap_or(0).max(1) {
        return Err(Error::Shape(format!(
            "rel_pos_attention_ring: ring offset {ring} must be below the {} keys",
            k.shape().get(1).copied().unwrap_or(0)
        )));
    }
    let variant = gpu.variant("attention", "all")?;
    rel_pos_attention_variant(q, k, v, pos, u, vb, flags, cfg, variant, ring)
}

/// Invocations per workgroup of an `attention` variant (engine/variants.rs).
fn variant_wg(variant: &str) -> Result<usize> {
    match variant {
        "wg256" => Ok(256),
        "wg64" => Ok(64),
        v => Err(Error::Invalid(format!(
            "rel_pos_attention: no variant `{v}` (wg256, wg64)"
        ))),
    }
}

/// `rel_pos_attention` with the named `attention` variant (for tuning).
#[allow(clippy::too_many_arguments)]
pub(crate) fn rel_pos_attention_variant(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    pos: &Tensor,
    u: &Tensor,
    vb: &Tensor,
    flags: &Tensor,
    cfg: &RelAttention,
    variant: &str,
    ring: usize,
) -> Result<Tensor> {
    let wg = variant_wg(variant)?;
    let groups = move |n: usize| groups_split(n.div_ceil(wg));
    for t in [k, v, pos, u, vb, flags] {
        same_gpu("rel_pos_attention", q, t)?;
    }
    let bad = |why: &str| {
        Error::Shape(format!(
            "rel_pos_attention: {why} (q {:?}, k {:?}, v {:?}, pos {:?}, u {:?}, vb {:?}, flags {:?}, heads {})",
            q.shape(),
            k.shape(),
            v.shape(),
            pos.shape(),
            u.shape(),
            vb.shape(),
            flags.shape(),
            cfg.heads
        ))
    };
    if q.rank() != 3 || k.rank() != 3 || k.shape() != v.shape() {
        return Err(bad("q must be (B, T, H·D) and k, v equal (B, S, H·D)"));
    }
    let (b, t, hd) = (q.shape()[0], q.shape()[1], q.shape()[2]);
    let s = k.shape()[1];
    if cfg.heads == 0
        || !hd.is_multiple_of(cfg.heads)
        || k.shape()[0] != b
        || k.shape()[2] != hd
        || s < t
    {
        return Err(bad(
            "batch and width must agree, H·D divisible by heads, S ≥ T",
        ));
    }
    if pos.shape() != [s, hd] || u.shape() != [hd] || vb.shape() != [hd] || flags.shape() != [b, s]
    {
        return Err(bad("pos must be (S, H·D), u and vb (H·D), flags (B, S)"));
    }
    if hd / cfg.heads > 256 {
        return Err(Error::Invalid(format!(
            "rel_pos_attention: head width {} is above the kernel's 256 (use more heads)",
            hd / cfg.heads
        )));
    }
    if cfg.context > 255 {
        return Err(Error::Invalid(format!(
            "rel_pos_attention: context {} is above the kernel's 255",
            cfg.context
        )));
    }
    if !(0.0..1.0).contains(&cfg.dropout) {
        return Err(Error::Invalid(format!(
            "rel_pos_attention: dropout {} must be in [0, 1)",
            cfg.dropout
        )));
    }
    let d = hd / cfg.heads;
    let gpu = q.gpu();
    let key = rng::stream_key(cfg.seed, cfg.stream);
    // [lo (B·T) | u (H·D) | vb (H·D)]: the bounds and copies of the biases in one buffer,
    // so that no kernel binds more than WebGPU's 8 storage buffers (see the shader).
    let aux = gpu.empty("attention bounds and biases", &[b * t + 2 * hd], false)?;
    let shifted = [
        ("SHIFTED", if cfg.shifted { 1.0 } else { 0.0 }),
        ("WG", wg as f64),
    ];
    let dims = [b, t, s, cfg.heads, d, cfg.context];
    let in_aux = [q.off(), k.off(), v.off(), pos.off(), b * t, b * t + hd];
    let params = |off_out: usize, off_g: usize| {
        attn_params(dims, in_aux, [0, off_out, off_g], key, cfg.dropout, ring)
    };
    gpu.dispatch(
        "rel_pos_attention",
        "attn_bounds",
        &shifted,
        &[flags.buf(), u.buf(), vb.buf(), aux.buf()],
        &attn_params(
            dims,
            [q.off(), k.off(), v.off(), pos.off(), u.off(), vb.off()],
            [0, 0, flags.off()],
            key,
            cfg.dropout,
            ring,
        ),
        groups((b * t).max(hd)),
    )?;
    let wants = gpu.wants_grad(&[q, k, v, pos, u, vb]);
    let out = gpu.empty("rel_pos_attention", &[b, t, hd], wants)?;
    gpu.dispatch(
        "rel_pos_attention",
        "attn_forward",
        &shifted,
        &[q.buf(), k.buf(), v.buf(), pos.buf(), aux.buf(), out.buf()],
        &params(out.off(), 0),
        groups(b * t * cfg.heads),
    )?;
    if wants {
        if b * t > super::LOOP_CHUNK {
            return Err(Error::Shape(format!(
                "rel_pos_attention: the position gradient loops over B·T = {} queries, above {}",
                b * t,
                super::LOOP_CHUNK
            )));
        }
        let (qd, kd, vd, pd) = (q.detach(), k.detach(), v.detach(), pos.detach());
        let cfg = *cfg;
        let wg_const = [("WG", wg as f64)];
        gpu.record(
            &out,
            vec![
                q.clone(),
                k.clone(),
                v.clone(),
                pos.clone(),
                u.clone(),
                vb.clone(),
            ],
            Box::new(move |g, needs| {
                let gpu = g.gpu();
                let w = cfg.context + 1;
                // (2, B, H, T, C + 1): score gradients, then probabilities; (2, B, T, H·D):
                // the query gradient's content part, then its position part.
                let half = b * cfg.heads * t * w;
                let rows = gpu.empty(
                    "attention score grads and probabilities",
                    &[2 * half],
                    false,
                )?;
                let dq = gpu.empty("attention dq content and position", &[2, b, t, hd], false)?;
                let p = attn_params(dims, in_aux, [0, 0, g.off()], key, cfg.dropout, 0);
                gpu.dispatch(
                    "rel_pos_attention",
                    "attn_backward_q",
                    &wg_const,
                    &[
                        qd.buf(),
                        kd.buf(),
                        vd.buf(),
                        pd.buf(),
                        aux.buf(),
                        g.buf(),
                        rows.buf(),
                        dq.buf(),
                    ],
                    &p,
                    groups(b * t * cfg.heads),
                )?;
                let dqc = dq.view("attention dq content", 0, &[b, t, hd]);
                let dqp = dq.view("attention dq position", b * t * hd, &[b, t, hd]);
                let mut r = vec![None; 6];
                if needs[1] || needs[2] {
                    let dk = gpu.empty("attention dk", &[b, s, hd], false)?;
                    let dv = gpu.empty("attention dv", &[b, s, hd], false)?;
                    gpu.dispatch(
                        "rel_pos_attention",
                        "attn_backward_kv",
                        &wg_const,
                        &[qd.buf(), aux.buf(), g.buf(), rows.buf(), dk.buf(), dv.buf()],
                        &p,
                        groups(b * s * cfg.heads),
                    )?;
                    r[1] = Some(dk);
                    r[2] = Some(dv);
                }
                if needs[3] {
                    let dpos = gpu.empty("attention dpos", &[s, hd], false)?;
                    gpu.dispatch(
                        "rel_pos_attention",
                        "attn_backward_pos",
                        &wg_const,
                        &[qd.buf(), aux.buf(), rows.buf(), dpos.buf()],
                        &p,
                        groups(s * hd),
                    )?;
                    r[3] = Some(dpos);
                }
                if needs[4] {
                    r[4] = Some(dqc.reshape(&[b * t, hd])?.sum(0, false)?);
                }
                if needs[5] {
                    r[5] = Some(dqp.reshape(&[b * t, hd])?.sum(0, false)?);
                }
                if needs[0] {
                    r[0] = Some(super::add(&dqc, &dqp)?);
                }
                Ok(r)
            }),
        );
    }
    Ok(out)
}
