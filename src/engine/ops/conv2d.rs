//! 2-D convolution and transposed convolution in NHWC (`shaders/conv2d.wgsl`; spec
//! emerald.md §3). Layouts: x (B, H, W, Cin), weights (K, K, Cin, Cout), bias (Cout); NHWC
//! suits the 4×4×1024 latent read as tokens. A 1×1 convolution runs as a matmul.
//!
//! Three variants (the `conv` family, `engine::variants`). `implicit`: the patch matrix is
//! never written — `matmul_shuffle.wgsl`'s `conv_implicit` addresses A's loads into the
//! image — for the forward pass (bias in the store), both weight gradients (the transposed
//! patch matrix, K split over workgroups) and the transposed convolution's input gradient.
//! `packed`: the same products on `matmul_packed`'s core, each chunk's patches packed
//! straight from the image into its uniform tiles (`matmul_pack.wgsl`'s `conv_pack`).
//! `im2col`: im2col + the matmul (the variant its shape class selects), over chunks of
//! frames whose patch matrix fits [`DEFAULT_CHUNK_FLOATS`]. A strided convolution's input
//! gradient and a transposed convolution's forward pass are the matmul then col2im, except
//! under `implicit` and `packed` at ≤ 16 channels each way, where `conv_transpose_gather`
//! computes them in the gather form (each output pixel reads only the taps that cover it:
//! no patch matrix, no multiplication by the zeros of a stride). One tape node per call:
//! the backward rebuilds what it needs instead of keeping patches, so a 1024-frame batch
//! holds at most one chunk of patches at a time, not K²/s² copies of every activation.

use super::{LOOP_CHUNK, same_gpu};
use crate::engine::gpu::groups_1d;
use crate::engine::params::Params;
use crate::engine::tensor::Tensor;
use crate::error::{Error, Result};
use std::cell::Cell;

/// Kernel size, stride and padding (top, bottom, left, right).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvSpec {
    pub k: usize,
    pub stride: usize,
    pub pad: [usize; 4],
}

impl ConvSpec {
    /// Symmetric padding `p` on every side (k4 s2 p1 halves the size).
    pub fn new(k: usize, stride: usize, p: usize) -> ConvSpec {
        ConvSpec {
            k,
            stride,
            pad: [p; 4],
        }
    }
    /// TensorFlow-style "same" padding: total k − s split with the extra row/column at the
    /// bottom/right (k4 s2: 1 top/left, 2 bottom/right, as TWISTER's encoder).
    pub fn same(k: usize, stride: usize) -> ConvSpec {
        let total = k.saturating_sub(stride);
        let lo = total / 2;
        ConvSpec {
            k,
            stride,
            pad: [lo, total - lo, lo, total - lo],
        }
    }
    fn out_size(&self, h: usize, w: usize) -> Option<(usize, usize)> {
        let hh = (h + self.pad[0] + self.pad[1]).checked_sub(self.k)? / self.stride + 1;
        let ww = (w + self.pad[2] + self.pad[3]).checked_sub(self.k)? / self.stride + 1;
        Some((hh, ww))
    }
}

thread_local! {
    static CHUNK_FLOATS: Cell<usize> = const { Cell::new(DEFAULT_CHUNK_FLOATS) };
}

/// Largest patch matrix one chunk of frames builds (8 M floats, 32 MiB): far under any
/// adapter's binding limit, large enough for the GEMM to run at full speed, and the only
/// extra memory a convolution holds (the backward rebuilds its patches instead of keeping them).
pub const DEFAULT_CHUNK_FLOATS: usize = 8 << 20;

/// Sets the patch-matrix budget per chunk on this thread (tests use a small one to exercise
/// several chunks on small shapes); returns the previous value.
#[doc(hidden)]
pub fn set_conv_chunk_floats(n: usize) -> usize {
    CHUNK_FLOATS.with(|c| c.replace(n.max(1)))
}

/// Frame ranges (start, len) whose patch matrices of `per_frame` floats fit one chunk.
fn frame_chunks(frames: usize, per_frame: usize) -> Vec<(usize, usize)> {
    let budget = CHUNK_FLOATS.with(Cell::get);
    let step = (budget / per_frame.max(1)).clamp(1, frames.max(1));
    (0..frames)
        .step_by(step)
        .map(|f| (f, step.min(frames - f)))
        .collect()
}

/// A big grid (h_b, w_b) with `c` channels and the small grid a K×K, stride-s window with
/// padding (top, left) makes of it (see the shader).
#[derive(Clone, Copy)]
struct Geom {
    h_b: usize,
    w_b: usize,
    c: usize,
    h_s: usize,
    w_s: usize,
    k: usize,
    stride: usize,
    pad_h: usize,
    pad_w: usize,
}

