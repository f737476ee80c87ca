//! Reshape (a view), permute, slice, split, concat and broadcast, all through one strided
//! copy kernel (`shaders/strided_copy.wgsl`).

use super::{check_axis, check_rank, output, strides};
use crate::engine::params::Params;
use crate::engine::pool::GpuBuffer;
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
    let layout = ConcatLayout::new(xs, axis);
    for group in layout.groups() {
        let mut bufs: Vec<&GpuBuffer> = group.iter().map(|&i| xs[i].buf()).collect();
        bufs.resize(CONCAT_PARTS, xs[group[0]].buf());
        bufs.push(y.buf());
        let offs: Vec<usize> = group.iter().map(|&i| xs[i].off()).collect();
        layout.dispatch(&y, &group, &offs, "concat_forward", &bufs, 0)?;
    }
    if y.requires_grad() {
        let shapes: Vec<Vec<usize>> = xs.iter().map(|t| t.shape().to_vec()).collect();
        gpu.record(
            &y,
            xs.iter().map(|t| (*t).clone()).collect(),
            Box::new(move |g, needs| g.gpu().no_grad(|| layout.split(g, &shapes, needs))),
        );
    }
    Ok(y)
}

/// The most parts one `concat_forward` or `concat_backward` dispatch joins or splits: six
/// and the joined tensor are the baseline's 7 storage bindings (`variants::BASELINE`).
pub const CONCAT_PARTS: usize = 6;

/// Where each part of a concatenation lies in the joined tensor, viewed as `outer` rows
/// (the dimensions before the axis) of `width` columns (shaders/concat.wgsl).
#[derive(Clone)]
struct ConcatLayout {
    outer: usize,
    width: usize,
    /// Per part: its row width (its axis and every dimension after it) and first column.
    w: Vec<usize>,
    col: Vec<usize>,
}

impl ConcatLayout {
    fn new(xs: &[&Tensor], axis: usize) -> ConcatLayout {
        let outer: usize = xs[0].shape()[..axis].iter().product();
        let w: Vec<usize> = xs
            .iter()
            .map(|t| t.shape()[axis..].iter().product())
            .collect();
        let mut col = Vec::with_capacity(w.len());
        let mut c = 0;
        for &wi in &w {
            col.push(c);
            c += wi;
        }
        ConcatLayout {
            outer,
            width: c,
            w,
            col,
        }
    }

    /// The non-empty parts by index, in dispatch-sized groups of consecutive parts.
    fn groups(&self) -> Vec<Vec<usize>> {
        if self.outer == 0 {
            return Vec::new();
        }
        let parts: Vec<usize> = (0..self.w.len()).filter(|&i| self.w[i] > 0).collect();
        parts.chunks(CONCAT_PARTS).map(<[usize]>::to_vec).collect()
    }

    /// One dispatch of `entry` over `group`'s columns of every joined row: `offs` are the
    /// group's parts' offsets in their buffers, `bufs` the bindings after the parameters,
    /// `mask` (backward) the parts written.
    fn dispatch(
        &self,
        joined: &Tensor,
        group: &[usize],
        offs: &[usize],
        entry: &str,
        bufs: &[&GpuBuffer],
        mask: usize,
    ) -> Result<()> {
        let col0 = self.col[group[0]];
        let start: Vec<usize> = group.iter().map(|&i| self.col[i] - col0).collect();
        let w: Vec<usize> = group.iter().map(|&i| self.w[i]).collect();
        let n = self.outer * w.iter().sum::<usize>();
        let p = Params::new()
            .u(n)
            .u(self.width)
            .u(w.iter().sum())
            .u(col0)
            .u(group.len())
            .u(joined.off())
            .u(mask)
            .arr(&start, 0)
            .arr(&w, 0)
            .arr(offs, 0);
        joined.gpu().dispatch(
            "concat",
            entry,
            &[],
            bufs,
            &p,
            crate::engine::gpu::groups_1d(n),
        )
    }

