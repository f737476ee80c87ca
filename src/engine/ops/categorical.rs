//! Categorical distributions with unimix over the last axis (`shaders/categorical.wgsl`,
//! spec emerald.md §2): straight-through samples, the mode, entropy and log-probability.
//! The latent uses 32 classes, the policy 17.

use super::output;
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::rng;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

const MAX_K: usize = 4096;

fn rows_k(op: &str, l: &Tensor, mix: f32) -> Result<(usize, usize)> {
    let k = l.shape().last().copied().unwrap_or(0);
    if k == 0 || k > MAX_K {
        return Err(Error::Shape(format!(
            "{op}: logits {:?} need a last axis of 1..={MAX_K} classes",
            l.shape()
        )));
    }
    if !(0.0..1.0).contains(&mix) {
        return Err(Error::Invalid(format!(
            "{op}: unimix {mix} must be in [0, 1)"
        )));
    }
    Ok((l.numel() / k, k))
}

#[allow(clippy::too_many_arguments)]
fn params(
    rows: usize,
    k: usize,
    l: &Tensor,
    a: usize,
    g: usize,
    out: usize,
    key: [u32; 2],
    mix: f32,
) -> Params {
    Params::new()
        .u(rows)
        .u(k)
        .u(l.off())
        .u(a)
        .u(g)
        .u(out)
        .u(key[0] as usize)
        .u(key[1] as usize)
        .f(mix)
}

/// Records the backward of a categorical op: `mode` 0 straight-through (g like the logits),
/// 1 entropy, 2 log-prob of `a` (g per row).
fn record_backward(out: &Tensor, logits: &Tensor, a: Option<Tensor>, mix: f32, mode: u32) {
    let gpu = logits.gpu().clone();
    let l = logits.detach();
    gpu.record(
        out,
        vec![logits.clone()],
        Box::new(move |g, _| {
            let gpu = g.gpu();
            let k = *l.shape().last().unwrap_or(&1);
            let rows = l.numel() / k;
            let d = gpu.empty("categorical grad", l.shape(), false)?;
            let a = a.clone().unwrap_or_else(|| l.clone());
            let p = params(rows, k, &l, a.off(), g.off(), 0, [0, 0], mix);
            gpu.dispatch(
                "categorical",
                "categorical_backward",
                &[("MODE", mode as f64)],
                &[l.buf(), a.buf(), g.buf(), d.buf()],
                &p,
                groups_1d(rows),
            )?;
            Ok(vec![Some(d)])
        }),
    );
}

/// A one-hot sample per row from p = (1 − mix)·softmax(l) + mix/K, by inverse CDF with the
/// row's uniform `rng::uniform(rng::stream_key(seed, stream), row)`. Gradient straight
/// through p (`onehot + p − sg(p)`).
pub fn categorical_sample(logits: &Tensor, mix: f32, seed: u64, stream: u64) -> Result<Tensor> {
    let (rows, k) = rows_k("categorical_sample", logits, mix)?;
    let gpu = logits.gpu();
    let out = output(gpu, "categorical sample", logits.shape(), &[logits])?;
    let key = rng::stream_key(seed, stream);
    let p = params(rows, k, logits, 0, 0, out.off(), key, mix);
    gpu.dispatch(
        "categorical",
        "categorical_sample",
        &[],
        &[logits.buf(), logits.buf(), logits.buf(), out.buf()],
        &p,
        groups_1d(rows),
    )?;
    if out.requires_grad() {
        record_backward(&out, logits, None, mix, 0);
    }
    Ok(out)
}