impl Geom {
    fn patch(&self) -> usize {
        self.k * self.k * self.c
    }
    /// (M, K, N) of the patch matrix of `big` (F, h_b, w_b, C) — (F·h_s·w_s, K·K·C), or its
    /// transpose with `trans` — times `b`, which must be (K, N).
    fn product(
        &self,
        big: &Tensor,
        b: &Tensor,
        trans: bool,
        variant: &str,
    ) -> Result<(usize, usize, usize)> {
        let q = big.shape()[0] * self.h_s * self.w_s;
        let (m, k) = if trans {
            (self.patch(), q)
        } else {
            (q, self.patch())
        };
        match *b.shape() {
            [bk, n] if bk == k => Ok((m, k, n)),
            _ => Err(Error::Shape(format!(
                "conv ({variant}): B {:?} must be ({k}, N)",
                b.shape()
            ))),
        }
    }
    /// The shader's override constants: the geometry is compiled into the pipeline.
    fn consts(&self) -> [(&'static str, f64); 9] {
        self.consts_named(["HB", "WB", "C", "HS", "WS", "K", "STRIDE", "PAD_H", "PAD_W"])
    }
    /// The same under the names a shader gives them (h_b, w_b, c, h_s, w_s, k, stride,
    /// pad_h, pad_w in that order).
    fn consts_named(&self, names: [&'static str; 9]) -> [(&'static str, f64); 9] {
        let v = [
            self.h_b,
            self.w_b,
            self.c,
            self.h_s,
            self.w_s,
            self.k,
            self.stride,
            self.pad_h,
            self.pad_w,
        ];
        std::array::from_fn(|i| (names[i], v[i] as f64))
    }
    /// im2col's and col2im's uniform block; `off_bias` is col2im's bias (0 without one).
    fn params(&self, frames: usize, src: &Tensor, out: &Tensor, off_bias: usize) -> Params {
        Params::new()
            .u(frames)
            .u(self.h_b)
            .u(self.w_b)
            .u(self.c)
            .u(self.h_s)
            .u(self.w_s)
            .u(self.k)
            .u(self.stride)
            .u(self.pad_h)
            .u(self.pad_w)
            .u(src.off())
            .u(out.off())
            .u(off_bias)
    }
}

/// big (F, h_b, w_b, C) → patches (F·h_s·w_s, K·K·C).
fn im2col(big: &Tensor, g: &Geom) -> Result<Tensor> {
    let frames = big.shape()[0];
    let gpu = big.gpu();
    let col = gpu.empty("im2col", &[frames * g.h_s * g.w_s, g.patch()], false)?;
    gpu.dispatch(
        "conv2d",
        "im2col",
        &g.consts(),
        &[big.buf(), col.buf()],
        &g.params(frames, big, &col, 0),
        groups_1d(col.numel()),
    )?;
    Ok(col)
}

/// patches (F·h_s·w_s, K·K·C) → big (F, h_b, w_b, C), overlapping patches summed, `bias`
/// (C) added in the store.
fn col2im(col: &Tensor, frames: usize, g: &Geom, bias: Option<&Tensor>) -> Result<Tensor> {
    let gpu = col.gpu();
    let big = gpu.empty("col2im", &[frames, g.h_b, g.w_b, g.c], false)?;
    let mut consts = g.consts().to_vec();
    if bias.is_some() {
        // Only a biased pipeline names BIAS, so the unbiased keep their catalogue entries.
        consts.push(("BIAS", 1.0));
    }
    // Without a bias the patches are bound in its place (the kernel does not read them).
    let bufs = [col.buf(), big.buf(), bias.unwrap_or(col).buf()];
    gpu.dispatch(
        "conv2d",
        "col2im",
        &consts,
        &bufs,
        &g.params(frames, col, &big, bias.map_or(0, Tensor::off)),
        groups_1d(big.numel()),
    )?;
    Ok(big)
}

/// Widest big-grid channels (CB, four vec4s of sums a lane) and small-grid channels (CS)
/// `conv_transpose_gather` takes; wider layers keep the matmul and col2im, which run well
/// where a patch matrix row is long.
const GATHER_MAX_CB: usize = 16;
const GATHER_MAX_CS: usize = 16;
/// The block form's neighbourhood registers (`conv_transpose_block`'s MAXNB) and its vec4s of
/// sums (BJ · CB4, its `bacc`).
const GATHER_BLOCK_VALUES: usize = 256;
const GATHER_BLOCK_SUMS: usize = 16;

/// The gather form of col2im ∘ matmul (`shaders/conv_transpose.wgsl`, the `implicit` and
/// `packed` variants): `small` (F, h_s, w_s, CS) and the weights `w` over the window
/// (K·K·CB·CS floats, contiguous: (K, K, CS, CB) with `wt`, a transposed convolution's,
/// else (K, K, CB, CS), a convolution's) → the big grid (F, h_b, w_b, CB = g.c), `bias` (CB)
/// added. No patch matrix is written: at 8 and 3 channels the matmul's (F·h_s·w_s, K²·CB)
/// product, store-bound at K = CS, and col2im's pass over it were most of the `learn`
/// model's 64×64 and 32×32 layers. `None` where the channels are wider than it takes.
fn conv_transpose_gather(
    small: &Tensor,
    g: &Geom,
    w: &Tensor,
    wt: bool,
    bias: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    let (frames, cs, cb) = (small.shape()[0], small.shape()[3], g.c);
    if cs > GATHER_MAX_CS
        || cb > GATHER_MAX_CB
        || g.w_b < g.stride
        || w.numel() != g.k * g.k * cs * cb
    {
        return Ok(None);
    }
    let gpu = small.gpu();
    let big = gpu.empty("conv gather", &[frames, g.h_b, g.w_b, cb], false)?;
    let mut consts = g
        .consts_named([
            "HB", "WB", "CB", "HS", "WS", "K", "STRIDE", "PAD_H", "PAD_W",
        ])
        .to_vec();
    consts.extend([
        ("CS", cs as f64),
        ("WT", f64::from(u8::from(wt))),
        ("BIAS", f64::from(u8::from(bias.is_some()))),
    ]);
    // The block form where its neighbourhood fits: a lane per STRIDE × STRIDE block.
    let taps = g.k.div_ceil(g.stride);
    let span = |pad: usize| pad.div_ceil(g.stride) - pad / g.stride + taps;
    let (nj, ni) = (g.w_b / g.stride, g.h_b / g.stride);
    // Blocks a lane: the most of 4, 2, 1 that divides the row's and fits the registers
    // (neighbouring blocks' neighbourhoods overlap, so each more block costs a column).
    let nb_values = |bj: usize| span(g.pad_h) * (span(g.pad_w) + bj - 1) * cs;
    let bj = [4, 2, 1]
        .into_iter()
        .find(|&bj| {
            nj.is_multiple_of(bj)
                && nb_values(bj) <= GATHER_BLOCK_VALUES
                && bj * cb.div_ceil(4) <= GATHER_BLOCK_SUMS
        })
        .unwrap_or(1);
    let block = g.stride == 2
        && g.h_b.is_multiple_of(g.stride)
        && g.w_b.is_multiple_of(g.stride)
        && nb_values(bj) <= GATHER_BLOCK_VALUES;
    // (entry point, workgroup rows, workgroups along x): lanes in workgroups of a multiple
    // of 8, at most 32 (the `implicit` variant's declared invocations).
    let (entry, rows, gx) = if block {
        let lanes = nj / bj;
        let wgx = lanes.next_multiple_of(8).min(32);
        consts.extend([
            ("WGX", wgx as f64),
            ("BJ", bj as f64),
            ("NJ", nj as f64),
            ("NI", ni as f64),
        ]);
        ("conv_transpose_block", frames * ni, lanes.div_ceil(wgx))
    } else {
        // A lane per pixel of one row's phase (a 64-wide row's phase is 32).
        let phase_px = g.w_b.div_ceil(g.stride);
        let wgx = phase_px.next_multiple_of(8).min(32);
        consts.push(("WGX", wgx as f64));
        (
            "conv_transpose_gather",
            frames * g.h_b,
            g.stride * phase_px.div_ceil(wgx),
        )
    };
    let (bias_buf, bias_off) = bias.map_or((w.buf(), 0), |t| (t.buf(), t.off()));
    for row0 in (0..rows).step_by(65535) {
        let n = (rows - row0).min(65535);
        let params = Params::new()
            .u(row0)
            .u(small.off())
            .u(w.off())
            .u(bias_off)
            .u(big.off());
        gpu.dispatch(
            "conv_transpose",
            entry,
            &consts,
            &[small.buf(), w.buf(), bias_buf, big.buf()],
            &params,
            [gx as u32, n as u32, 1],
        )?;
    }
    Ok(Some(big))
}

/// Longest K one workgroup of `conv_implicit` loops over: K / 8 iterations, well inside
/// lavapipe's 65 535 per invocation.
const IMPLICIT_MAX_K: usize = 1 << 18;
/// Most partial-product floats a split weight gradient writes before they are summed.
const IMPLICIT_PARTIALS: usize = 4 << 20;
/// Rows of C one `conv_implicit` dispatch takes (its grid's y stays under 65 535).
const IMPLICIT_MAX_ROWS: usize = 65535 * 32;

/// The `implicit` variant's GEMM (`matmul_shuffle.wgsl`, `conv_implicit`): the patch matrix
/// of `big` (F, h_b, w_b, C), (F·h_s·w_s, K·K·C), times `b`, without writing the patches;
/// `trans`: its transpose times `b` (a weight gradient), split over K and summed. `b` is
/// (K, N) contiguous; `bias` (N) is added in the store (not with `trans`). `None` when the
/// product is too large for one dispatch (the caller takes the im2col path).
fn implicit_gemm(
    big: &Tensor,
    g: &Geom,
    b: &Tensor,
    trans: bool,
    bias: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    let gpu = big.gpu();
    let (m, k, n) = g.product(big, b, trans, "implicit")?;
    let rows = super::matmul::SHUFFLE_ROWS;
    let wgy = m.div_ceil(rows).next_power_of_two().min(4);
    // Products at most NARROW_N wide: one column per lane, 8 columns per SIMD group.
    let narrow = n <= super::matmul::NARROW_N;
    let cols = if narrow { 8 } else { 32 };
    let grid = n.div_ceil(cols) * m.div_ceil(rows * wgy);
    // Split K over workgroup z until the grid has ~32 workgroups (a weight gradient's
    // (K·K·C, Cout) alone may be one), each at least 1 024 long and at most the loop limit.
    let least = k.div_ceil(IMPLICIT_MAX_K);
    let splits = if trans {
        32usize
            .div_ceil(grid)
            .min(k.div_ceil(1024))
            .min(IMPLICIT_PARTIALS / (m * n).max(1))
            .max(least)
    } else {
        least
    };
    if m == 0
        || n == 0
        || k == 0
        || m > IMPLICIT_MAX_ROWS
        || splits > 65535
        || (splits > 1 && (!trans || splits * m * n > IMPLICIT_PARTIALS))
    {
        return Ok(None);
    }
    let kper = k.div_ceil(splits);
    let c = gpu.empty("conv implicit", &[splits, m, n], false)?;
    let b4 = n.is_multiple_of(4) && b.off().is_multiple_of(4);
    let s = super::matmul::Strided {
        k,
        batch: splits,
        off_a: big.off(),
        off_b: b.off(),
        off_c: c.off(),
        a_sb: kper,
        b_sk: n,
        b_sn: 1,
        ..super::matmul::Strided::plain(m, n)
    };
    let bias = bias.filter(|_| !trans);
    let (bias_buf, bias_off) = bias.map_or((big.buf(), 0), |t| (t.buf(), t.off()));
    let mut consts = g
        .consts_named([
            "HB", "WB", "GC", "HS", "WS", "KS", "STRIDE", "PAD_H", "PAD_W",
        ])
        .to_vec();
    consts.extend([
        ("TRANS", f64::from(u8::from(trans))),
        ("WGY", wgy as f64),
        ("BIAS", f64::from(u8::from(bias.is_some()))),
    ]);
    gpu.dispatch(
        "matmul_shuffle",
        if narrow {
            "conv_implicit_n1"
        } else if b4 {
            "conv_implicit_b4"
        } else {
            "conv_implicit"
        },
        &consts,
        &[big.buf(), b.buf(), c.buf(), bias_buf],
        &s.shuffle_params(bias_off),
        [
            n.div_ceil(cols) as u32,
            m.div_ceil(rows * wgy) as u32,
            splits as u32,
        ],
    )?;
    Ok(Some(if splits == 1 {
        c.reshape(&[m, n])?
    } else {
        c.reshape(&[splits, m * n])?
            .sum(0, false)?
            .reshape(&[m, n])?
    }))
}

/// How a convolution's patch-matrix products run: the `conv` family's variants.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Path {
    Im2col,
    Implicit,
    Packed,
}

