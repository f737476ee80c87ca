//! Softmax and log-softmax along the last axis (`shaders/softmax.wgsl`).

use super::output;
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Longest row of the row kernels (softmax, layer norm, argmax): one invocation passes over
/// a row three times, within lavapipe's 65535-iteration limit.
pub(crate) const MAX_ROW: usize = super::LOOP_CHUNK;

fn run(x: &Tensor, log: bool) -> Result<Tensor> {
    let name = if log { "log_softmax" } else { "softmax" };
    let cols = *x.shape().last().ok_or_else(|| {
        Error::Shape(format!(
            "{name} of the scalar `{}`: needs at least one axis",
            x.name()
        ))
    })?;
    if cols == 0 {
        return Err(Error::Shape(format!(
            "{name} of `{}` {:?}: empty last axis",
            x.name(),
            x.shape()
        )));
    }
    if cols > MAX_ROW {
        return Err(Error::Shape(format!(
            "{name} of `{}` {:?}: rows of {cols} are above the kernel's {MAX_ROW}",
            x.name(),
            x.shape()
        )));
    }
    let rows = x.numel() / cols;
    let gpu = x.gpu();
    let y = output(gpu, name, x.shape(), &[x])?;
    let consts = [("LOG", if log { 1.0 } else { 0.0 })];
    let p = Params::new().u(rows).u(cols).u(x.off()).u(y.off()).u(0);
    gpu.dispatch(
        "softmax",
        "softmax_forward",
        &consts,
        &[x.buf(), y.buf()],
        &p,
        groups_1d(rows),
    )?;
    if y.requires_grad() {
        let ys = y.detach();
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| {
                let gpu = g.gpu();
                let dx = gpu.empty("softmax grad", ys.shape(), false)?;
                let p = Params::new().u(rows).u(cols).u(0).u(ys.off()).u(g.off());
                gpu.dispatch(
                    "softmax",
                    "softmax_backward",
                    &consts,
                    &[ys.buf(), g.buf(), dx.buf()],
                    &p,
                    groups_1d(rows),
                )?;
                Ok(vec![Some(dx)])
            }),
        );
    }
    Ok(y)
}

pub fn softmax(x: &Tensor) -> Result<Tensor> {
    run(x, false)
}

pub fn log_softmax(x: &Tensor) -> Result<Tensor> {
    run(x, true)
}