    /// The gradient of each part that `needs` one, from the joined gradient `g`: one
    /// `concat_backward` dispatch per group of parts with at least one wanted.
    fn split(
        &self,
        g: &Tensor,
        shapes: &[Vec<usize>],
        needs: &[bool],
    ) -> Result<Vec<Option<Tensor>>> {
        let gpu = g.gpu();
        let grads: Vec<Option<Tensor>> = shapes
            .iter()
            .zip(needs)
            .map(|(s, &n)| n.then(|| gpu.empty("concat grad", s, false)).transpose())
            .collect::<Result<_>>()?;
        for group in self.groups() {
            // A part no gradient is wanted for binds a wanted one's buffer, unwritten.
            let Some(wanted) = group.iter().find_map(|&i| grads[i].as_ref()) else {
                continue;
            };
            let mut bufs: Vec<&GpuBuffer> = vec![g.buf()];
            let mut offs = Vec::with_capacity(group.len());
            let mut mask = 0;
            for (j, &i) in group.iter().enumerate() {
                let t = grads[i].as_ref().unwrap_or(wanted);
                bufs.push(t.buf());
                offs.push(t.off());
                mask |= usize::from(grads[i].is_some()) << j;
            }
            bufs.resize(CONCAT_PARTS + 1, wanted.buf());
            self.dispatch(g, &group, &offs, "concat_backward", &bufs, mask)?;
        }
        Ok(grads)
    }
}

/// `acc_i += g_i` for up to six (accumulator, gradient) pairs in one dispatch
/// (shaders/concat.wgsl, `accumulate_parts`): the accumulators are views into one buffer
/// (a parameter group's flat gradients) over disjoint ranges, each gradient the shape of its
/// accumulator and in another buffer. The same f32 additions as `accumulate_into` each.
pub fn accumulate_parts(pairs: &[(&Tensor, &Tensor)]) -> Result<()> {
    let Some(&(acc0, _)) = pairs.first() else {
        return Ok(());
    };
    let fits = pairs.len() <= CONCAT_PARTS
        && pairs.iter().all(|(acc, g)| {
            acc.same_buffer(acc0) && !g.same_buffer(acc0) && acc.shape() == g.shape()
        });
    let disjoint = pairs.iter().enumerate().all(|(i, (a, _))| {
        pairs[..i]
            .iter()
            .all(|(b, _)| a.off() + a.numel() <= b.off() || b.off() + b.numel() <= a.off())
    });
    if !fits || !disjoint {
        return Err(Error::Invalid(format!(
            "accumulate_parts: {} pairs must be at most {CONCAT_PARTS}, into disjoint ranges of \
             one buffer, from other buffers, shapes equal",
            pairs.len()
        )));
    }
    let (mut start, mut w, mut offs, mut dst) = (vec![], vec![], vec![], vec![]);
    let mut n = 0;
    for (acc, g) in pairs {
        start.push(n);
        w.push(g.numel());
        offs.push(g.off());
        dst.push(acc.off());
        n += g.numel();
    }
    if n == 0 {
        return Ok(());
    }
    let mut bufs: Vec<&GpuBuffer> = pairs.iter().map(|(_, g)| g.buf()).collect();
    bufs.resize(CONCAT_PARTS, pairs[0].1.buf());
    bufs.push(acc0.buf());
    let p = flat_parts_params(n, &start, &w, &offs, &dst);
    acc0.gpu().dispatch(
        "concat",
        "accumulate_parts",
        &[],
        &bufs,
        &p,
        crate::engine::gpu::groups_1d(n),
    )
}