fn conv_path(variant: &str) -> Result<Path> {
    match variant {
        "implicit" => Ok(Path::Implicit),
        "packed" => Ok(Path::Packed),
        "im2col" => Ok(Path::Im2col),
        v => Err(Error::Invalid(format!(
            "conv2d: no variant `{v}` (im2col, implicit, packed)"
        ))),
    }
}

/// The patch matrix of `big` (or its transpose, `trans`) times `b` without writing the
/// patches, by `path`: `implicit_gemm` or `packed_gemm`. `packed` takes `implicit_gemm`
/// for products of at most 32 columns — the 32-channel convolutions, where a workgroup of
/// `matmul_packed` is one 8-lane SIMD group and implicit was 1.1–1.25× faster on lavapipe
/// (examples/conv_variants, BENCHMARKS.md issue 25) — and where its tiles would not fit.
/// `None`: the caller takes the im2col path.
fn patch_gemm(
    path: Path,
    big: &Tensor,
    g: &Geom,
    b: &Tensor,
    trans: bool,
    bias: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    match path {
        Path::Im2col => Ok(None),
        Path::Packed if b.shape().get(1).is_some_and(|&n| n > PACKED_MIN_N) => {
            match packed_gemm(big, g, b, trans, bias)? {
                Some(c) => Ok(Some(c)),
                None => implicit_gemm(big, g, b, trans, bias),
            }
        }
        Path::Packed | Path::Implicit => implicit_gemm(big, g, b, trans, bias),
    }
}

