//! Scaled sum of squared errors (`shaders/squared_error.wgsl`): the world model's
//! reconstruction loss (spec emerald.md §5) in one pass over the image batch and its
//! gradient in another, instead of sub, square, sum and two backward passes — with the
//! same f32 values as that chain, forward and backward.

use super::same_gpu;
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Elements one invocation of `squared_error_partial` sums: the staged reduction's chunk,
/// so the loss is the same f32 value as `sum_all(square(a − b))·scale` (its first stage's
/// additions, then the partials' sum and the scale as that chain's last two dispatches).
const CHUNK: usize = super::LOOP_CHUNK;

/// scale · Σ (a − b)² over every element, shape `[1]`; a and b of one shape. Gradients to
/// both (2·scale·g·(a − b) and its negative).
pub fn squared_error(a: &Tensor, b: &Tensor, scale: f32) -> Result<Tensor> {
    same_gpu("squared_error", a, b)?;
    if a.shape() != b.shape() || a.numel() == 0 {
        return Err(Error::Shape(format!(
            "squared_error: a {:?} and b {:?} must have one non-empty shape",
            a.shape(),
            b.shape()
        )));
    }
    let gpu = a.gpu().clone();
    let n = a.numel();
    let parts = n.div_ceil(CHUNK);
    let partial = gpu.empty("squared_error partials", &[parts], false)?;
    gpu.dispatch(
        "squared_error",
        "squared_error_partial",
        &[],
        &[a.buf(), b.buf(), partial.buf()],
        &params(a, b, &partial, 0, scale),
        groups_1d(parts),
    )?;
    let loss = gpu.no_grad(|| partial.sum(0, true)?.mul_scalar(scale))?;
    if !gpu.wants_grad(&[a, b]) {
        return Ok(loss);
    }
    let loss = gpu.wrap(
        "squared_error",
        loss.0.buf.clone(),
        loss.off(),
        vec![1],
        true,
    );
    let (ad, bd) = (a.detach(), b.detach());
    gpu.record(
        &loss,
        vec![a.clone(), b.clone()],
        Box::new(move |g, needs| {
            let gpu = g.gpu();
            let mut r = vec![None, None];
            for (which, need) in needs.iter().enumerate() {
                if !*need {
                    continue;
                }
                let d = gpu.empty("squared_error grad", ad.shape(), false)?;
                gpu.dispatch(
                    "squared_error",
                    "squared_error_backward",
                    &[("WHICH", which as f64)],
                    &[ad.buf(), bd.buf(), d.buf(), g.buf()],
                    &params(&ad, &bd, &d, g.off(), scale),
                    groups_1d(n),
                )?;
                r[which] = Some(d);
            }
            Ok(r)
        }),
    );
    Ok(loss)
}

/// The kernels' uniform block (shaders/squared_error.wgsl's `P`): `out` is the partials or
/// the gradient, `g_off` the upstream gradient's offset (the backward's).
fn params(a: &Tensor, b: &Tensor, out: &Tensor, g_off: usize, scale: f32) -> Params {
    Params::new()
        .u(a.numel())
        .u(CHUNK)
        .u(a.off())
        .u(b.off())
        .u(out.off())
        .u(g_off)
        .f(scale)
}
