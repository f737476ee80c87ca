//! MaskGIT pieces of spec emerald.md §5 (`shaders/maskgit.wgsl`): the cosine schedule, the
//! training mask sampler, token confidences, and the batched selection of the n
//! lowest-confidence tokens of every sample (ties: lower token index first).

use crate::engine::gpu::{Gpu, groups_1d};
use crate::engine::params::Params;
use crate::engine::rng;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

pub(crate) const MAX_TOKENS: usize = 1024;

/// n_s = max(1, ⌊cos(π/2 · s/S) · N⌋) for s = 0..S (S = 3, N = 512: 512, 443, 256).
pub fn maskgit_schedule(steps: usize, tokens: usize) -> Vec<usize> {
    (0..steps)
        .map(|s| {
            let c = (std::f64::consts::FRAC_PI_2 * s as f64 / steps as f64).cos();
            ((c * tokens as f64).floor() as usize).max(1)
        })
        .collect()
}

/// How many tokens each sample masks.
pub enum Count<'a> {
    /// The same n for every sample (a decoding step).
    Fixed(usize),
    /// Per sample, (N) f32 holding exact integers.
    PerSample(&'a Tensor),
}

/// mask (N, L): 1 on the n lowest `conf` (N, L) of each sample, ties to the lower index.
pub fn maskgit_select(conf: &Tensor, n: Count<'_>) -> Result<Tensor> {
    let len = conf.shape().get(1).copied().unwrap_or(0);
    let variant = conf.gpu().variant("maskgit", select_class(len))?;
    maskgit_select_variant(conf, n, variant)
}

/// `maskgit_select` with the named `maskgit` variant (`bitonic`, `count`; for tuning).
pub(crate) fn maskgit_select_variant(conf: &Tensor, n: Count<'_>, variant: &str) -> Result<Tensor> {
    if conf.rank() != 2 || conf.shape()[1] == 0 || conf.shape()[1] > MAX_TOKENS {
        return Err(Error::Shape(format!(
            "maskgit_select: confidences {:?} must be (N, L) with 1 ≤ L ≤ {MAX_TOKENS}",
            conf.shape()
        )));
    }
    let (samples, len) = (conf.shape()[0], conf.shape()[1]);
    let (counts, fixed, has_counts) = match n {
        Count::Fixed(n) => (conf.clone(), n, false),
        Count::PerSample(c) => {
            if c.shape() != [samples] {
                return Err(Error::Shape(format!(
                    "maskgit_select: counts {:?} must be ({samples})",
                    c.shape()
                )));
            }
            (c.clone(), 0, true)
        }
    };
    let gpu = conf.gpu();
    let mask = gpu.empty("maskgit mask", &[samples, len], false)?;
    let p = Params::new()
        .u(samples)
        .u(len)
        .u(len.next_power_of_two())
        .u(has_counts as usize)
        .u(fixed)
        .u(conf.off())
        .u(counts.off());
    let (entry, groups) = match variant {
        "count" => (
            "maskgit_select_count",
            crate::engine::gpu::groups_split((samples * len).div_ceil(COUNT_WG)),
        ),
        "bitonic" => ("maskgit_select", crate::engine::gpu::groups_split(samples)),
        v => {
            return Err(Error::Invalid(format!(
                "maskgit_select: no variant `{v}` (bitonic, count)"
            )));
        }
    };
    gpu.dispatch(
        "maskgit",
        entry,
        &[],
        &[conf.buf(), counts.buf(), mask.buf()],
        &p,
        groups,
    )?;
    Ok(mask)
}

/// Invocations per workgroup of `maskgit_select_count`.
const COUNT_WG: usize = 64;

/// Rows of at most this many tokens are the `short` class of the `maskgit` family.
pub const SHORT_TOKENS: usize = 128;

/// The `maskgit` family's shape class of a selection over rows of `len` tokens.
pub fn select_class(len: usize) -> &'static str {
    if len <= SHORT_TOKENS { "short" } else { "long" }
}