/// Columns of C up to which `packed` takes `implicit_gemm` (see `patch_gemm`).
const PACKED_MIN_N: usize = 32;

/// The `packed` variant's GEMM: `implicit_gemm`'s product on `matmul_packed`'s core. Per
/// chunk of frames (patches within the im2col chunk budget), `conv_pack` packs the chunk's
/// patch matrix (or its transpose) straight from the image into the uniform tiles that
/// `matmul_packed` reads; B is packed by `matmul_pack` (the weights once; a weight
/// gradient's dy per chunk, the chunks' products added into C). `bias` (N) is added after
/// (not with `trans`). `None` when a chunk's tiles would exceed the largest binding.
fn packed_gemm(
    big: &Tensor,
    g: &Geom,
    b: &Tensor,
    trans: bool,
    bias: Option<&Tensor>,
) -> Result<Option<Tensor>> {
    use super::matmul::{PackSrc, PackedTiles, pack_operand, packed_blocks};
    let gpu = big.gpu();
    let frames = big.shape()[0];
    let per = g.h_s * g.w_s;
    let (m, k, n) = g.product(big, b, trans, "packed")?;
    if m == 0 || n == 0 || k == 0 {
        return Ok(None);
    }
    let chunks = frame_chunks(frames, per * g.patch());
    // (rows of C, K) of one chunk's product, and its tiling.
    let part = |fb: usize| {
        let (mc, kc) = if trans { (m, fb * per) } else { (fb * per, k) };
        (mc, kc, PackedTiles::new(mc, kc, n))
    };
    let limit = gpu.max_tensor_bytes().0 as usize;
    if chunks.iter().any(|&(_, fb)| {
        let (fa, fbf) = part(fb).2.floats(1, 1);
        fa.max(fbf) * 4 > limit
    }) {
        return Ok(None);
    }
    let c = gpu.empty("conv packed", &[m, n], false)?;
    let mut consts = g
        .consts_named([
            "HB", "WB", "GC", "HS", "WS", "KS", "STRIDE", "PAD_H", "PAD_W",
        ])
        .to_vec();
    consts.push(("TRANS", f64::from(u8::from(trans))));
    let frame_len = g.h_b * g.w_b * g.c;
    // B's rows of one chunk: its dy (trans) or the weights, whose tiles depend on K and N
    // only and are packed once for every chunk.
    let pack_b = |f0: usize, rows_k: usize, t: &PackedTiles| -> Result<_> {
        let buf = gpu.alloc("conv packed B", t.floats(1, 1).1, false)?;
        let rows = PackSrc {
            rows: rows_k,
            cols: n,
            off: b.off() + if trans { f0 * per * n } else { 0 },
            sb: 0,
            sr: n,
            sc: 1,
            batch: 1,
        };
        pack_operand("matmul_pack", &[], b, &buf, &rows, t, false)?;
        Ok(buf)
    };
    let weights = match (trans, chunks.first()) {
        (false, Some(&(_, fb))) => Some(pack_b(0, k, &part(fb).2)?),
        _ => None,
    };
    for (i, &(f0, fb)) in chunks.iter().enumerate() {
        let (mc, kc, t) = part(fb);
        let pa = gpu.alloc("conv packed A", t.floats(1, 1).0, false)?;
        let patches = PackSrc {
            rows: mc,
            cols: kc,
            off: big.off() + f0 * frame_len,
            sb: 0,
            sr: 0,
            sc: 0,
            batch: 1,
        };
        pack_operand("conv_pack", &consts, big, &pa, &patches, &t, true)?;
        let fresh;
        let pb = match &weights {
            Some(w) => w,
            None => {
                fresh = pack_b(f0, kc, &t)?;
                &fresh
            }
        };
        let off_c = c.off() + if trans { 0 } else { f0 * per * n };
        packed_blocks(&pa, 0, pb, 0, &c, off_c, (mc, n), &t, trans && i > 0)?;
    }
    match bias.filter(|_| !trans) {
        Some(bias) => Ok(Some(c.add(bias)?)),
        None => Ok(Some(c)),
    }
}