/// A MaskGIT decoding pass's update (`maskgit_merge` in shaders/categorical.wgsl): where
/// `mask` (N, L) is 1, `pred` (N, L, K) and its unimixed sample (the draw
/// `categorical_sample(pred, mix, seed, stream)` makes, row for row); elsewhere `logits`
/// and `stoch`. → (logits, stoch), each (N, L, K); no gradient. One dispatch where a sample
/// and two `where_select`s were three, with the same values.
pub fn maskgit_merge(
    mask: &Tensor,
    pred: &Tensor,
    logits: &Tensor,
    stoch: &Tensor,
    mix: f32,
    seed: u64,
    stream: u64,
) -> Result<(Tensor, Tensor)> {
    let (rows, k) = rows_k("maskgit_merge", pred, mix)?;
    let s = pred.shape();
    if s.len() != 3 || logits.shape() != s || stoch.shape() != s || mask.shape() != &s[..2] {
        return Err(Error::Shape(format!(
            "maskgit_merge: pred {s:?}, logits {:?} and stoch {:?} must be equal (N, L, K), \
             mask {:?} (N, L)",
            logits.shape(),
            stoch.shape(),
            mask.shape()
        )));
    }
    let gpu = pred.gpu();
    if gpu.wants_grad(&[mask, pred, logits, stoch]) {
        return Err(Error::Invalid(
            "maskgit_merge has no gradient: call it off the tape (imagination, acting)".into(),
        ));
    }
    let merged = gpu.empty("maskgit logits", s, false)?;
    let sampled = gpu.empty("maskgit stoch", s, false)?;
    let key = rng::stream_key(seed, stream);
    let p = params(
        rows,
        k,
        pred,
        mask.off(),
        logits.off(),
        sampled.off(),
        key,
        mix,
    )
    .u(stoch.off())
    .u(merged.off());
    gpu.dispatch(
        "categorical",
        "maskgit_merge",
        &[],
        &[
            pred.buf(),
            mask.buf(),
            logits.buf(),
            sampled.buf(),
            stoch.buf(),
            merged.buf(),
        ],
        &p,
        groups_1d(rows),
    )?;
    Ok((merged, sampled))
}

/// What `maskgit_step` returns: the merged logits and samples (N, L, K) of a pass, and the
/// next pass's mask and input tokens (N, L).
pub struct MaskgitStep {
    pub logits: Tensor,
    pub stoch: Tensor,
    pub mask: Tensor,
    pub tokens: Tensor,
}

/// Between two MaskGIT decoding passes, in one dispatch: the merge of the pass's `pred`
/// (`maskgit_merge` where `mask` (N, L) is its mask; without one — after the first pass —
/// every token sampled, as `categorical_sample`; stream `stream_sample`), the next pass's
/// confidences (`maskgit_confidence` with that mask as `prev_mask`, stream `stream_conf`),
/// the `count` lowest selected (`maskgit_select`) and its tokens (`maskgit_tokens`), with
/// the same values as those ops. `None` where it does not apply — a tape that wants
/// gradients, or the `maskgit` family's choice for L tokens not `count` — and the caller
/// runs the ops.
#[allow(clippy::too_many_arguments)]
pub fn maskgit_step(
    pred: &Tensor,
    mask: Option<&Tensor>,
    logits: &Tensor,
    stoch: &Tensor,
    mix: f32,
    seed: u64,
    (stream_sample, stream_conf): (u64, u64),
    count: usize,
    mask_token: usize,
) -> Result<Option<MaskgitStep>> {
    let (rows, k) = rows_k("maskgit_step", pred, mix)?;
    let s = pred.shape();
    if s.len() != 3
        || logits.shape() != s
        || stoch.shape() != s
        || mask.is_some_and(|m| m.shape() != &s[..2])
        || s[1] > super::maskgit::MAX_TOKENS
    {
        return Err(Error::Shape(format!(
            "maskgit_step: pred {s:?}, logits {:?} and stoch {:?} must be equal (N, L, K) with \
             L ≤ {}, the mask (N, L)",
            logits.shape(),
            stoch.shape(),
            super::maskgit::MAX_TOKENS
        )));
    }
    let (n, len) = (s[0], s[1]);
    let gpu = pred.gpu();
    let inputs = [pred, logits, stoch];
    if gpu.wants_grad(&inputs)
        || mask.is_some_and(|m| gpu.wants_grad(&[m]))
        || gpu.variant("maskgit", super::maskgit::select_class(len))? != "count"
    {
        return Ok(None);
    }
    let merged = gpu.empty("maskgit logits", s, false)?;
    let sampled = gpu.empty("maskgit stoch", s, false)?;
    // The next mask and tokens share one buffer (one binding).
    let next = gpu.empty("maskgit next pass", &[2, n, len], false)?;
    let part = |i: usize, name: &str| {
        gpu.wrap(
            name,
            next.0.buf.clone(),
            next.off() + i * n * len,
            vec![n, len],
            false,
        )
    };
    let (next_mask, next_tokens) = (part(0, "maskgit mask"), part(1, "maskgit tokens"));
    let key = rng::stream_key(seed, stream_sample);
    let ckey = rng::stream_key(seed, stream_conf);
    let m = mask.unwrap_or(pred);
    let p = params(
        rows,
        k,
        pred,
        m.off(),
        logits.off(),
        sampled.off(),
        key,
        mix,
    )
    .u(stoch.off())
    .u(merged.off())
    .u(len)
    .u(count)
    .u(mask.is_some() as usize)
    .u(ckey[0] as usize)
    .u(ckey[1] as usize)
    .u(next_mask.off())
    .u(next_tokens.off())
    .f(mask_token as f32);
    gpu.dispatch(
        "categorical",
        "maskgit_step",
        &[],
        &[
            pred.buf(),
            m.buf(),
            logits.buf(),
            sampled.buf(),
            stoch.buf(),
            merged.buf(),
            next.buf(),
        ],
        &p,
        crate::engine::gpu::groups_split(n),
    )?;
    Ok(Some(MaskgitStep {
        logits: merged,
        stoch: sampled,
        mask: next_mask,
        tokens: next_tokens,
    }))
}