/// Overwrites `dst[…, start..start + len, …]` along `axis` with `src` in place (len =
/// src's size on that axis; every other axis equal); no gradient. Imagination writes each
/// step's keys into its ring cache this way.
pub fn write_slice(dst: &Tensor, axis: usize, start: usize, src: &Tensor) -> Result<()> {
    check_write("write_slice", dst, axis, start, src)?;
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

fn check_write(op: &str, dst: &Tensor, axis: usize, start: usize, src: &Tensor) -> Result<()> {
    check_axis(op, dst, axis)?;
    super::same_gpu(op, dst, src)?;
    let ok = src.rank() == dst.rank()
        && (0..dst.rank()).all(|d| d == axis || src.shape()[d] == dst.shape()[d])
        && start + src.shape()[axis] <= dst.shape()[axis];
    if !ok {
        return Err(Error::Shape(format!(
            "{op}: `{}` {:?} does not fit `{}` {:?} at {start} along axis {axis}",
            src.name(),
            src.shape(),
            dst.name(),
            dst.shape()
        )));
    }
    if dst.requires_grad() {
        return Err(Error::Invalid(format!(
            "{op}: `{}` is on the tape; an in-place write would break its gradient",
            dst.name()
        )));
    }
    Ok(())
}

/// The parameters of a dispatch over parts laid one after another in its index space (`n`
/// elements in all; `accumulate_parts`, `write_parts`): part i from `start[i]`, `w[i]` wide,
/// read at `offs[i]`, written at `dst[i]` (shaders/concat.wgsl's `Concat`).
fn flat_parts_params(
    n: usize,
    start: &[usize],
    w: &[usize],
    offs: &[usize],
    dst: &[usize],
) -> Params {
    Params::new()
        .u(n)
        .u(n)
        .u(n)
        .u(0)
        .u(start.len())
        .u(0)
        .u(0)
        .arr(start, 0)
        .arr(w, 1)
        .arr(offs, 0)
        .arr(dst, 0)
}

/// The most slices one `write_slices` dispatch writes.
pub const WRITE_PARTS: usize = 3;

/// Several `write_slice`s, `(dst, axis, start, src)` each, up to `WRITE_PARTS` a dispatch
/// (`write_parts` in shaders/concat.wgsl): an imagined step's keys, values and flag go into
/// the ring cache in one dispatch instead of three. The destinations must not overlap one
/// another; the same values as each `write_slice`.
pub fn write_slices(writes: &[(&Tensor, usize, usize, &Tensor)]) -> Result<()> {
    for &(dst, axis, start, src) in writes {
        check_write("write_slices", dst, axis, start, src)?;
    }
    for group in writes.chunks(WRITE_PARTS) {
        // A source in a destination's buffer would be bound read-only and read-write.
        let copies: Vec<Option<Tensor>> = group
            .iter()
            .map(|&(_, _, _, src)| {
                if group.iter().any(|&(d, _, _, _)| d.same_buffer(src)) {
                    super::copy(src).map(Some)
                } else {
                    Ok(None)
                }
            })
            .collect::<Result<_>>()?;
        let (mut start, mut w, mut offs, mut dst, mut dst_row) =
            (vec![], vec![], vec![], vec![], vec![]);
        let mut srcs: Vec<&Tensor> = Vec::new();
        let mut dsts: Vec<&Tensor> = Vec::new();
        let mut n = 0;
        for (&(d, axis, at, src), copy) in group.iter().zip(&copies) {
            let src = copy.as_ref().unwrap_or(src);
            if src.numel() == 0 {
                continue;
            }
            // Rows: every dimension before the axis; a row: the axis and those after it.
            let inner: usize = d.shape()[axis + 1..].iter().product();
            start.push(n);
            w.push(src.shape()[axis] * inner);
            offs.push(src.off());
            dst.push(d.off() + at * inner);
            dst_row.push(d.shape()[axis] * inner);
            n += src.numel();
            srcs.push(src);
            dsts.push(d);
        }
        if n == 0 {
            continue;
        }
        let mut bufs: Vec<&GpuBuffer> = srcs.iter().map(|t| t.buf()).collect();
        bufs.resize(WRITE_PARTS, srcs[0].buf());
        let mut outs: Vec<&GpuBuffer> = dsts.iter().map(|t| t.buf()).collect();
        outs.resize(WRITE_PARTS, dsts[0].buf());
        bufs.extend(outs);
        let p = flat_parts_params(n, &start, &w, &offs, &dst).arr(&dst_row, 0);
        dsts[0].gpu().dispatch(
            "concat",
            "write_parts",
            &[],
            &bufs,
            &p,
            crate::engine::gpu::groups_1d(n),
        )?;
    }
    Ok(())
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
