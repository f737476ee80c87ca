//! Ops: each validates its arguments on the host, records its dispatches, and, when a tape
//! is recording and an input needs a gradient, records its backward.
//!
//! Family per file, each with its kernel in `shaders/` of the same name and its CPU
//! reference in `src/cpu/`.

mod categorical;
mod categorical_kl;
pub(crate) mod conv2d;
pub(crate) mod elementwise;
mod fused_mlp;
pub(crate) mod heads;
mod index;
mod kv_cache;
mod layer_norm;
pub(crate) mod maskgit;
mod maskgit_predict;
pub(crate) mod matmul;
mod random;
mod reduce;
pub(crate) mod rel_pos_attention;
mod returns;
mod shape;
mod softmax;
mod squared_error;
mod symlog_twohot;

pub use categorical::{
    MaskgitStep, categorical_entropy, categorical_log_prob, categorical_mode, categorical_sample,
    maskgit_merge, maskgit_step,
};
pub use categorical_kl::{KlGrad, categorical_kl, kl_loss};
pub use conv2d::{ConvSpec, DEFAULT_CHUNK_FLOATS, conv_transpose2d, conv2d, set_conv_chunk_floats};
pub use elementwise::{
    BinaryOp, UnaryOp, accumulate_into, add, binary, copy, div, fill_into, mul, sub, sum_to, unary,
    where_select,
};
pub use fused_mlp::{MlpLayer, MlpPart, Projection, fused_mlp};
pub use heads::{bernoulli_nll, multi_head_attention, twohot_mean};
pub use index::{argmax, embedding, embedding_sum, one_hot};
pub use kv_cache::kv_cache_append;
pub use layer_norm::{add_layer_norm, layer_norm, layer_norm_silu};
pub use maskgit::{
    Count, maskgit_confidence, maskgit_schedule, maskgit_select, maskgit_tokens,
    maskgit_train_counts, maskgit_train_mask,
};
pub use maskgit_predict::{Pair, PassBlock, PassWeights, maskgit_predict};
pub use matmul::{linear, linear_relu, linear_stack, matmul, shape_class as matmul_shape_class};
pub use random::{dropout, gumbel, uniform};
pub use reduce::{ReduceOp, mean_all, reduce, sum_all};
pub use rel_pos_attention::{
    RelAttention, rel_pos_attention, rel_pos_attention_ring, sinusoid_table,
};
pub use returns::{RETURN_NORM_MAX, ReturnConfig, lambda_returns, return_norm};
pub use shape::{
    CONCAT_PARTS, WRITE_PARTS, accumulate_parts, as_strided, broadcast_to, concat, permute,
    reshape, slice, split, write_slice, write_slices,
};
pub use softmax::{log_softmax, softmax};
pub use squared_error::squared_error;
pub use symlog_twohot::{TWOHOT_BINS, symlog_twohot_loss};

use super::gpu::Gpu;
use super::tensor::Tensor;
use crate::error::{Error, Result};

/// Most elements one invocation loops over. llvmpipe ends an invocation's loops after
/// 65535 iterations in total, so longer work is split into stages or pieces of this size
/// (and a row kernel with three passes over a row stays under the limit).
pub const LOOP_CHUNK: usize = 16384;

/// Contiguous row-major strides of `shape`.
pub(crate) fn strides(shape: &[usize]) -> Vec<usize> {
    let mut s = vec![1; shape.len()];
    for d in (0..shape.len().saturating_sub(1)).rev() {
        s[d] = s[d + 1] * shape[d + 1];
    }
    s
}

/// NumPy broadcasting of two shapes.
pub(crate) fn broadcast_shapes(op: &str, a: &[usize], b: &[usize]) -> Result<Vec<usize>> {
    let r = a.len().max(b.len());
    let mut out = vec![0; r];
    for i in 0..r {
        let da = if i < r - a.len() {
            1
        } else {
            a[i - (r - a.len())]
        };
        let db = if i < r - b.len() {
            1
        } else {
            b[i - (r - b.len())]
        };
        out[i] = match (da, db) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => {
                return Err(Error::Shape(format!(
                    "{op}: shapes {a:?} and {b:?} do not broadcast (dimension {i}: {da} vs {db}); \
                     each pair of trailing dimensions must be equal or one of them 1"
                )));
            }
        };
    }
    Ok(out)
}

