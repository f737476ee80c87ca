//! Small compositions of the kernels that the model's heads and the MaskGIT predictor use:
//! plain bidirectional multi-head attention, the Bernoulli negative log-likelihood with
//! logits, and the symexp twohot prediction. Each is differentiable through its parts.

use super::{TWOHOT_BINS, UnaryOp};
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Bidirectional multi-head attention (the MaskGIT predictor's: 16 tokens, width 256,
/// 8 heads): q (B, T, H·D), k, v (B, S, H·D) → (B, T, H·D), softmax(q·kᵀ/√D)·v per head,
/// dropout `drop` on the probabilities (0 to disable) from the (seed, stream) uniforms.
pub fn multi_head_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
    drop: f32,
    seed: u64,
    stream: u64,
) -> Result<Tensor> {
    if q.rank() != 3
        || k.rank() != 3
        || k.shape() != v.shape()
        || q.shape()[0] != k.shape()[0]
        || q.shape()[2] != k.shape()[2]
    {
        return Err(Error::Shape(format!(
            "multi_head_attention: q {:?} must be (B, T, H·D) and k, v equal (B, S, H·D), got k {:?} v {:?}",
            q.shape(),
            k.shape(),
            v.shape()
        )));
    }
    let hd = q.shape()[2];
    if heads == 0 || !hd.is_multiple_of(heads) {
        return Err(Error::Shape(format!(
            "multi_head_attention: width {hd} is not divisible by {heads} heads"
        )));
    }
    // Off the tape without dropout: the `mha` family's choice.
    if drop == 0.0 && !q.gpu().wants_grad(&[q, k, v]) {
        let variant = q.gpu().variant("mha", "all")?;
        if let Some(out) = mha_variant(q, k, v, heads, variant)? {
            return Ok(out);
        }
    }
    mha_products(q, k, v, heads, drop, seed, stream)
}

/// `multi_head_attention` as the matmul family's per-head products around the scale and
/// the softmax (the `mha` family's `matmul`, and every path on the tape). Shapes are the
/// caller's, already checked.
pub(crate) fn mha_products(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
    drop: f32,
    seed: u64,
    stream: u64,
) -> Result<Tensor> {
    let (b, t, hd) = (q.shape()[0], q.shape()[1], q.shape()[2]);
    let s = k.shape()[1];
    let d = hd / heads;
    let probs = |scores: &Tensor| -> Result<Tensor> {
        let a = super::softmax(&scores.mul_scalar(1.0 / (d as f32).sqrt())?)?;
        if drop > 0.0 {
            super::dropout(&a, drop, seed, stream)
        } else {
            Ok(a)
        }
    };
    // Off the tape on the CPU adapters' matmul: the heads read and written in place.
    if let Some(out) = super::matmul::heads_in_place(q, k, v, heads, probs)? {
        return Ok(out);
    }
    let split = |x: &Tensor, n: usize| x.reshape(&[b, n, heads, d])?.permute(&[0, 2, 1, 3]);
    let (qh, kh, vh) = (split(q, t)?, split(k, s)?, split(v, s)?);
    let a = probs(&super::matmul(&qh, &kh, false, true)?)?;
    super::matmul(&a, &vh, false, false)?
        .permute(&[0, 2, 1, 3])?
        .reshape(&[b, t, hd])
}

/// Widest head `mha_fused` takes (its registers per lane: `MAXD` in the shader).
const FUSED_MAX_D: usize = 32;

/// Off-tape attention with the named `mha` variant: `Some` from `fused` (one dispatch,
/// `shaders/multi_head_attention.wgsl`) where the head width fits, `None` (the caller's
/// products) for `matmul` or a head too wide. Shapes are the caller's, already checked.
pub(crate) fn mha_variant(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
    variant: &str,
) -> Result<Option<Tensor>> {
    let (b, t, hd) = (q.shape()[0], q.shape()[1], q.shape()[2]);
    let s = k.shape()[1];
    let d = hd / heads;
    match variant {
        "matmul" => return Ok(None),
        "fused" => {}
        v => {
            return Err(Error::Invalid(format!(
                "multi_head_attention: no variant `{v}` (matmul, fused)"
            )));
        }
    }
    if d > FUSED_MAX_D || b * heads > 65535 || t == 0 || s == 0 {
        return Ok(None);
    }
    let gpu = q.gpu();
    let out = gpu.empty("attention", &[b, t, hd], false)?;
    let p = Params::new()
        .u(t)
        .u(s)
        .u(heads)
        .u(q.off())
        .u(k.off())
        .u(v.off())
        .u(out.off())
        .f(1.0 / (d as f32).sqrt());
    gpu.dispatch(
        "multi_head_attention",
        "mha_fused",
        &[("D", d as f64)],
        &[q.buf(), k.buf(), v.buf(), out.buf()],
        &p,
        [t.div_ceil(8) as u32, (b * heads) as u32, 1],
    )?;
    Ok(Some(out))
}

/// −[c·ln σ(l) + (1 − c)·ln σ(−l)] = softplus(l) − c·l, elementwise (the continue head's
/// loss, c = 1 − done).
pub fn bernoulli_nll(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    super::unary(logits, UnaryOp::Softplus)?.sub(&logits.mul(target)?)
}

/// symexp(Σ_k softmax(l)_k · bin_k) over the last axis of (…, 255) logits, the bins
/// linspace(−20, 20, 255) (spec §6.1: a plain sum, not DreamerV3's symmetric one).
pub fn twohot_mean(logits: &Tensor) -> Result<Tensor> {
    let s = logits.shape();
    if s.last() != Some(&TWOHOT_BINS) {
        return Err(Error::Shape(format!(
            "twohot_mean: logits {s:?} must end in {TWOHOT_BINS} bins"
        )));
    }
    let bins: Vec<f32> = (0..TWOHOT_BINS)
        .map(|i| {
            if i == TWOHOT_BINS - 1 {
                20.0
            } else {
                -20.0 + i as f32 * (40.0 / 254.0)
            }
        })
        .collect();
    let bins = logits
        .gpu()
        .upload("twohot bins", &[TWOHOT_BINS, 1], &bins)?;
    let rows = logits.numel() / TWOHOT_BINS;
    let p = super::softmax(logits)?.reshape(&[rows, TWOHOT_BINS])?;
    let e = p.matmul(&bins)?.reshape(&s[..s.len() - 1])?;
    super::unary(&e, UnaryOp::Symexp)
}
