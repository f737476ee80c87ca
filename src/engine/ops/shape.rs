//! Reshape (a view), permute, slice, split, concat and broadcast, all through one strided
//! copy kernel (`shaders/strided_copy.wgsl`).

use super::{check_axis, check_rank, output, strides};
use crate::engine::params::Params;
use crate::engine::tensor::{Tensor, numel};
use crate::error::{Error, Result};

/// Records `dst[view] (+)= scale · src[view]` over `shape`.
#[allow(clippy::too_many_arguments)]
fn strided(
    src: &Tensor,
    src_off: usize,
    ss: &[usize],
    dst: &Tensor,
    dst_off: usize,
    ds: &[usize],
    shape: &[usize],
    scale: f32,
    acc: bool,
) -> Result<()> {
    check_rank("strided copy", shape)?;
    // One buffer cannot be bound read-only and read-write in one dispatch.
    let src = if src.same_buffer(dst) {
        super::copy(src)?
    } else {
        src.clone()
    };
    let n = numel(shape);
    let (shape, st) = super::collapse_dims(shape, &[ss, ds]);
    let p = Params::new()
        .u(n)
        .u(shape.len())
        .u(src.off() + src_off)
        .u(dst.off() + dst_off)
        .f(scale)
        .arr(&shape, 1)
        .arr(&st[0], 0)
        .arr(&st[1], 0);
    let consts = [
        ("ACC", if acc { 1.0 } else { 0.0 }),
        ("RANK", shape.len() as f64),
    ];
    dst.gpu().dispatch(
        "strided_copy",
        "strided_copy",
        &consts,
        &[src.buf(), dst.buf()],
        &p,
        crate::engine::gpu::groups_1d(n),
    )
}

/// Same data, new shape (no copy). The element count must match.
pub fn reshape(x: &Tensor, shape: &[usize]) -> Result<Tensor> {
    if numel(shape) != x.numel() {
        return Err(Error::Shape(format!(
            "reshape of `{}` from {:?} ({} elements) to {shape:?} ({} elements)",
            x.name(),
            x.shape(),
            x.numel(),
            numel(shape)
        )));
    }
    let gpu = x.gpu();
    let wants = gpu.wants_grad(&[x]);
    let y = gpu.wrap(x.name(), x.0.buf.clone(), x.off(), shape.to_vec(), wants);
    if wants {
        let back = x.shape().to_vec();
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| Ok(vec![Some(g.reshape(&back)?)])),
        );
    }
    Ok(y)
}

/// Output dimension d is input dimension perm[d].
pub fn permute(x: &Tensor, perm: &[usize]) -> Result<Tensor> {
    let r = x.rank();
    let mut seen = vec![false; r];
    let valid = perm.len() == r
        && perm
            .iter()
            .all(|&p| p < r && !std::mem::replace(&mut seen[p], true));
    if !valid {
        return Err(Error::Invalid(format!(
            "permute of `{}` {:?}: {perm:?} is not a permutation of 0..{r}",
            x.name(),
            x.shape()
        )));
    }
    let gpu = x.gpu();
    let out: Vec<usize> = perm.iter().map(|&p| x.shape()[p]).collect();
    let y = output(gpu, "permute", &out, &[x])?;
    let xs = strides(x.shape());
    let ss: Vec<usize> = perm.iter().map(|&p| xs[p]).collect();
    strided(x, 0, &ss, &y, 0, &strides(&out), &out, 1.0, false)?;
    if y.requires_grad() {
        let mut inv = vec![0; r];
        for (d, &p) in perm.iter().enumerate() {
            inv[p] = d;
        }
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| Ok(vec![Some(g.permute(&inv)?)])),
        );
    }
    Ok(y)
}

/// Elements `start..start+len` of `axis`.
pub fn slice(x: &Tensor, axis: usize, start: usize, len: usize) -> Result<Tensor> {
    check_axis("slice", x, axis)?;
    if start + len > x.shape()[axis] {
        return Err(Error::Invalid(format!(
            "slice of `{}` {:?}: {start}..{} is outside axis {axis} of length {}",
            x.name(),
            x.shape(),
            start + len,
            x.shape()[axis]
        )));
    }
    let gpu = x.gpu();
    let mut out = x.shape().to_vec();
    out[axis] = len;
    let xs = strides(x.shape());
    // A slice of the leading axes is contiguous: a view, no copy.
    let contiguous = x.shape()[..axis].iter().all(|&d| d == 1);
    let y = if contiguous {
        let wants = gpu.wants_grad(&[x]);
        gpu.wrap(
            "slice",
            x.0.buf.clone(),
            x.off() + start * xs[axis],
            out.clone(),
            wants,
        )
    } else {
        let y = output(gpu, "slice", &out, &[x])?;
        strided(
            x,
            start * xs[axis],
            &xs,
            &y,
            0,
            &strides(&out),
            &out,
            1.0,
            false,
        )?;
        y
    };
    if y.requires_grad() {
        let full = x.shape().to_vec();
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| {
                let dx = g.gpu().zeros(&full)?;
                let fs = strides(&full);
                strided(
                    g,
                    0,
                    &strides(g.shape()),
                    &dx,
                    start * fs[axis],
                    &fs,
                    g.shape(),
                    1.0,
                    true,
                )?;
                Ok(vec![Some(dx)])
            }),
        );
    }
    Ok(y)
}

/// Splits `axis` into pieces of the given sizes (which must add up to its length).
pub fn split(x: &Tensor, axis: usize, sizes: &[usize]) -> Result<Vec<Tensor>> {
    check_axis("split", x, axis)?;
    if sizes.iter().sum::<usize>() != x.shape()[axis] {
        return Err(Error::Invalid(format!(
            "split of `{}` {:?}: sizes {sizes:?} do not add up to axis {axis} of length {}",
            x.name(),
            x.shape(),
            x.shape()[axis]
        )));
    }
    let mut start = 0;
    let mut parts = Vec::with_capacity(sizes.len());
    for &s in sizes {
        parts.push(slice(x, axis, start, s)?);
        start += s;
    }
    Ok(parts)
}