/// Strides that read an operand of `shape` broadcast to `out` (0 along broadcast dimensions).
pub(crate) fn broadcast_strides(shape: &[usize], out: &[usize]) -> Vec<usize> {
    let st = strides(shape);
    let lead = out.len() - shape.len();
    (0..out.len())
        .map(|d| {
            if d < lead || shape[d - lead] == 1 {
                0
            } else {
                st[d - lead]
            }
        })
        .collect()
}

/// Merges adjacent dimensions that every operand walks contiguously (stride_d = stride_{d+1} ·
/// n_{d+1}, broadcast dimensions included) and drops size-1 ones, so the kernels' per-element
/// index loops run over as few dimensions as possible (an equal-shape op becomes rank 1, a
/// bias add rank 2). Returns the shape and each operand's strides; rank ≥ 1.
pub(crate) fn collapse_dims(
    shape: &[usize],
    strides: &[&[usize]],
) -> (Vec<usize>, Vec<Vec<usize>>) {
    let keep: Vec<usize> = (0..shape.len()).filter(|&d| shape[d] != 1).collect();
    let mut out_shape: Vec<usize> = Vec::new();
    let mut out_strides: Vec<Vec<usize>> = vec![Vec::new(); strides.len()];
    for &d in &keep {
        let st = |k: usize| strides[k].get(d).copied().unwrap_or(0);
        let mergeable = !out_shape.is_empty()
            && (0..strides.len()).all(|k| {
                let prev = *out_strides[k].last().unwrap_or(&0);
                prev == st(k) * shape[d]
            });
        if mergeable {
            let last = out_shape.len() - 1;
            out_shape[last] *= shape[d];
            for (k, os) in out_strides.iter_mut().enumerate() {
                let l = os.len() - 1;
                os[l] = st(k);
            }
        } else {
            out_shape.push(shape[d]);
            for (k, os) in out_strides.iter_mut().enumerate() {
                os.push(st(k));
            }
        }
    }
    if out_shape.is_empty() {
        out_shape.push(1);
        for os in &mut out_strides {
            os.push(0);
        }
    }
    (out_shape, out_strides)
}

pub(crate) fn check_rank(op: &str, shape: &[usize]) -> Result<()> {
    if shape.len() > super::params::MAX_RANK {
        return Err(Error::Shape(format!(
            "{op}: rank {} of shape {shape:?} is above the engine's maximum of {}; reshape first",
            shape.len(),
            super::params::MAX_RANK
        )));
    }
    Ok(())
}

pub(crate) fn same_gpu(op: &str, a: &Tensor, b: &Tensor) -> Result<()> {
    if !std::rc::Rc::ptr_eq(&a.gpu().0, &b.gpu().0) {
        return Err(Error::Invalid(format!(
            "{op}: `{}` and `{}` live on different devices",
            a.name(),
            b.name()
        )));
    }
    Ok(())
}

pub(crate) fn check_axis(op: &str, t: &Tensor, axis: usize) -> Result<()> {
    if axis >= t.rank() {
        return Err(Error::Invalid(format!(
            "{op}: axis {axis} is out of range for `{}` with shape {:?}",
            t.name(),
            t.shape()
        )));
    }
    Ok(())
}