/// conf (N, L) = ln p(sampled class) + Gumbel for logits and one-hot `stoch` (N, L, K);
/// tokens with `prev_mask` 0 (fixed in an earlier pass) get +∞ (3e38). Gumbel noise of
/// token t: `−ln(−ln u)`, u = the open-interval uniform of element t of (seed, stream).
pub fn maskgit_confidence(
    logits: &Tensor,
    stoch: &Tensor,
    prev_mask: Option<&Tensor>,
    seed: u64,
    stream: u64,
) -> Result<Tensor> {
    let s = logits.shape();
    if s.len() != 3 || stoch.shape() != s || prev_mask.is_some_and(|m| m.shape() != &s[..2]) {
        return Err(Error::Shape(format!(
            "maskgit_confidence: logits {:?} and stoch {:?} must be equal (N, L, K), prev_mask (N, L)",
            s,
            stoch.shape()
        )));
    }
    let (n, l, k) = (s[0], s[1], s[2]);
    let gpu = logits.gpu();
    let conf = gpu.empty("maskgit confidence", &[n, l], false)?;
    let key = rng::stream_key(seed, stream);
    let prev = prev_mask.cloned().unwrap_or_else(|| logits.clone());
    let p = Params::new()
        .u(n * l)
        .u(k)
        .u(logits.off())
        .u(stoch.off())
        .u(prev.off())
        .u(prev_mask.is_some() as usize)
        .u(key[0] as usize)
        .u(key[1] as usize);
    gpu.dispatch(
        "maskgit",
        "maskgit_confidence",
        &[],
        &[logits.buf(), stoch.buf(), prev.buf(), conf.buf()],
        &p,
        groups_1d(n * l),
    )?;
    Ok(conf)
}

/// A decoding pass's input tokens (N, L): `mask_token` where `mask` (N, L) is 1, elsewhere the
/// class sampled in `stoch` (N, L, K) (its first maximum, as `argmax`); no gradient. One
/// dispatch where an argmax and a `where_select` were two, with the same values.
pub fn maskgit_tokens(mask: &Tensor, stoch: &Tensor, mask_token: usize) -> Result<Tensor> {
    let s = stoch.shape();
    if s.len() != 3 || s[2] == 0 || mask.shape() != &s[..2] {
        return Err(Error::Shape(format!(
            "maskgit_tokens: stoch {s:?} must be (N, L, K) with K ≥ 1, mask {:?} (N, L)",
            mask.shape()
        )));
    }
    let gpu = stoch.gpu();
    let (n, l, k) = (s[0], s[1], s[2]);
    let tokens = gpu.empty("maskgit tokens", &[n, l], false)?;
    let p = Params::new()
        .u(n * l)
        .u(k)
        .u(mask.off())
        .u(stoch.off())
        .f(mask_token as f32);
    gpu.dispatch(
        "maskgit",
        "maskgit_tokens",
        &[],
        &[mask.buf(), stoch.buf(), tokens.buf()],
        &p,
        groups_1d(n * l),
    )?;
    Ok(tokens)
}

/// The per-sample token counts of the training mask: r = `rng::uniform(key(seed, stream), i)`,
/// n = max(1, ⌊cos(π/2·r)·L⌋), computed on the host so every adapter gets the same n.
pub fn maskgit_train_counts(samples: usize, tokens: usize, seed: u64, stream: u64) -> Vec<f32> {
    let key = rng::stream_key(seed, stream);
    (0..samples)
        .map(|i| {
            let r = rng::uniform(key, i as u64) as f64;
            (((std::f64::consts::FRAC_PI_2 * r).cos() * tokens as f64).floor() as usize).max(1)
                as f32
        })
        .collect()
}

/// The training mask (samples, L): per sample n tokens (see `maskgit_train_counts`, stream
/// `stream`) chosen uniformly as the n smallest of iid uniforms (stream `stream + 1`).
pub fn maskgit_train_mask(
    gpu: &Gpu,
    samples: usize,
    tokens: usize,
    seed: u64,
    stream: u64,
) -> Result<Tensor> {
    let counts = gpu.upload(
        "maskgit counts",
        &[samples],
        &maskgit_train_counts(samples, tokens, seed, stream),
    )?;
    let u = super::uniform(gpu, &[samples, tokens], seed, stream.wrapping_add(1))?;
    maskgit_select(&u, Count::PerSample(&counts))
}
