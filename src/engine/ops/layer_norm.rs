//! Affine layer norm over the last axis (`shaders/layer_norm.wgsl`).

use super::{LOOP_CHUNK, output};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// x (…, C), gamma (C), beta (C) → (…, C). The model uses eps 1e-3 and 1e-6.
pub fn layer_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
    layer_norm_act(x, gamma, beta, eps, 0)
}

/// `silu(layer_norm(x, gamma, beta, eps))` in one dispatch (and one per gradient): the
/// same f32 values as the two ops, one pass over the activations fewer each way.
pub fn layer_norm_silu(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
    layer_norm_act(x, gamma, beta, eps, 1)
}

/// The layer norm followed by activation `act` (the shader's ACT: 0 none, 1 SiLU).
fn layer_norm_act(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32, act: u32) -> Result<Tensor> {
    let cols = x.shape().last().copied().unwrap_or(0);
    if cols == 0 || gamma.shape() != [cols] || beta.shape() != [cols] {
        return Err(Error::Shape(format!(
            "layer_norm: x {:?} needs gamma and beta of shape [{cols}] (its last axis), got {:?} and {:?}",
            x.shape(),
            gamma.shape(),
            beta.shape()
        )));
    }
    if cols > super::softmax::MAX_ROW {
        return Err(Error::Shape(format!(
            "layer_norm of {:?}: rows of {cols} are above the kernel's {}",
            x.shape(),
            super::softmax::MAX_ROW
        )));
    }
    if eps.is_nan() || eps <= 0.0 {
        return Err(Error::Invalid(format!(
            "layer_norm: eps must be positive, got {eps}"
        )));
    }
    let rows = x.numel() / cols;
    let gpu = x.gpu();
    let y = output(gpu, "layer_norm", x.shape(), &[x, gamma, beta])?;
    let stats = gpu.empty("layer_norm stats", &[rows, 2], false)?;
    let p = Params::new()
        .u(rows)
        .u(cols)
        .u(x.off())
        .u(y.off())
        .u(0)
        .u(gamma.off())
        .u(beta.off())
        .f(eps)
        .u(LOOP_CHUNK);
    // The plain layer norm leaves ACT at its default: one pipeline key per kernel, as before.
    let consts: &'static [(&'static str, f64)] = if act == 0 { &[] } else { &[("ACT", 1.0)] };
    gpu.dispatch(
        "layer_norm",
        "layer_norm_forward",
        consts,
        &[x.buf(), gamma.buf(), beta.buf(), y.buf(), stats.buf()],
        &p,
        groups_1d(rows),
    )?;
    if y.requires_grad() {
        let (xs, gs, bs) = (x.detach(), gamma.detach(), beta.detach());
        gpu.record(
            &y,
            vec![x.clone(), gamma.clone(), beta.clone()],
            Box::new(move |g, needs| {
                let gpu = g.gpu();
                let p = Params::new()
                    .u(rows)
                    .u(cols)
                    .u(xs.off())
                    .u(0)
                    .u(g.off())
                    .u(gs.off())
                    .u(bs.off())
                    .f(eps)
                    .u(LOOP_CHUNK);
                let mut r = vec![None, None, None];
                if needs[0] {
                    let dx = gpu.empty("layer_norm dx", xs.shape(), false)?;
                    gpu.dispatch(
                        "layer_norm",
                        "layer_norm_backward_x",
                        consts,
                        &[xs.buf(), gs.buf(), stats.buf(), g.buf(), dx.buf(), bs.buf()],
                        &p,
                        groups_1d(rows),
                    )?;
                    r[0] = Some(dx);
                }
                if needs[1] || needs[2] {
                    let chunks = rows.div_ceil(LOOP_CHUNK);
                    let parts = gpu.empty("layer_norm dgamma dbeta", &[chunks, 2, cols], false)?;
                    gpu.dispatch(
                        "layer_norm",
                        "layer_norm_backward_params",
                        consts,
                        &[
                            xs.buf(),
                            stats.buf(),
                            g.buf(),
                            parts.buf(),
                            gs.buf(),
                            bs.buf(),
                        ],
                        &p,
                        groups_1d(chunks * cols),
                    )?;
                    let both = parts.sum(0, false)?;
                    r[1] = needs[1].then(|| both.view("dgamma", 0, &[cols]));
                    r[2] = needs[2].then(|| both.view("dbeta", cols, &[cols]));
                }
                Ok(r)
            }),
        );
    }
    Ok(y)
}