/// Joins per-chunk results along axis 0 (no copy for a single chunk).
fn join(parts: Vec<Tensor>) -> Result<Tensor> {
    if parts.len() == 1 {
        return parts
            .into_iter()
            .next()
            .ok_or_else(|| Error::Shape("conv: no frames".into()));
    }
    let refs: Vec<&Tensor> = parts.iter().collect();
    super::concat(&refs, 0)
}

/// Sums per-chunk weight gradients.
fn add_opt(acc: Option<Tensor>, part: Tensor) -> Result<Option<Tensor>> {
    Ok(Some(match acc {
        None => part,
        Some(a) => super::add(&a, &part)?,
    }))
}

/// Bias gradient: dy (…, Cout) summed over everything but the channel.
fn bias_grad(g: &Tensor, cout: usize) -> Result<Tensor> {
    super::reshape(g, &[g.numel() / cout, cout])?.sum(0, false)
}

/// The result `y` computed without the tape, as a tensor the tape can record.
fn taped(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, y: &Tensor, name: &str) -> Option<Tensor> {
    let mut ins = vec![x, w];
    ins.extend(bias);
    let gpu = x.gpu();
    gpu.wants_grad(&ins)
        .then(|| gpu.wrap(name, y.0.buf.clone(), y.off(), y.shape().to_vec(), true))
}

struct Shapes {
    b: usize,
    h: usize,
    w: usize,
    cin: usize,
    cout: usize,
}