/// Joins tensors along `axis`; every other dimension must agree.
pub fn concat(xs: &[&Tensor], axis: usize) -> Result<Tensor> {
    let first = xs
        .first()
        .ok_or_else(|| Error::Invalid("concat of an empty list".into()))?;
    check_axis("concat", first, axis)?;
    for t in xs {
        super::same_gpu("concat", first, t)?;
        let ok = t.rank() == first.rank()
            && (0..t.rank()).all(|d| d == axis || t.shape()[d] == first.shape()[d]);
        if !ok {
            return Err(Error::Shape(format!(
                "concat along axis {axis}: `{}` {:?} does not match `{}` {:?} off that axis",
                t.name(),
                t.shape(),
                first.name(),
                first.shape()
            )));
        }
    }
    let gpu = first.gpu();
    let mut out = first.shape().to_vec();
    out[axis] = xs.iter().map(|t| t.shape()[axis]).sum();
    let y = output(gpu, "concat", &out, xs)?;
    let ys = strides(&out);
    let mut start = 0;
    let mut sizes = Vec::with_capacity(xs.len());
    for t in xs {
        strided(
            t,
            0,
            &strides(t.shape()),
            &y,
            start * ys[axis],
            &ys,
            t.shape(),
            1.0,
            false,
        )?;
        start += t.shape()[axis];
        sizes.push(t.shape()[axis]);
    }
    if y.requires_grad() {
        gpu.record(
            &y,
            xs.iter().map(|t| (*t).clone()).collect(),
            Box::new(move |g, needs| {
                let gpu = g.gpu();
                gpu.no_grad(|| {
                    let parts = split(g, axis, &sizes)?;
                    Ok(parts
                        .into_iter()
                        .zip(needs)
                        .map(|(p, n)| n.then_some(p))
                        .collect())
                })
            }),
        );
    }
    Ok(y)
}

/// Overwrites `dst[…, start..start + len, …]` along `axis` with `src` in place (len =
/// src's size on that axis; every other axis equal); no gradient. Imagination writes each
/// step's keys into its ring cache this way.
pub fn write_slice(dst: &Tensor, axis: usize, start: usize, src: &Tensor) -> Result<()> {
    check_axis("write_slice", dst, axis)?;
    super::same_gpu("write_slice", dst, src)?;
    let ok = src.rank() == dst.rank()
        && (0..dst.rank()).all(|d| d == axis || src.shape()[d] == dst.shape()[d])
        && start + src.shape()[axis] <= dst.shape()[axis];
    if !ok {
        return Err(Error::Shape(format!(
            "write_slice: `{}` {:?} does not fit `{}` {:?} at {start} along axis {axis}",
            src.name(),
            src.shape(),
            dst.name(),
            dst.shape()
        )));
    }
    if dst.requires_grad() {
        return Err(Error::Invalid(format!(
            "write_slice: `{}` is on the tape; an in-place write would break its gradient",
            dst.name()
        )));
    }
    let ds = strides(dst.shape());
    strided(
        src,
        0,
        &strides(src.shape()),
        dst,
        start * ds[axis],
        &ds,
        src.shape(),
        1.0,
        false,
    )
}

/// `scale · x` broadcast to `shape` (x's dimensions are 1 or equal); no gradient recorded.
pub(crate) fn broadcast_scaled(x: &Tensor, shape: &[usize], scale: f32) -> Result<Tensor> {
    let ss = super::broadcast_strides(x.shape(), shape);
    let y = x.gpu().empty("broadcast", shape, false)?;
    strided(x, 0, &ss, &y, 0, &strides(shape), shape, scale, false)?;
    Ok(y)
}

/// `x` broadcast to `shape`, with gradient (summed back).
pub fn broadcast_to(x: &Tensor, shape: &[usize]) -> Result<Tensor> {
    let _ = super::broadcast_shapes("broadcast_to", x.shape(), shape)?;
    let gpu = x.gpu();
    let y = broadcast_scaled(x, shape, 1.0)?;
    if gpu.wants_grad(&[x]) {
        let y = gpu.wrap("broadcast", y.0.buf.clone(), y.off(), shape.to_vec(), true);
        let back = x.shape().to_vec();
        gpu.record(
            &y,
            vec![x.clone()],
            Box::new(move |g, _| Ok(vec![Some(super::sum_to(g, &back)?)])),
        );
        return Ok(y);
    }
    Ok(y)
}

/// A copy of the strided view of `x` (read as flat): element i of `shape` is
/// x[offset + Σ i_d·strides_d]. Views may overlap (sliding windows: the imagination caches)
/// or skip (every k-th row). No gradient: it serves detached data only.
pub fn as_strided(x: &Tensor, shape: &[usize], strides: &[usize], offset: usize) -> Result<Tensor> {
    let last = shape
        .iter()
        .zip(strides)
        .map(|(n, s)| n.saturating_sub(1) * s)
        .sum::<usize>()
        + offset;
    if shape.len() != strides.len() || (numel(shape) > 0 && last >= x.numel()) {
        return Err(Error::Shape(format!(
            "as_strided: view {shape:?} with strides {strides:?} at {offset} reaches element {last} of a tensor of {}",
            x.numel()
        )));
    }
    let out = x.gpu().empty("as_strided", shape, false)?;
    strided(
        x,
        offset,
        strides,
        &out,
        0,
        &super::strides(shape),
        shape,
        1.0,
        false,
    )?;
    Ok(out)
}