/// One-hot of the first argmax per row; gradient straight through to the logits
/// (`onehot + l − sg(l)`; the forward value is the exact one-hot).
pub fn categorical_mode(logits: &Tensor) -> Result<Tensor> {
    let (_, k) = rows_k("categorical_mode", logits, 0.0)?;
    let gpu = logits.gpu();
    let hot = gpu.no_grad(|| super::argmax(logits).and_then(|i| super::one_hot(&i, k)))?;
    if !gpu.wants_grad(&[logits]) {
        return Ok(hot);
    }
    let out = gpu.wrap(
        "categorical mode",
        hot.0.buf.clone(),
        hot.off(),
        hot.shape().to_vec(),
        true,
    );
    gpu.record(
        &out,
        vec![logits.clone()],
        Box::new(|g, _| Ok(vec![Some(g.clone())])),
    );
    Ok(out)
}

/// Entropy −Σ p ln p of each row of the unimixed distribution, shape (…).
pub fn categorical_entropy(logits: &Tensor, mix: f32) -> Result<Tensor> {
    let (rows, k) = rows_k("categorical_entropy", logits, mix)?;
    let gpu = logits.gpu();
    let s = logits.shape();
    let out = output(gpu, "categorical entropy", &s[..s.len() - 1], &[logits])?;
    let p = params(rows, k, logits, 0, 0, out.off(), [0, 0], mix);
    gpu.dispatch(
        "categorical",
        "categorical_entropy",
        &[],
        &[logits.buf(), logits.buf(), logits.buf(), out.buf()],
        &p,
        groups_1d(rows),
    )?;
    if out.requires_grad() {
        record_backward(&out, logits, None, mix, 1);
    }
    Ok(out)
}

/// Σ_k a_k ln p_k per row: the log-probability of a one-hot action `a` (…, K). Gradient to
/// the logits only.
pub fn categorical_log_prob(logits: &Tensor, a: &Tensor, mix: f32) -> Result<Tensor> {
    let (rows, k) = rows_k("categorical_log_prob", logits, mix)?;
    if a.shape() != logits.shape() {
        return Err(Error::Shape(format!(
            "categorical_log_prob: action {:?} must match logits {:?}",
            a.shape(),
            logits.shape()
        )));
    }
    let gpu = logits.gpu();
    let s = logits.shape();
    let out = output(gpu, "categorical log_prob", &s[..s.len() - 1], &[logits])?;
    let p = params(rows, k, logits, a.off(), 0, out.off(), [0, 0], mix);
    gpu.dispatch(
        "categorical",
        "categorical_log_prob",
        &[],
        &[logits.buf(), a.buf(), logits.buf(), out.buf()],
        &p,
        groups_1d(rows),
    )?;
    if out.requires_grad() {
        record_backward(&out, logits, Some(a.detach()), mix, 2);
    }
    Ok(out)
}
