//! Unary, scalar, broadcasting binary and select ops (`shaders/elementwise.wgsl`), plus the
//! broadcast-reduction `sum_to` (staged `reduce` calls) their backward needs.

use super::{broadcast_shapes, broadcast_strides, check_rank, output, same_gpu};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};

/// Unary ops. Domains are the caller's business, as in IEEE arithmetic: `log` of a negative
/// value is NaN, `Powf` is defined for x > 0 only.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum UnaryOp {
    Exp,
    Log,
    Tanh,
    Sigmoid,
    Relu,
    Silu,
    Square,
    Sqrt,
    Abs,
    Sign,
    /// a·x + b
    Affine(f32, f32),
    /// clamp(x, lo, hi); gradient 1 on lo ≤ x ≤ hi
    Clamp(f32, f32),
    /// x^p for x > 0
    Powf(f32),
    /// 1/x
    Recip,
    /// ln(1 + eˣ), computed stably
    Softplus,
    /// sign(x)·ln(1 + |x|)
    Symlog,
    /// sign(x)·(e^|x| − 1), the inverse of symlog
    Symexp,
}

impl UnaryOp {
    /// (shader op code, a, b)
    pub(crate) fn code(self) -> (u32, f32, f32) {
        match self {
            UnaryOp::Exp => (0, 0.0, 0.0),
            UnaryOp::Log => (1, 0.0, 0.0),
            UnaryOp::Tanh => (2, 0.0, 0.0),
            UnaryOp::Sigmoid => (3, 0.0, 0.0),
            UnaryOp::Relu => (4, 0.0, 0.0),
            UnaryOp::Silu => (5, 0.0, 0.0),
            UnaryOp::Square => (6, 0.0, 0.0),
            UnaryOp::Sqrt => (7, 0.0, 0.0),
            UnaryOp::Abs => (8, 0.0, 0.0),
            UnaryOp::Sign => (9, 0.0, 0.0),
            UnaryOp::Affine(a, b) => (10, a, b),
            UnaryOp::Clamp(a, b) => (11, a, b),
            UnaryOp::Powf(a) => (12, a, 0.0),
            UnaryOp::Recip => (13, 0.0, 0.0),
            UnaryOp::Softplus => (14, 0.0, 0.0),
            UnaryOp::Symlog => (15, 0.0, 0.0),
            UnaryOp::Symexp => (16, 0.0, 0.0),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinaryOp {
    Add,
    Sub,
    Mul,
    Div,
    /// Gradient goes to `a` on ties.
    Maximum,
    /// Gradient goes to `a` on ties.
    Minimum,
}

impl BinaryOp {
    fn code(self) -> u32 {
        self as u32
    }
}

pub fn unary(x: &Tensor, op: UnaryOp) -> Result<Tensor> {
    if let UnaryOp::Clamp(lo, hi) = op
        && (lo.is_nan() || hi.is_nan() || lo > hi)
    {
        return Err(Error::Invalid(format!(
            "clamp of `{}`: lower bound {lo} is above upper bound {hi}",
            x.name()
        )));
    }
    let gpu = x.gpu();
    let y = output(gpu, "unary", x.shape(), &[x])?;
    let (code, a, b) = op.code();
    let n = x.numel();
    let p = Params::new().u(n).u(x.off()).u(y.off()).u(0).f(a).f(b);
    gpu.dispatch(
        "elementwise",
        "unary",
        &[("OP", code as f64)],
        &[x.buf(), y.buf()],
        &p,
        groups_1d(n),
    )?;
    if y.requires_grad() {
        let (xs, ys) = (x.clone(), y.detach());
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| Ok(vec![Some(unary_backward(&xs, &ys, g, op)?)])),
        );
    }
    Ok(y)
}

pub(super) fn unary_backward(x: &Tensor, y: &Tensor, g: &Tensor, op: UnaryOp) -> Result<Tensor> {
    let gpu = x.gpu();
    let dx = gpu.empty("unary grad", x.shape(), false)?;
    let (code, a, b) = op.code();
    let n = x.numel();
    let p = Params::new()
        .u(n)
        .u(x.off())
        .u(y.off())
        .u(g.off())
        .f(a)
        .f(b);
    gpu.dispatch(
        "elementwise",
        "unary_backward",
        &[("OP", code as f64)],
        &[x.buf(), y.buf(), g.buf(), dx.buf()],
        &p,
        groups_1d(n),
    )?;
    Ok(dx)
}

/// The uniform block of the broadcasting kernels over collapsed dimensions (see
/// `collapse_dims`) and the rank, which the kernels take as the `RANK` override constant so
/// their index loops unroll.
fn bcast_params(
    out: &[usize],
    offs: [usize; 5],
    sa: &[usize],
    sb: &[usize],
    sc: &[usize],
) -> Result<(Params, f64, [u32; 3])> {
    let n: usize = out.iter().product();
    let (shape, st) = super::collapse_dims(out, &[sa, sb, sc]);
    let p = Params::new()
        .u(n)
        .u(shape.len())
        .u(offs[0])
        .u(offs[1])
        .u(offs[2])
        .u(offs[3])
        .u(offs[4])
        .u(0)
        .arr(&shape, 1)
        .arr(&st[0], 0)
        .arr(&st[1], 0)
        .arr(&st[2], 0);
    Ok((p, shape.len() as f64, groups_1d(n)))
}

pub fn binary(a: &Tensor, b: &Tensor, op: BinaryOp) -> Result<Tensor> {
    let name = format!("{op:?}").to_lowercase();
    same_gpu(&name, a, b)?;
    let out = broadcast_shapes(&name, a.shape(), b.shape())?;
    check_rank(&name, &out)?;
    let gpu = a.gpu();
    let y = output(gpu, &name, &out, &[a, b])?;
    let (sa, sb) = (
        broadcast_strides(a.shape(), &out),
        broadcast_strides(b.shape(), &out),
    );
    let (p, rank, groups) = bcast_params(&out, [a.off(), b.off(), 0, y.off(), 0], &sa, &sb, &[])?;
    gpu.dispatch(
        "elementwise",
        "binary",
        &[("BOP", op.code() as f64), ("RANK", rank)],
        &[a.buf(), b.buf(), y.buf()],
        &p,
        groups,
    )?;
    if y.requires_grad() {
        let (ac, bc) = (a.detach(), b.detach());
        gpu.record(
            &y,
            vec![a.clone(), b.clone()],
            Box::new(move |g, needs| {
                let mut r = vec![None, None];
                for (which, need) in needs.iter().enumerate() {
                    if *need {
                        r[which] = Some(binary_grad(&ac, &bc, g, op, which)?);
                    }
                }
                Ok(r)
            }),
        );
    }
    Ok(y)
}

/// Gradient of `a op b` with respect to operand `which`, reduced to that operand's shape.
fn binary_grad(a: &Tensor, b: &Tensor, g: &Tensor, op: BinaryOp, which: usize) -> Result<Tensor> {
    let target = if which == 0 { a.shape() } else { b.shape() };
    // d(a+b)/da = 1: pass g (reduced if broadcast), no kernel.
    let full = if op == BinaryOp::Add || (op == BinaryOp::Sub && which == 0) {
        g.clone()
    } else {
        let gpu = g.gpu();
        let out = g.shape().to_vec();
        let gf = gpu.empty("binary grad", &out, false)?;
        let (sa, sb) = (
            broadcast_strides(a.shape(), &out),
            broadcast_strides(b.shape(), &out),
        );
        let (p, rank, groups) =
            bcast_params(&out, [a.off(), b.off(), 0, 0, g.off()], &sa, &sb, &[])?;
        gpu.dispatch(
            "elementwise",
            "binary_grad",
            &[
                ("BOP", op.code() as f64),
                ("WHICH", which as f64),
                ("RANK", rank),
            ],
            &[a.buf(), b.buf(), g.buf(), gf.buf()],
            &p,
            groups,
        )?;
        gf
    };
    sum_to(&full, target)
}

pub fn add(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    binary(a, b, BinaryOp::Add)
}
pub fn sub(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    binary(a, b, BinaryOp::Sub)
}
pub fn mul(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    binary(a, b, BinaryOp::Mul)
}
pub fn div(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    binary(a, b, BinaryOp::Div)
}

/// `cond ≠ 0 ? a : b`, all three broadcast together; `cond` gets no gradient.
pub fn where_select(cond: &Tensor, a: &Tensor, b: &Tensor) -> Result<Tensor> {
    same_gpu("where", cond, a)?;
    same_gpu("where", a, b)?;
    let ab = broadcast_shapes("where", a.shape(), b.shape())?;
    let out = broadcast_shapes("where", cond.shape(), &ab)?;
    check_rank("where", &out)?;
    let gpu = a.gpu();
    let y = output(gpu, "where", &out, &[a, b])?;
    let sa = broadcast_strides(a.shape(), &out);
    let sb = broadcast_strides(b.shape(), &out);
    let sc = broadcast_strides(cond.shape(), &out);
    let (p, rank, groups) = bcast_params(
        &out,
        [a.off(), b.off(), cond.off(), y.off(), 0],
        &sa,
        &sb,
        &sc,
    )?;
    gpu.dispatch(
        "elementwise",
        "select_op",
        &[("RANK", rank)],
        &[cond.buf(), a.buf(), b.buf(), y.buf()],
        &p,
        groups,
    )?;
    if y.requires_grad() {
        let c = cond.detach();
        let shapes = [a.shape().to_vec(), b.shape().to_vec()];
        gpu.record(
            &y,
            vec![a.clone(), b.clone()],
            Box::new(move |g, needs| {
                let mut r = vec![None, None];
                for (which, need) in needs.iter().enumerate() {
                    if !*need {
                        continue;
                    }
                    let gpu = g.gpu();
                    let out = g.shape().to_vec();
                    let gf = gpu.empty("where grad", &out, false)?;
                    let sc = broadcast_strides(c.shape(), &out);
                    let (p, rank, groups) =
                        bcast_params(&out, [0, 0, c.off(), 0, g.off()], &[], &[], &sc)?;
                    gpu.dispatch(
                        "elementwise",
                        "select_grad",
                        &[("WHICH", which as f64), ("RANK", rank)],
                        &[c.buf(), g.buf(), gf.buf()],
                        &p,
                        groups,
                    )?;
                    r[which] = Some(sum_to(&gf, &shapes[which])?);
                }
                Ok(r)
            }),
        );
    }
    Ok(y)
}

/// Sums `x` over the dimensions along which `shape` was broadcast to `x.shape()`.
pub fn sum_to(x: &Tensor, shape: &[usize]) -> Result<Tensor> {
    if x.shape() == shape {
        return Ok(x.clone());
    }
    let full = x.shape();
    let ok = shape.len() <= full.len()
        && shape
            .iter()
            .rev()
            .zip(full.iter().rev())
            .all(|(s, f)| *s == *f || *s == 1);
    if !ok {
        return Err(Error::Shape(format!(
            "sum_to: {shape:?} does not broadcast to {full:?}"
        )));
    }
    // One staged reduction per broadcast dimension (keepdim), then drop the leading ones.
    let lead = full.len() - shape.len();
    let mut cur = x.clone();
    for d in 0..full.len() {
        let target = if d < lead { 1 } else { shape[d - lead] };
        if target == 1 && full[d] != 1 {
            cur = super::reduce(&cur, d, super::ReduceOp::Sum, true)?;
        }
    }
    super::reshape(&cur, shape)
}

/// `dst += src` in place (same shape). Used for gradient accumulation.
pub fn accumulate_into(dst: &Tensor, src: &Tensor) -> Result<()> {
    if dst.shape() != src.shape() {
        return Err(Error::Shape(format!(
            "accumulate: `{}` {:?} += `{}` {:?} needs equal shapes",
            dst.name(),
            dst.shape(),
            src.name(),
            src.shape()
        )));
    }
    // One buffer cannot be bound read-only and read-write in one dispatch.
    let src = if dst.same_buffer(src) {
        copy(src)?
    } else {
        src.clone()
    };
    let n = dst.numel();
    let p = Params::new()
        .u(n)
        .u(src.off())
        .u(dst.off())
        .u(0)
        .f(0.0)
        .f(0.0);
    dst.gpu().dispatch(
        "elementwise",
        "accumulate",
        &[],
        &[src.buf(), dst.buf()],
        &p,
        groups_1d(n),
    )
}

/// Sets every element of `dst` to `value`, in place.
pub fn fill_into(dst: &Tensor, value: f32) -> Result<()> {
    let n = dst.numel();
    let p = Params::new().u(n).u(0).u(dst.off()).u(0).f(value).f(0.0);
    dst.gpu()
        .dispatch("elementwise", "fill", &[], &[dst.buf()], &p, groups_1d(n))
}

/// A copy into a fresh buffer (no gradient).
pub fn copy(x: &Tensor) -> Result<Tensor> {
    let y = x.gpu().empty(x.name(), x.shape(), false)?;
    let n = x.numel();
    let p = Params::new().u(n).u(x.off()).u(y.off()).u(0).f(1.0).f(0.0);
    x.gpu().dispatch(
        "elementwise",
        "unary",
        &[("OP", 10.0)],
        &[x.buf(), y.buf()],
        &p,
        groups_1d(n),
    )?;
    Ok(y)
}