fn check(
    op: &str,
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    spec: &ConvSpec,
) -> Result<Shapes> {
    same_gpu(op, x, w)?;
    let (xs, ws) = (x.shape(), w.shape());
    let ok = xs.len() == 4
        && ws.len() == 4
        && ws[0] == spec.k
        && ws[1] == spec.k
        && ws[2] == xs[3]
        && spec.k > 0
        && spec.stride > 0
        && bias.is_none_or(|b| b.shape() == [ws[3]]);
    if !ok {
        return Err(Error::Shape(format!(
            "{op}: x {xs:?} must be (B, H, W, Cin), weights {ws:?} ({}, {}, Cin, Cout), bias (Cout), got bias {:?}",
            spec.k,
            spec.k,
            bias.map(|b| b.shape().to_vec())
        )));
    }
    let (cin, cout) = (ws[2], ws[3]);
    // col2im loops over the K² window entries of one pixel, within lavapipe's loop limit.
    if spec.k * spec.k > LOOP_CHUNK {
        return Err(Error::Shape(format!(
            "{op}: kernel {}×{} is above the {LOOP_CHUNK} window entries col2im loops over",
            spec.k, spec.k
        )));
    }
    Ok(Shapes {
        b: xs[0],
        h: xs[1],
        w: xs[2],
        cin,
        cout,
    })
}

/// Convolution: x (B, H, W, Cin), w (K, K, Cin, Cout), bias (Cout) → (B, Ho, Wo, Cout),
/// Ho = (H + pad_top + pad_bottom − K)/s + 1.
pub fn conv2d(x: &Tensor, w: &Tensor, bias: Option<&Tensor>, spec: ConvSpec) -> Result<Tensor> {
    let variant = x.gpu().variant("conv", "all")?;
    conv2d_variant(x, w, bias, spec, variant)
}

/// `conv2d` with the named `conv` variant (for tuning).
pub(crate) fn conv2d_variant(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    spec: ConvSpec,
    variant: &str,
) -> Result<Tensor> {
    let path = conv_path(variant)?;
    let s = check("conv2d", x, w, bias, &spec)?;
    let (ho, wo) = spec.out_size(s.h, s.w).ok_or_else(|| {
        Error::Shape(format!(
            "conv2d: input {}×{} is smaller than the kernel {} with its padding",
            s.h, s.w, spec.k
        ))
    })?;
    if spec.k == 1 && spec.stride == 1 && spec.pad == [0; 4] {
        // 1×1: a Linear layer over pixels (the selected matmul variant, the bias in its
        // store where the variant can: the same values as a product and an add, one
        // dispatch fewer), differentiable as such.
        let flat = x.reshape(&[s.b * s.h * s.w, s.cin])?;
        let y = super::linear(&flat, &w.reshape(&[s.cin, s.cout])?, bias)?;
        return y.reshape(&[s.b, s.h, s.w, s.cout]);
    }
    let gpu = x.gpu().clone();
    let geom = Geom {
        h_b: s.h,
        w_b: s.w,
        c: s.cin,
        h_s: ho,
        w_s: wo,
        k: spec.k,
        stride: spec.stride,
        pad_h: spec.pad[0],
        pad_w: spec.pad[2],
    };
    let chunks = frame_chunks(s.b, ho * wo * geom.patch());
    // (K·K·Cin, Cout): the patch matrix's columns are (kh, kw, c), the weights' leading axes.
    let w2 = w.detach().reshape(&[geom.patch(), s.cout])?;
    let y = gpu.no_grad(|| -> Result<Tensor> {
        if let Some(y) = patch_gemm(
            path,
            &x.detach(),
            &geom,
            &w2,
            false,
            bias.map(Tensor::detach).as_ref(),
        )? {
            return y.reshape(&[s.b, ho, wo, s.cout]);
        }
        let mut parts = Vec::with_capacity(chunks.len());
        for &(f0, fb) in &chunks {
            let col = im2col(&super::slice(&x.detach(), 0, f0, fb)?, &geom)?;
            parts.push(col.matmul(&w2)?); // (fb·Ho·Wo, Cout)
        }
        let y = join(parts)?;
        let y = match bias {
            Some(b) => y.add(&b.detach())?,
            None => y,
        };
        y.reshape(&[s.b, ho, wo, s.cout])
    })?;
    let Some(y) = taped(x, w, bias, &y, "conv2d") else {
        return Ok(y);
    };
    let xd = x.detach();
    let has_bias = bias.is_some();
    let mut ins = vec![x.clone(), w.clone()];
    ins.extend(bias.cloned());
    gpu.record(
        &y,
        ins,
        Box::new(move |g, needs| {
            let mut dx_parts = Vec::new();
            let mut dw_t: Option<Tensor> = None; // (Cout, K·K·Cin)
            // implicit, packed: (K·K·Cin, Cout) = patchesᵀ · dy, no patches written.
            let dw_implicit = match needs[1] {
                true => patch_gemm(
                    path,
                    &xd,
                    &geom,
                    &g.reshape(&[s.b * ho * wo, s.cout])?,
                    true,
                    None,
                )?,
                false => None,
            };
            // Stride 1: dx is the convolution of dy with the flipped kernel, no patches.
            let dx_flipped = match (needs[0], spec.stride == 1) {
                (true, true) => {
                    stride1_input_grad(path, g, &w2, &spec, s.cin, s.cout, (s.h, s.w), (ho, wo))?
                }
                // Strided and narrow: the gather form of col2im ∘ matmul.
                (true, false) if path != Path::Im2col => {
                    conv_transpose_gather(g, &geom, &w2, false, None)?
                }
                _ => None,
            };
            for &(f0, fb) in &chunks {
                let gc = super::slice(g, 0, f0, fb)?.reshape(&[fb * ho * wo, s.cout])?;
                if needs[0] && dx_flipped.is_none() {
                    let dcol = super::matmul(&gc, &w2, false, true)?;
                    dx_parts.push(col2im(&dcol, fb, &geom, None)?);
                }
                if needs[1] && dw_implicit.is_none() {
                    let col = im2col(&super::slice(&xd, 0, f0, fb)?, &geom)?;
                    dw_t = add_opt(dw_t, super::matmul(&gc, &col, true, false)?)?;
                }
            }
            let dw = match dw_implicit {
                Some(d) => Some(d.reshape(&[spec.k, spec.k, s.cin, s.cout])?),
                None => dw_t
                    .map(|d| {
                        d.permute(&[1, 0])?
                            .reshape(&[spec.k, spec.k, s.cin, s.cout])
                    })
                    .transpose()?,
            };
            let dx = match dx_flipped {
                Some(d) => Some(d),
                None => needs[0].then(|| join(dx_parts)).transpose()?,
            };
            let mut r = vec![dx, dw];
            if has_bias {
                r.push(needs[2].then(|| bias_grad(g, s.cout)).transpose()?);
            }
            Ok(r)
        }),
    );
    Ok(y)
}

