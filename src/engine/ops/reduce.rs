//! Sum, mean and max along one axis (`shaders/reduce.wgsl`).

use super::{LOOP_CHUNK, check_axis, output};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::Result;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ReduceOp {
    Sum,
    Mean,
    /// Gradient to the first maximum.
    Max,
}

/// (outer, len, inner) of `shape` around `axis`.
pub(crate) fn split_axis(shape: &[usize], axis: usize) -> (usize, usize, usize) {
    let outer = shape[..axis].iter().product();
    let inner = shape[axis + 1..].iter().product();
    (outer, shape[axis], inner)
}

/// Reduces `axis`; with `keepdim` the axis stays with length 1.
pub fn reduce(x: &Tensor, axis: usize, op: ReduceOp, keepdim: bool) -> Result<Tensor> {
    check_axis("reduce", x, axis)?;
    let (outer, len, inner) = split_axis(x.shape(), axis);
    let mut out_shape = x.shape().to_vec();
    if keepdim {
        out_shape[axis] = 1;
    } else {
        out_shape.remove(axis);
    }
    if len == 0 {
        return Err(crate::error::Error::Shape(format!(
            "reduce of `{}` {:?} along empty axis {axis}",
            x.name(),
            x.shape()
        )));
    }
    let gpu = x.gpu();
    let y = output(gpu, "reduce", &out_shape, &[x])?;
    // Stages of at most LOOP_CHUNK elements per invocation until one chunk is left.
    let mut cur = x.detach();
    let mut cur_len = len;
    loop {
        let nch = cur_len.div_ceil(LOOP_CHUNK);
        let last = nch == 1;
        let dst = if last {
            y.clone()
        } else {
            gpu.empty("reduce partial", &[outer, nch, inner], false)?
        };
        // Mean: sum every stage, divide by the full length in the last.
        let code = match (op, last) {
            (ReduceOp::Mean, false) => ReduceOp::Sum as u32,
            _ => op as u32,
        };
        let p = Params::new()
            .u(outer)
            .u(cur_len)
            .u(inner)
            .u(cur.off())
            .u(dst.off())
            .u(0)
            .u(LOOP_CHUNK)
            .f(len as f32);
        gpu.dispatch(
            "reduce",
            "reduce_axis",
            &[("OP", code as f64)],
            &[cur.buf(), dst.buf()],
            &p,
            groups_1d(outer * nch * inner),
        )?;
        if last {
            break;
        }
        cur = dst;
        cur_len = nch;
    }
    if op == ReduceOp::Max && len > LOOP_CHUNK && y.requires_grad() {
        return Err(crate::error::Error::Shape(format!(
            "max of `{}` {:?} along axis {axis} of length {len}: its gradient kernel takes at              most {LOOP_CHUNK}; reshape the axis into pieces and take the max twice",
            x.name(),
            x.shape()
        )));
    }
    if y.requires_grad() {
        let xs = x.detach();
        let x_shape = x.shape().to_vec();
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| {
                let dx = match op {
                    ReduceOp::Sum | ReduceOp::Mean => {
                        let mut kept = x_shape.clone();
                        kept[axis] = 1;
                        let g = g.reshape(&kept)?;
                        let scale = if op == ReduceOp::Mean {
                            1.0 / len as f32
                        } else {
                            1.0
                        };
                        super::shape::broadcast_scaled(&g, &x_shape, scale)?
                    }
                    ReduceOp::Max => {
                        let gpu = g.gpu();
                        let dx = gpu.empty("max grad", &x_shape, false)?;
                        let p = Params::new()
                            .u(outer)
                            .u(len)
                            .u(inner)
                            .u(xs.off())
                            .u(0)
                            .u(g.off())
                            .u(len)
                            .f(1.0);
                        gpu.dispatch(
                            "reduce",
                            "max_backward",
                            &[],
                            &[xs.buf(), g.buf(), dx.buf()],
                            &p,
                            groups_1d(outer * inner),
                        )?;
                        dx
                    }
                };
                Ok(vec![Some(dx)])
            }),
        );
    }
    Ok(y)
}

/// Sum of every element, shape `[1]`.
pub fn sum_all(x: &Tensor) -> Result<Tensor> {
    x.reshape(&[x.numel()])?.sum(0, true)
}

/// Mean of every element, shape `[1]`.
pub fn mean_all(x: &Tensor) -> Result<Tensor> {
    x.reshape(&[x.numel()])?.mean(0, true)
}
