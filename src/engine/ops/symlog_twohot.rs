//! Symlog twohot cross-entropy of spec emerald.md §6.1 (`shaders/symlog_twohot.wgsl`):
//! the reward and critic heads' loss, target encoding, cross-entropy and gradient in one
//! kernel.

use super::output;
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Number of bins, linspace(−20, 20, 255) in symlog space.
pub const TWOHOT_BINS: usize = 255;

/// logits (…, 255), target (…) raw values → loss (…) = −Σ twohot(symlog(target))·log_softmax.
/// Gradient to the logits only (the target is data).
pub fn symlog_twohot_loss(logits: &Tensor, target: &Tensor) -> Result<Tensor> {
    let s = logits.shape();
    if s.last() != Some(&TWOHOT_BINS) || &s[..s.len() - 1] != target.shape() {
        return Err(Error::Shape(format!(
            "symlog_twohot_loss: logits {:?} must be (…, {TWOHOT_BINS}) over a target of shape (…), got target {:?}",
            s,
            target.shape()
        )));
    }
    let rows = target.numel();
    let gpu = logits.gpu();
    let loss = output(gpu, "symlog_twohot loss", target.shape(), &[logits])?;
    let grad = gpu.empty("symlog_twohot grad", s, false)?;
    let p = Params::new()
        .u(rows)
        .u(logits.off())
        .u(target.off())
        .u(loss.off());
    gpu.dispatch(
        "symlog_twohot",
        "symlog_twohot",
        &[],
        &[logits.buf(), target.buf(), loss.buf(), grad.buf()],
        &p,
        groups_1d(rows),
    )?;
    if loss.requires_grad() {
        let shape = s.to_vec();
        gpu.record(
            &loss,
            vec![logits.clone()],
            Box::new(move |g, _| {
                // dL/dlogits = g[n] · (softmax − twohot), broadcast over the bins.
                let mut gs = g.shape().to_vec();
                gs.push(1);
                let g = g.reshape(&gs)?;
                let d = super::mul(&grad, &g)?;
                debug_assert_eq!(d.shape(), shape.as_slice());
                Ok(vec![Some(d)])
            }),
        );
    }
    Ok(loss)
}