/// Methods for the common ops, so model code reads `x.matmul(&w)?.add(&b)?.silu()?`.
impl Tensor {
    pub fn add(&self, o: &Tensor) -> Result<Tensor> {
        add(self, o)
    }
    pub fn sub(&self, o: &Tensor) -> Result<Tensor> {
        sub(self, o)
    }
    pub fn mul(&self, o: &Tensor) -> Result<Tensor> {
        mul(self, o)
    }
    pub fn div(&self, o: &Tensor) -> Result<Tensor> {
        div(self, o)
    }
    pub fn matmul(&self, o: &Tensor) -> Result<Tensor> {
        matmul(self, o, false, false)
    }
    pub fn exp(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Exp)
    }
    pub fn log(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Log)
    }
    pub fn tanh(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Tanh)
    }
    pub fn sigmoid(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Sigmoid)
    }
    pub fn relu(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Relu)
    }
    pub fn silu(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Silu)
    }
    pub fn square(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Square)
    }
    pub fn sqrt(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Sqrt)
    }
    pub fn abs(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Abs)
    }
    pub fn sign(&self) -> Result<Tensor> {
        unary(self, UnaryOp::Sign)
    }
    /// `a·x + b` (covers adding, subtracting and multiplying by scalars, and negation).
    pub fn affine(&self, a: f32, b: f32) -> Result<Tensor> {
        unary(self, UnaryOp::Affine(a, b))
    }
    pub fn add_scalar(&self, s: f32) -> Result<Tensor> {
        self.affine(1.0, s)
    }
    pub fn mul_scalar(&self, s: f32) -> Result<Tensor> {
        self.affine(s, 0.0)
    }
    pub fn sum(&self, axis: usize, keepdim: bool) -> Result<Tensor> {
        reduce(self, axis, ReduceOp::Sum, keepdim)
    }
    pub fn mean(&self, axis: usize, keepdim: bool) -> Result<Tensor> {
        reduce(self, axis, ReduceOp::Mean, keepdim)
    }
    pub fn max(&self, axis: usize, keepdim: bool) -> Result<Tensor> {
        reduce(self, axis, ReduceOp::Max, keepdim)
    }
    pub fn reshape(&self, shape: &[usize]) -> Result<Tensor> {
        reshape(self, shape)
    }
    pub fn permute(&self, perm: &[usize]) -> Result<Tensor> {
        permute(self, perm)
    }
}

/// Output tensor for an op over `inputs`, marked for the tape when it records.
pub(crate) fn output(gpu: &Gpu, name: &str, shape: &[usize], inputs: &[&Tensor]) -> Result<Tensor> {
    let wants = gpu.wants_grad(inputs);
    gpu.empty(name, shape, wants)
}

#[cfg(test)]
mod tests {
    use super::{broadcast_strides, collapse_dims};

    /// Offsets of every element under (shape, strides), row-major.
    fn offsets(shape: &[usize], st: &[usize]) -> Vec<usize> {
        let n: usize = shape.iter().product();
        (0..n)
            .map(|mut i| {
                let mut off = 0;
                for d in (0..shape.len()).rev() {
                    off += (i % shape[d]) * st[d];
                    i /= shape[d];
                }
                off
            })
            .collect()
    }

    #[test]
    fn collapsed_dimensions_address_the_same_elements() {
        let cases: &[(&[usize], &[usize])] = &[
            (&[2, 3, 4], &[2, 3, 4]),
            (&[2, 3, 4], &[4]),
            (&[2, 3, 4], &[3, 1]),
            (&[5, 1, 7], &[1, 1, 7]),
            (&[1, 1], &[1]),
            (&[3, 1, 2, 2], &[3, 1, 1, 2]),
            (&[4, 6], &[4, 1]),
        ];
        for (out, b) in cases {
            let (sa, sb) = (broadcast_strides(out, out), broadcast_strides(b, out));
            let (shape, st) = collapse_dims(out, &[&sa, &sb]);
            assert_eq!(offsets(&shape, &st[0]), offsets(out, &sa), "{out:?} {b:?}");
            assert_eq!(offsets(&shape, &st[1]), offsets(out, &sb), "{out:?} {b:?}");
            assert!(shape.len() <= out.len().max(1));
        }
        // Equal shapes collapse to one dimension, a bias add to two.
        let out = [4, 5, 6];
        let s = broadcast_strides(&out, &out);
        assert_eq!(collapse_dims(&out, &[&s, &s]).0, vec![120]);
        let bias = broadcast_strides(&[6], &out);
        assert_eq!(collapse_dims(&out, &[&s, &bias]).0, vec![20, 6]);
    }
}