/// The input gradient of a stride-1 convolution as a convolution: dx = dy ⋆ w′ with
/// w′[a, b, o, i] = w[K−1−a, K−1−b, i, o] and padding K−1−p on each side, so `implicit` and
/// `packed` run it without the (B·H·W, K·K·Cin) patch gradient and its col2im (the residual
/// blocks' 3×3 convolutions, the paper step's largest col2im). dy (B, Ho, Wo, Cout),
/// w2 (K·K·Cin, Cout) → (B, H, W, Cin); `None` on the im2col path, with padding ≥ K, or
/// where `patch_gemm` declines.
#[allow(clippy::too_many_arguments)]
fn stride1_input_grad(
    path: Path,
    dy: &Tensor,
    w2: &Tensor,
    spec: &ConvSpec,
    cin: usize,
    cout: usize,
    (h, w): (usize, usize),
    (ho, wo): (usize, usize),
) -> Result<Option<Tensor>> {
    let k = spec.k;
    if path == Path::Im2col || spec.pad.iter().any(|&p| p >= k) {
        return Ok(None);
    }
    let gpu = dy.gpu();
    // (K², Cout·Cin) with the K² window entries reversed: reversing (a·K + b) flips both axes.
    let rev: Vec<f32> = (0..k * k).rev().map(|i| i as f32).collect();
    let rev = gpu.upload("conv flip", &[k * k], &rev)?;
    let wt = w2
        .reshape(&[k * k, cin, cout])?
        .permute(&[0, 2, 1])?
        .reshape(&[k * k, cout * cin])?;
    let wf = super::embedding(&wt, &rev)?.reshape(&[k * k * cout, cin])?;
    let geom = Geom {
        h_b: ho,
        w_b: wo,
        c: cout,
        h_s: h,
        w_s: w,
        k,
        stride: 1,
        pad_h: k - 1 - spec.pad[0],
        pad_w: k - 1 - spec.pad[2],
    };
    patch_gemm(path, dy, &geom, &wf, false, None)?
        .map(|d| d.reshape(&[dy.shape()[0], h, w, cin]))
        .transpose()
}

/// Transposed convolution with symmetric padding: x (B, H, W, Cin), w (K, K, Cin, Cout),
/// bias (Cout) → (B, (H − 1)·s − 2p + K, …, Cout). k4 s2 p1 doubles the size.
pub fn conv_transpose2d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    k: usize,
    stride: usize,
    pad: usize,
) -> Result<Tensor> {
    let variant = x.gpu().variant("conv", "all")?;
    conv_transpose2d_variant(x, w, bias, [k, stride, pad], variant)
}

