//! KL between unimixed categoricals, per token, with an optional token mask and the gradient
//! to one side only (`shaders/categorical_kl.wgsl`); with `kl_loss`, the free-nats clip at a
//! chosen granularity and the mean. One kernel serves L_dyn, L_rep and L_mask (spec
//! emerald.md §6).

use super::{UnaryOp, output, same_gpu};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Which logits receive the gradient; the other side is under stop-gradient.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KlGrad {
    /// d/d la: `KL(q ‖ sg(p))` with q = la (L_rep).
    A,
    /// d/d lb: `KL(sg(q) ‖ p)` with p = lb (L_dyn, L_mask).
    B,
}

/// Longest row (classes per token) the kernel takes: five passes per row within lavapipe's
/// loop limit.
const MAX_K: usize = 4096;

/// la, lb (…, K) → (…): `mask · Σ_k a_k (ln a_k − ln b_k)`, a and b the unimixed softmaxes
/// `(1 − mix)·softmax + mix/K` (mix = 0.01 in the model). `mask` (…) of 0/1, if given.
pub fn categorical_kl(
    la: &Tensor,
    lb: &Tensor,
    mask: Option<&Tensor>,
    mix: f32,
    grad: KlGrad,
) -> Result<Tensor> {
    same_gpu("categorical_kl", la, lb)?;
    let s = la.shape();
    let k = s.last().copied().unwrap_or(0);
    let tokens_shape = &s[..s.len().saturating_sub(1)];
    if s != lb.shape() || k == 0 || k > MAX_K || mask.is_some_and(|m| m.shape() != tokens_shape) {
        return Err(Error::Shape(format!(
            "categorical_kl: logits {:?} and {:?} must be equal (…, K) with 1 ≤ K ≤ {MAX_K}, mask (…) = {tokens_shape:?}, got mask {:?}",
            s,
            lb.shape(),
            mask.map(|m| m.shape().to_vec())
        )));
    }
    if !(0.0..1.0).contains(&mix) {
        return Err(Error::Invalid(format!(
            "categorical_kl: unimix {mix} must be in [0, 1)"
        )));
    }
    let gpu = la.gpu();
    let inputs: Vec<&Tensor> = match grad {
        KlGrad::A => vec![la],
        KlGrad::B => vec![lb],
    };
    let out = output(gpu, "categorical_kl", tokens_shape, &inputs)?;
    let tokens = out.numel();
    // Without a mask the mask binding still needs a buffer: any will do, it is not read.
    let m = mask.cloned().unwrap_or_else(|| la.detach());
    let params = |off_out: usize, off_g: usize| {
        Params::new()
            .u(tokens)
            .u(k)
            .u(la.off())
            .u(lb.off())
            .u(m.off())
            .u(off_out)
            .u(off_g)
            .u(mask.is_some() as usize)
            .f(mix)
    };
    gpu.dispatch(
        "categorical_kl",
        "categorical_kl_forward",
        &[],
        &[la.buf(), lb.buf(), m.buf(), out.buf()],
        &params(out.off(), 0),
        groups_1d(tokens),
    )?;
    if out.requires_grad() {
        let (a, b, m) = (la.detach(), lb.detach(), m.detach());
        let has_mask = mask.is_some();
        let shape = s.to_vec();
        gpu.record(
            &out,
            inputs.into_iter().cloned().collect(),
            Box::new(move |g, _| {
                let gpu = g.gpu();
                let d = gpu.empty("categorical_kl grad", &shape, false)?;
                let p = Params::new()
                    .u(tokens)
                    .u(k)
                    .u(a.off())
                    .u(b.off())
                    .u(m.off())
                    .u(0)
                    .u(g.off())
                    .u(has_mask as usize)
                    .f(mix);
                let side = if grad == KlGrad::A { 0.0 } else { 1.0 };
                gpu.dispatch(
                    "categorical_kl",
                    "categorical_kl_backward",
                    &[("SIDE", side)],
                    &[a.buf(), b.buf(), m.buf(), g.buf(), d.buf()],
                    &p,
                    groups_1d(tokens),
                )?;
                Ok(vec![Some(d)])
            }),
        );
    }
    Ok(out)
}

/// The KL loss term: per-token KL summed over groups of `tokens_per_clip` consecutive tokens
/// (1: per token, 32: per spatial position, 512: per frame; spec §6 leaves it open), clipped
/// below at `free_nats` (`max(free, ·)`, no gradient under it), averaged over the groups.
/// Shape `[1]`.
#[allow(clippy::too_many_arguments)]
pub fn kl_loss(
    la: &Tensor,
    lb: &Tensor,
    mask: Option<&Tensor>,
    mix: f32,
    grad: KlGrad,
    free_nats: f32,
    tokens_per_clip: usize,
) -> Result<Tensor> {
    let kl = categorical_kl(la, lb, mask, mix, grad)?;
    let n = kl.numel();
    if tokens_per_clip == 0 || !n.is_multiple_of(tokens_per_clip) {
        return Err(Error::Invalid(format!(
            "kl_loss: {n} tokens do not split into groups of {tokens_per_clip}"
        )));
    }
    let sums = kl
        .reshape(&[n / tokens_per_clip, tokens_per_clip])?
        .sum(1, false)?;
    let clipped = super::unary(&sums, UnaryOp::Clamp(free_nats, f32::MAX))?;
    super::mean_all(&clipped)
}
