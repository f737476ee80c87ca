//! Affine layer norm over the last axis (`shaders/layer_norm.wgsl`).

use super::{LOOP_CHUNK, output};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// x (…, C), gamma (C), beta (C) → (…, C). The model uses eps 1e-3 and 1e-6.
pub fn layer_norm(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
    layer_norm_fused(x, None, gamma, beta, eps, 0)
}

/// `silu(layer_norm(x, gamma, beta, eps))` in one dispatch (and one per gradient): the
/// same f32 values as the two ops, one pass over the activations fewer each way.
pub fn layer_norm_silu(x: &Tensor, gamma: &Tensor, beta: &Tensor, eps: f32) -> Result<Tensor> {
    layer_norm_fused(x, None, gamma, beta, eps, 1)
}

/// `layer_norm(x + r, gamma, beta, eps)` (a post-norm block's residual) in one dispatch:
/// the sum is formed as the row is read, never written; the same f32 values as the two ops.
pub fn add_layer_norm(
    x: &Tensor,
    r: &Tensor,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f32,
) -> Result<Tensor> {
    if r.shape() != x.shape() {
        return Err(Error::Shape(format!(
            "add_layer_norm: x {:?} and the residual {:?} must have one shape",
            x.shape(),
            r.shape()
        )));
    }
    super::same_gpu("add_layer_norm", x, r)?;
    layer_norm_fused(x, Some(r), gamma, beta, eps, 0)
}

/// The layer norm of x (+ `res`) followed by activation `act` (the shader's RES and ACT:
/// 0 none, 1 SiLU).
fn layer_norm_fused(
    x: &Tensor,
    res: Option<&Tensor>,
    gamma: &Tensor,
    beta: &Tensor,
    eps: f32,
    act: u32,
) -> Result<Tensor> {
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
    let mut ins = vec![x, gamma, beta];
    ins.extend(res);
    let y = output(gpu, "layer_norm", x.shape(), &ins)?;
    // Without a residual the residual binding is x's buffer again (read-only, unread).
    let rs = res.unwrap_or(x).detach();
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
        .u(LOOP_CHUNK)
        .u(rs.off());
    // The plain layer norm leaves the constants at their defaults: one pipeline per kernel.
    let consts: &'static [(&'static str, f64)] = match (act, res.is_some()) {
        (0, false) => &[],
        (_, false) => &[("ACT", 1.0)],
        (0, true) => &[("RES", 1.0)],
        (_, true) => &[("ACT", 1.0), ("RES", 1.0)],
    };
    gpu.dispatch(
        "layer_norm",
        "layer_norm_forward",
        consts,
        &[
            x.buf(),
            gamma.buf(),
            beta.buf(),
            y.buf(),
            stats.buf(),
            rs.buf(),
        ],
        &p,
        groups_1d(rows),
    )?;
    if y.requires_grad() {
        let (xs, gs, bs) = (x.detach(), gamma.detach(), beta.detach());
        let mut inputs = vec![x.clone(), gamma.clone(), beta.clone()];
        inputs.extend(res.cloned());
        gpu.record(
            &y,
            inputs,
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
                    .u(param_chunk(rows, cols))
                    .u(rs.off());
                let mut r = vec![None; needs.len()];
                if needs[0] || (needs.len() > 3 && needs[3]) {
                    let dx = gpu.empty("layer_norm dx", xs.shape(), false)?;
                    gpu.dispatch(
                        "layer_norm",
                        "layer_norm_backward_x",
                        consts,
                        &[
                            xs.buf(),
                            gs.buf(),
                            stats.buf(),
                            g.buf(),
                            dx.buf(),
                            bs.buf(),
                            rs.buf(),
                        ],
                        &p,
                        groups_1d(rows),
                    )?;
                    // The sum's gradient is each addend's.
                    if needs.len() > 3 && needs[3] {
                        r[3] = Some(dx.clone());
                    }
                    if needs[0] {
                        r[0] = Some(dx);
                    }
                }
                if needs[1] || needs[2] {
                    let chunks = rows.div_ceil(param_chunk(rows, cols));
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
                            rs.buf(),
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

/// Rows per invocation of `layer_norm_backward_params`: each invocation sums one column
/// over a chunk of rows, so with LOOP_CHUNK-row chunks a (65536, 32) input (the residual
/// blocks' 32-channel maps of 64 frames) had 128 invocations, one workgroup, one of
/// llvmpipe's threads. Chunks sized for ≥ 16384 invocations (64 workgroups) keep every
/// thread busy; the partial sums are then added by `sum` over ⌈rows / chunk⌉.
fn param_chunk(rows: usize, cols: usize) -> usize {
    (rows * cols / 16384).clamp(64, LOOP_CHUNK)
}