/// `conv_transpose2d` (k, stride, pad) with the named `conv` variant (for tuning).
pub(crate) fn conv_transpose2d_variant(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    [k, stride, pad]: [usize; 3],
    variant: &str,
) -> Result<Tensor> {
    let path = conv_path(variant)?;
    let spec = ConvSpec::new(k, stride, pad);
    let s = check("conv_transpose2d", x, w, bias, &spec)?;
    let (ho, wo) = match (
        ((s.h - 1) * stride + k).checked_sub(2 * pad),
        ((s.w - 1) * stride + k).checked_sub(2 * pad),
    ) {
        (Some(a), Some(b)) if a > 0 && b > 0 && s.h > 0 && s.w > 0 => (a, b),
        _ => {
            return Err(Error::Shape(format!(
                "conv_transpose2d: padding {pad} leaves no output for {}×{}",
                s.h, s.w
            )));
        }
    };
    let gpu = x.gpu().clone();
    // The output is the big grid: conv2d with the same k, s, p maps it back onto x's.
    let geom = Geom {
        h_b: ho,
        w_b: wo,
        c: s.cout,
        h_s: s.h,
        w_s: s.w,
        k,
        stride,
        pad_h: pad,
        pad_w: pad,
    };
    let chunks = frame_chunks(s.b, s.h * s.w * geom.patch());
    // (Cin, K·K·Cout): each input pixel's contribution to its output window.
    let wt = gpu.no_grad(|| {
        w.detach()
            .permute(&[2, 0, 1, 3])?
            .reshape(&[s.cin, geom.patch()])
    })?;
    let y = gpu.no_grad(|| -> Result<Tensor> {
        let bias = bias.map(Tensor::detach);
        if path != Path::Im2col
            && let Some(y) =
                conv_transpose_gather(&x.detach(), &geom, &w.detach(), true, bias.as_ref())?
        {
            return Ok(y);
        }
        let mut parts = Vec::with_capacity(chunks.len());
        for &(f0, fb) in &chunks {
            let xc = super::slice(&x.detach(), 0, f0, fb)?.reshape(&[fb * s.h * s.w, s.cin])?;
            // (fb, Ho, Wo, Cout), the bias added in col2im's store.
            parts.push(col2im(&xc.matmul(&wt)?, fb, &geom, bias.as_ref())?);
        }
        join(parts)
    })?;
    let Some(y) = taped(x, w, bias, &y, "conv_transpose2d") else {
        return Ok(y);
    };
    let wd = w.detach();
    let xd = x.detach();
    let has_bias = bias.is_some();
    let mut ins = vec![x.clone(), w.clone()];
    ins.extend(bias.cloned());
    gpu.record(
        &y,
        ins,
        Box::new(move |g, needs| {
            if path != Path::Im2col
                && let Some(r) =
                    conv_transpose_implicit_backward(path, g, &xd, &wd, &geom, &s, needs)?
            {
                return Ok(r);
            }
            let mut dx_parts = Vec::new();
            let mut dw_t: Option<Tensor> = None; // (Cin, K·K·Cout)
            for &(f0, fb) in &chunks {
                let dcols = im2col(&super::slice(g, 0, f0, fb)?, &geom)?; // (fb·H·W, K·K·Cout)
                if needs[0] {
                    let dx = super::matmul(&dcols, &wt, false, true)?;
                    dx_parts.push(dx.reshape(&[fb, s.h, s.w, s.cin])?);
                }
                if needs[1] {
                    let xc = super::slice(&xd, 0, f0, fb)?.reshape(&[fb * s.h * s.w, s.cin])?;
                    dw_t = add_opt(dw_t, super::matmul(&xc, &dcols, true, false)?)?;
                }
            }
            let mut r = vec![
                needs[0].then(|| join(dx_parts)).transpose()?,
                dw_t.map(|d| d.reshape(&[s.cin, k, k, s.cout])?.permute(&[1, 2, 0, 3]))
                    .transpose()?,
            ];
            if has_bias {
                r.push(needs[2].then(|| bias_grad(g, s.cout)).transpose()?);
            }
            Ok(r)
        }),
    );
    Ok(y)
}

/// The transposed convolution's gradients with the `implicit` variant: the patches of dy
/// (over the output grid) are never written. dx (B·H·W, Cin) = patches(dy) · Wᵀ with Wᵀ
/// (K·K·Cout, Cin); dW (K·K·Cout, Cin) = patches(dy)ᵀ · x. `None`: too large for one
/// product, the caller takes the im2col path.
fn conv_transpose_implicit_backward(
    path: Path,
    g: &Tensor,
    x: &Tensor,
    w: &Tensor,
    geom: &Geom,
    s: &Shapes,
    needs: &[bool],
) -> Result<Option<Vec<Option<Tensor>>>> {
    let k = geom.k;
    let mut r = vec![None, None];
    if needs[0] {
        let wt_t = w.permute(&[0, 1, 3, 2])?.reshape(&[geom.patch(), s.cin])?;
        let Some(dx) = patch_gemm(path, g, geom, &wt_t, false, None)? else {
            return Ok(None);
        };
        r[0] = Some(dx.reshape(&[s.b, s.h, s.w, s.cin])?);
    }
    if needs[1] {
        let xc = x.reshape(&[s.b * s.h * s.w, s.cin])?;
        let Some(dw) = patch_gemm(path, g, geom, &xc, true, None)? else {
            return Ok(None);
        };
        r[1] = Some(dw.reshape(&[k, k, s.cout, s.cin])?.permute(&[0, 1, 3, 2])?);
    }
    if needs.len() > 2 {
        r.push(needs[2].then(|| bias_grad(g, s.cout)).transpose()?);
    }
    Ok(Some(r))
}
